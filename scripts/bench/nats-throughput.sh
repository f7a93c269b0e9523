#!/usr/bin/env bash
# Throughput of the distributed mode (not a test): a nats-server -js on a free loopback port
# with a temporary store, one api replica, then N scenes uploaded at once and distilled by 1
# worker, then (a fresh NATS store) the same N by 2 workers. Prints, per worker count, the
# seconds from the first upload to the last scene ready, the jobs each worker ran, and that
# every acknowledged scene ended ready. On a 2-core machine the point is that the work is
# shared and nothing is lost, not the speed-up (two workers share the same two cores).
#   scripts/bench/nats-throughput.sh [SCENES] [GAUSSIANS] [VIEWS]
set -euo pipefail
cd "$(dirname "$0")/../.."
n=${1:-8}
gaussians=${2:-40000}
views=${3:-12}
command -v nats-server >/dev/null || { echo "nats-throughput: nats-server is not installed (scripts/setup/install-system-packages.sh test)" >&2; exit 1; }
cargo build --release --quiet --bin lightsplat
bin=target/release/lightsplat
work=$(mktemp -d)
pids=()
stop_all() { for p in "${pids[@]}"; do { kill -9 "$p"; wait "$p"; } 2>/dev/null || true; done; pids=(); }
cleanup() { stop_all; rm -rf "$work"; }
trap cleanup EXIT
free_port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'; }

"$bin" synth -q --preset tiny --seed 1 --gaussians "$gaussians" --views "$views" --size 320x240 --no-images "$work/scene"
tar czf "$work/scene.tgz" -C "$work" scene
echo "scene: $gaussians Gaussians, $views views at 320x240 ($(du -k "$work/scene.tgz" | cut -f1) KiB archive); $n uploads at once"

start_serve() { # DATA ROLE -> prints the URL
  local out="$work/$1.out"
  "$bin" serve --addr 127.0.0.1:0 --data "$work/$1" --nats "$nats_url" --role "$2" --bucket-prefix tp >"$out" 2>"$work/$1.log" &
  pids+=($!)
  for _ in $(seq 300); do grep -q '^listening on ' "$out" && break; sleep 0.1; done
  sed -n 's/^listening on //p' "$out"
}

for workers in 1 2; do
  port=$(free_port)
  nats-server -js -a 127.0.0.1 -p "$port" -sd "$work/nats-$workers" >/dev/null 2>&1 &
  pids+=($!)
  nats_url="nats://127.0.0.1:$port"
  for _ in $(seq 100); do (exec 3<>/dev/tcp/127.0.0.1/"$port") 2>/dev/null && break; sleep 0.1; done
  api=$(start_serve "api-$workers" api)
  worker_urls=()
  for w in $(seq "$workers"); do worker_urls+=("$(start_serve "w$workers-$w" worker)"); done
  t0=$(date +%s.%N)
  ids=()
  for i in $(seq "$n"); do
    curl -fsS -X POST --data-binary @"$work/scene.tgz" -H 'content-type: application/gzip' "$api/scenes?name=s$i&noise=20" >"$work/up-$workers-$i" &
  done
  wait $(jobs -p | tail -n "$n") 2>/dev/null || true
  for i in $(seq "$n"); do ids+=("$(python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["id"])' "$work/up-$workers-$i")"); done
  while :; do
    ready=0; failed=0
    for id in "${ids[@]}"; do
      s=$(curl -fsS "$api/scenes/$id" | python3 -c 'import json,sys; print(json.load(sys.stdin)["status"])')
      [ "$s" = ready ] && ready=$((ready + 1))
      [ "$s" = failed ] && failed=$((failed + 1))
    done
    [ $((ready + failed)) -eq "$n" ] && break
    sleep 0.2
  done
  t1=$(date +%s.%N)
  per_worker=""
  for u in "${worker_urls[@]}"; do
    per_worker+=" $(curl -fsS "$u/metrics" | sed -n 's/^lightsplat_jobs_finished_total{outcome="ready"} //p')"
  done
  printf '%d worker(s): %d/%d ready, %d failed in %.2f s (jobs per worker:%s)\n' \
    "$workers" "$ready" "$n" "$failed" "$(echo "$t1 - $t0" | bc -l)" "$per_worker"
  stop_all
done
