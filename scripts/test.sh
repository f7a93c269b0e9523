#!/usr/bin/env bash
# The whole test suite, as CI runs it. Tests that read ../shared/testdata skip with a message
# when it is absent.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
cargo test --release --locked 2>&1
