#!/usr/bin/env bash
# A Python venv with schemathesis (PyPI, pinned), for the API conformance run
# (scripts/dev/api-conformance.sh). Idempotent; prints the schemathesis executable on stdout
# (progress on stderr). With --check it installs nothing: it prints the executable and exits 0
# when the pinned version is there, else exits 1 (scripts/setup/check.sh).
#
# Environment:
#   LIGHTSPLAT_CACHE       cache root (default: $HOME/.cache/lightsplat); the venv is
#                          $LIGHTSPLAT_CACHE/schemathesis-venv
#   SCHEMATHESIS_VENV      the venv's folder instead
#   SCHEMATHESIS_VERSION   override the pinned version
set -euo pipefail
SCHEMATHESIS_VERSION="${SCHEMATHESIS_VERSION:-4.32.5}"
CACHE_ROOT="${LIGHTSPLAT_CACHE:-$HOME/.cache/lightsplat}"
venv="${SCHEMATHESIS_VENV:-$CACHE_ROOT/schemathesis-venv}"
st="$venv/bin/schemathesis"
py="$venv/bin/python"
# The pinned version's metadata folder: no Python started, so --check is instant.
if [ -x "$st" ] && compgen -G "$venv/lib/python3*/site-packages/schemathesis-$SCHEMATHESIS_VERSION.dist-info" >/dev/null; then
  [ "${1:-}" = --check ] || echo "fetch-schemathesis: schemathesis $SCHEMATHESIS_VERSION already present" >&2
  echo "$st"
  exit 0
fi
if [ "${1:-}" = --check ]; then
  exit 1
fi
if ! python3 -c "import venv, ensurepip" >/dev/null 2>&1; then
  echo "fetch-schemathesis: python3 with venv is needed (apt-get install python3-venv; scripts/setup/install-system-packages.sh build does it)" >&2
  exit 1
fi
echo "fetch-schemathesis: creating $venv with schemathesis==$SCHEMATHESIS_VERSION" >&2
t0=$(date +%s)
rm -rf "$venv"
python3 -m venv "$venv"
if ! "$py" -m pip install --quiet --timeout 60 "schemathesis==$SCHEMATHESIS_VERSION" >&2; then
  rm -rf "$venv"
  echo "fetch-schemathesis: pip could not install schemathesis==$SCHEMATHESIS_VERSION (is PyPI reachable?)" >&2
  exit 1
fi
echo "fetch-schemathesis: venv made in $(($(date +%s) - t0)) s" >&2
echo "$st"
