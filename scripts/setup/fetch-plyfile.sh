#!/usr/bin/env bash
# A small Python venv with plyfile (the reader 3DGS tools use), for the tests that check the
# PLYs LightSplat writes are readable outside the project. Idempotent; prints the venv's python
# on stdout (progress on stderr), so
#   export LIGHTSPLAT_TEST_PYTHON="$(bash scripts/setup/fetch-plyfile.sh)"
# works; the tests also look in the same cache without it. With --check it installs nothing:
# it prints the python and exits 0 when the venv is there, else exits 1 (scripts/setup/check.sh).
#
# Environment:
#   LIGHTSPLAT_CACHE   cache root (default: $HOME/.cache/lightsplat)
#   PLYFILE_VERSION    override the pinned version
set -euo pipefail
PLYFILE_VERSION="${PLYFILE_VERSION:-1.1.2}"
CACHE_ROOT="${LIGHTSPLAT_CACHE:-$HOME/.cache/lightsplat}"
venv="$CACHE_ROOT/plyfile-venv"
py="$venv/bin/python"
if [ -x "$py" ] && "$py" -c "import plyfile" >/dev/null 2>&1; then
  [ "${1:-}" = --check ] || echo "fetch-plyfile: already present" >&2
  echo "$py"
  exit 0
fi
if [ "${1:-}" = --check ]; then
  exit 1
fi
if ! python3 -c "import venv, ensurepip" >/dev/null 2>&1; then
  echo "fetch-plyfile: python3 with venv is needed (apt-get install python3-venv; scripts/setup/install-system-packages.sh build does it)." >&2
  exit 1
fi
echo "fetch-plyfile: creating $venv with plyfile==$PLYFILE_VERSION" >&2
rm -rf "$venv"
python3 -m venv "$venv"
if ! "$py" -m pip install --quiet --timeout 60 "plyfile==$PLYFILE_VERSION" >&2; then
  echo "fetch-plyfile: pip could not install plyfile==$PLYFILE_VERSION (is PyPI reachable?)" >&2
  exit 1
fi
"$py" -c "import plyfile, numpy; print('fetch-plyfile: plyfile', plyfile.__version__ if hasattr(plyfile, '__version__') else '$PLYFILE_VERSION', 'numpy', numpy.__version__)" >&2
echo "$py"
