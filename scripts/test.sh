#!/usr/bin/env bash
# The whole test suite, as CI runs it: hygiene (scripts/lint.sh: fmt, clippy, unused
# dependencies), then every crate's tests in release. Tests that read ../shared/testdata skip
# with a message when it is absent (REQUIRE_TESTDATA=1 makes that a failure: .ci/run sets it);
# the text-encoder tests require the ONNX Runtime library setup.sh fetched, and the GPU tests a
# Vulkan adapter (setup.sh installs Mesa 25's lavapipe where there is no GPU), and the PLY
# readability tests Python's plyfile (setup.sh makes a venv with it), and the browser test
# headless Chromium, node and web/node_modules (setup.sh installs them and builds the viewer),
# and the durability test strace, and the distributed mode's tests nats-server (setup.sh
# installs both). After the cargo tests, the API
# conformance run (scripts/dev/api-conformance.sh: schemathesis against the release server's own
# /openapi.yaml; its venv is made on first use, and where it cannot be it skips, or fails
# under REQUIRE_SCHEMATHESIS=1).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
bash scripts/lint.sh
export REQUIRE_ORT="${REQUIRE_ORT:-1}"
export REQUIRE_GPU="${REQUIRE_GPU:-1}"
export REQUIRE_PLYFILE="${REQUIRE_PLYFILE:-1}"
export REQUIRE_BROWSER="${REQUIRE_BROWSER:-1}"
export REQUIRE_STRACE="${REQUIRE_STRACE:-1}"
export REQUIRE_NATS="${REQUIRE_NATS:-1}"
export REQUIRE_SCHEMATHESIS="${REQUIRE_SCHEMATHESIS:-1}"
export WGPU_BACKEND="${WGPU_BACKEND:-vulkan}"
log=$(mktemp)
trap 'rm -f "$log"' EXIT
set +e
# Not `cargo test | tee`: a process a test leaks would hold the pipe open and tee would wait
# for it forever. The output goes to the log, followed live until cargo itself exits.
cargo test --workspace --release --locked >"$log" 2>&1 &
cargo_pid=$!
tail -n +1 --pid="$cargo_pid" -f "$log"
wait "$cargo_pid"
status=$?
set -e
# The tests' servers: an ephemeral port and a temporary data folder (tempfile's /tmp/.tmp*).
test_servers='lightsplat serve --addr 127\.0\.0\.1:0 --data /tmp/\.tmp'
leaked=$(pgrep -fa "$test_servers" || true)
if [ -n "$leaked" ]; then
  echo "test.sh: the tests left servers running (a test bug; killed now):" >&2
  echo "$leaked" >&2
  pkill -KILL -f "$test_servers" || true
  [ "$status" = 0 ] && status=1
fi
# API conformance against the release binary the cargo tests just built (a few minutes).
if [ "$status" = 0 ]; then
  bash scripts/dev/api-conformance.sh || status=$?
fi
# The tests above replay the committed fuzz corpus (tests/it/corpus_replay.rs); that is not
# fuzzing. Opt-in fuzz smoke run (docs/fuzzing.md): its cold cost (cargo-fuzz install, the
# instrumented build) is far over the few minutes CI can give it, so it is not on by default.
if [ "${FUZZ_SMOKE:-0}" = 1 ] && [ "$status" = 0 ]; then
  bash scripts/dev/fuzz.sh --smoke || status=$?
fi
# One line over every test binary (cargo prints a result line per binary).
awk '/^test result:/ { bins++; for (i = 1; i <= NF; i++) { if ($(i+1) ~ /^passed/) p += $i; if ($(i+1) ~ /^failed/) f += $i; if ($(i+1) ~ /^ignored/) g += $i } }
     END { printf "test summary: %d passed, %d failed, %d ignored, in %d test binaries\n", p, f, g, bins }' "$log"
exit "$status"
