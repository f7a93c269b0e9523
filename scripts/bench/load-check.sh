#!/usr/bin/env bash
# Load check of the query server (not a test): starts `serve --demo` on a free port with a
# temporary data directory, waits for the demo scene, runs examples/serve_load.rs with 1 and
# CLIENTS concurrent clients for SECONDS each (cached and uncached text), prints the figures
# and the demo scene's resident bytes per Gaussian, and stops the server.
#   scripts/bench/load-check.sh [CLIENTS] [SECONDS]
set -euo pipefail
cd "$(dirname "$0")/../.."
clients=${1:-8}
seconds=${2:-10}
cargo build --release --quiet --bin lightsplat --example serve_load
data=$(mktemp -d)
out=$(mktemp)
target/release/lightsplat serve --demo --addr 127.0.0.1:0 --data "$data" >"$out" 2>"$data.log" &
pid=$!
trap 'kill $pid 2>/dev/null || true; wait $pid 2>/dev/null || true; rm -rf "$data" "$data.log" "$out"' EXIT
for _ in $(seq 600); do grep -q '^listening on ' "$out" && break; sleep 0.1; done
url=$(sed -n 's/^listening on //p' "$out")
[ -n "$url" ] || { cat "$data.log" >&2; echo "load-check: the server did not start" >&2; exit 1; }
for _ in $(seq 600); do
  curl -fsS "$url/scenes/demo" | grep -q '"status":"ready"' && break
  sleep 0.2
done
status=$(curl -fsS "$url/scenes/demo")
summary=$(echo "$status" | python3 -c '
import json, sys
s = json.load(sys.stdin)
c = s["counts"]
print("%d Gaussians, %d clusters, resident %d bytes = %.3f B/Gaussian" % (c["gaussians"], c["clusters"], s["resident_bytes"], s["resident_bytes"] / c["gaussians"]))')
echo "server $url, demo scene: $summary"
echo "machine: $(nproc) cores; server and clients share it"
target/release/examples/serve_load "$url" demo "$clients" "$seconds" sofa
