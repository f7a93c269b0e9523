#!/usr/bin/env bash
# Code hygiene, as CI checks it (scripts/test.sh runs this first):
#   cargo fmt --check; cargo clippy on every target with warnings as errors (the lints are in
#   the workspace's [workspace.lints]); cargo-machete for dependencies no code uses.
# cargo-machete is installed on first use, pinned, under ~/.cache/lightsplat/tools
# (scripts/setup/install-cargo-machete.sh, which scripts/setup.sh --test runs).
set -euo pipefail
cd "$(dirname "$0")/.."
echo "lint: cargo fmt --check"
cargo fmt --all --check
echo "lint: cargo clippy --workspace --all-targets -- -D warnings"
cargo clippy --workspace --all-targets --locked --quiet -- -D warnings
machete=$(bash scripts/setup/install-cargo-machete.sh)
echo "lint: cargo machete (unused dependencies)"
"$machete" --with-metadata .
