#!/usr/bin/env bash
# HTTP figures side by side (not a test): for each binary given, starts `serve --demo` on a free
# port with a fresh data directory, waits for the demo scene, runs examples/http_bench.rs (one
# client: cached select as JSON and bitmask, mask PNG, overlay PNG; SECONDS per kind), stops the
# server. Binaries run one after the other on the same machine, so compare their lines.
#   scripts/bench/http-bench.sh [SECONDS] [BINARY...]      (default: target/release/lightsplat)
set -euo pipefail
cd "$(dirname "$0")/../.."
seconds=${1:-5}
shift || true
bins=("$@")
[ ${#bins[@]} -gt 0 ] || bins=(target/release/lightsplat)
cargo build --release --quiet --bin lightsplat --example http_bench
for bin in "${bins[@]}"; do
  data=$(mktemp -d)
  out=$(mktemp)
  "$bin" serve --demo --addr 127.0.0.1:0 --data "$data" >"$out" 2>"$data.log" &
  pid=$!
  for _ in $(seq 600); do grep -q '^listening on ' "$out" && break; sleep 0.1; done
  url=$(sed -n 's/^listening on //p' "$out")
  if [ -z "$url" ]; then cat "$data.log" >&2; echo "http-bench: $bin did not start" >&2; exit 1; fi
  for _ in $(seq 900); do
    curl -fsS "$url/scenes/demo" | grep -q '"status":"ready"' && break
    sleep 0.2
  done
  echo "== $bin ($(nproc) cores, server and client share them)"
  target/release/examples/http_bench "$url" demo "$seconds" sofa || status=$?
  kill "$pid" 2>/dev/null || true
  wait "$pid" 2>/dev/null || true
  rm -rf "$data" "$data.log" "$out"
  [ "${status:-0}" -eq 0 ] || exit "$status"
done
