#!/usr/bin/env bash
# cargo-machete (unused dependencies; scripts/lint.sh runs it), pinned, built with cargo into
# ${LIGHTSPLAT_CACHE:-~/.cache/lightsplat}/tools (0.10 does not build on stable 1.95; 0.9.1
# does). Idempotent; prints its path on stdout. With --check it installs nothing: it prints the
# path and exits 0 when it is there, else exits 1 (scripts/setup/check.sh).
set -euo pipefail
MACHETE_VERSION=0.9.1
tools="${LIGHTSPLAT_CACHE:-$HOME/.cache/lightsplat}/tools"
machete="$tools/bin/cargo-machete"
if [ -x "$machete" ]; then
  echo "$machete"
  exit 0
fi
if [ "${1:-}" = --check ]; then
  exit 1
fi
echo "install-cargo-machete: installing cargo-machete $MACHETE_VERSION into $tools" >&2
cargo install --quiet --locked --root "$tools" cargo-machete --version "$MACHETE_VERSION" >&2
echo "$machete"
