#!/usr/bin/env bash
# How long an upload in flight waits for its 503 when NATS dies under it, for each binary given
# (old and new side by side): a fresh nats-server and `serve --role api` per run; the upload of
# ARCHIVE is sent, and KILL_AFTER seconds after the server logs that it unpacked it (while it
# streams the input to NATS's object store) nats-server is killed -9. Prints the answer and the
# seconds from the kill to it.
#   scripts/dev/nats-outage.sh ARCHIVE BIN [BIN...]     (KILL_AFTER=2.0, RUNS=2)
# ARCHIVE: a scene archive large enough to take seconds to store (the 1M-Gaussian room's tar
# that scripts/dev/hostile-edits.sh writes, /tmp/lightsplat-hostile/room.tar, is 529 MB).
set -euo pipefail
[ $# -ge 2 ] || { echo "usage: scripts/dev/nats-outage.sh ARCHIVE BIN [BIN...]" >&2; exit 2; }
archive=$(realpath "$1"); shift
command -v nats-server >/dev/null || { echo "nats-outage: no nats-server (scripts/setup/install-system-packages.sh test)" >&2; exit 1; }
one() {
  local bin=$1 w port np ap url
  w=$(mktemp -d); port=$((20000 + RANDOM % 20000))
  nats-server -js -a 127.0.0.1 -p "$port" -sd "$w/nats" >/dev/null 2>&1 & np=$!
  sleep 1
  RUST_LOG=info "$bin" serve --addr 127.0.0.1:0 --data "$w/a" --nats "nats://127.0.0.1:$port" --role api >"$w/out" 2>"$w/log" & ap=$!
  for _ in $(seq 100); do grep -q "listening on" "$w/out" && break; sleep 0.1; done
  url=$(grep -o "http://[0-9.:]*" "$w/out" | head -1)
  ( curl -s -o "$w/resp" -w "%{http_code}" -X POST --data-binary @"$archive" \
      -H 'content-type: application/x-tar' "$url/scenes?name=outage" >"$w/code"; date +%s.%N >"$w/t_answer" ) &
  for _ in $(seq 600); do grep -qi "unpacked" "$w/log" && break; sleep 0.05; done
  sleep "${KILL_AFTER:-2.0}"; kill -9 "$np"; date +%s.%N >"$w/t_kill"
  for _ in $(seq 900); do [ -s "$w/t_answer" ] && break; sleep 0.1; done
  printf '%s: %s %.2f s after the kill: %s\n' "$(basename "$bin")" "$(cat "$w/code")" \
    "$(echo "$(cat "$w/t_answer") - $(cat "$w/t_kill")" | bc)" "$(head -c 140 "$w/resp")"
  kill "$ap" 2>/dev/null || true; wait "$ap" 2>/dev/null || true; rm -rf "$w"
}
recovery() {
  local bin=$1 w port np ap url t0 t1
  w=$(mktemp -d); port=$((20000 + RANDOM % 20000))
  nats-server -js -a 127.0.0.1 -p "$port" -sd "$w/nats" >/dev/null 2>&1 & np=$!
  sleep 1
  "$bin" serve --addr 127.0.0.1:0 --data "$w/a" --nats "nats://127.0.0.1:$port" --role api >"$w/out" 2>/dev/null & ap=$!
  for _ in $(seq 100); do grep -q "listening on" "$w/out" && break; sleep 0.1; done
  url=$(grep -o "http://[0-9.:]*" "$w/out" | head -1)
  kill -9 "$np"; wait "$np" 2>/dev/null || true; sleep 5
  nats-server -js -a 127.0.0.1 -p "$port" -sd "$w/nats" >/dev/null 2>&1 & np=$!
  t0=$(date +%s.%N)
  for _ in $(seq 400); do [ "$(curl -s -o /dev/null -w '%{http_code}' "$url/readyz")" = 200 ] && break; sleep 0.05; done
  t1=$(date +%s.%N)
  printf '%s: /readyz 200 again %.2f s after nats-server restarted\n' "$(basename "$bin")" "$(echo "$t1 - $t0" | bc)"
  kill "$ap" "$np" 2>/dev/null || true; wait "$ap" "$np" 2>/dev/null || true; rm -rf "$w"
}
for _ in $(seq "${RUNS:-2}"); do
  for bin in "$@"; do one "$(realpath "$bin")"; done
done
for _ in $(seq "${RUNS:-2}"); do
  for bin in "$@"; do recovery "$(realpath "$bin")"; done
done
