#!/usr/bin/env bash
# The whole test suite, as CI runs it. Tests that read ../shared/testdata skip with a message
# when it is absent; the text-encoder tests require the ONNX Runtime library setup.sh fetched.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export REQUIRE_ORT="${REQUIRE_ORT:-1}"
cargo test --release --locked 2>&1
