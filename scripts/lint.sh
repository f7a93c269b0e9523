#!/usr/bin/env bash
# Code hygiene, as CI checks it (scripts/test.sh runs this first):
#   cargo fmt --check; cargo clippy on every target with warnings as errors (the lints are in
#   the workspace's [workspace.lints]); cargo-machete for dependencies no code uses.
# cargo-machete is installed on first use, pinned, under ~/.cache/lightsplat/tools (0.10 does
# not build on stable 1.95; 0.9.1 does).
set -euo pipefail
cd "$(dirname "$0")/.."
echo "lint: cargo fmt --check"
cargo fmt --all --check
echo "lint: cargo clippy --workspace --all-targets -- -D warnings"
cargo clippy --workspace --all-targets --locked --quiet -- -D warnings
tools="${LIGHTSPLAT_CACHE:-$HOME/.cache/lightsplat}/tools"
machete="$tools/bin/cargo-machete"
if [ ! -x "$machete" ]; then
  echo "lint: installing cargo-machete 0.9.1 into $tools"
  cargo install --quiet --locked --root "$tools" cargo-machete --version 0.9.1
fi
echo "lint: cargo machete (unused dependencies)"
"$machete" --with-metadata .
