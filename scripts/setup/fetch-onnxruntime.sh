#!/usr/bin/env bash
# Fetches the ONNX Runtime shared library that lightsplat's text encoder loads at run time
# (crate `ort` with `load-dynamic`). The library ships inside the PyPI `onnxruntime` wheel, so
# this downloads the pinned wheel with pip and extracts only `libonnxruntime.so.<ver>`.
#
# Idempotent: when the library is already in the cache it downloads nothing.
# Prints the library's path on stdout (progress goes to stderr), so
#   export ORT_DYLIB_PATH="$(bash scripts/setup/fetch-onnxruntime.sh)"
# works; without ORT_DYLIB_PATH lightsplat looks in the same cache dir (newest version).
# With --check it downloads nothing: it prints the path and exits 0 when the library is in the
# cache, else exits 1 (scripts/setup/check.sh).
#
# Environment:
#   LIGHTSPLAT_CACHE   cache root (default: $HOME/.cache/lightsplat)
#   ORT_VERSION        override the pinned version (must be >= 1.31 for the `api-31` feature)
#   PYTHON             python interpreter with pip (default: python3)
set -euo pipefail

ORT_VERSION="${ORT_VERSION:-1.32.0}"
CACHE_ROOT="${LIGHTSPLAT_CACHE:-$HOME/.cache/lightsplat}"
DEST_DIR="$CACHE_ROOT/onnxruntime/$ORT_VERSION"
LIB_NAME="libonnxruntime.so.$ORT_VERSION"
DEST="$DEST_DIR/$LIB_NAME"
PYTHON="${PYTHON:-python3}"

case "$(uname -s)" in
  Linux) ;;
  *)
    echo "fetch-onnxruntime: only Linux is handled by this script (found $(uname -s)); download ONNX Runtime $ORT_VERSION yourself and set ORT_DYLIB_PATH." >&2
    exit 1
    ;;
esac

if [ -f "$DEST" ]; then
  [ "${1:-}" = --check ] || echo "fetch-onnxruntime: already present" >&2
  echo "$DEST"
  exit 0
fi
if [ "${1:-}" = --check ]; then
  exit 1
fi

if ! command -v "$PYTHON" >/dev/null 2>&1; then
  echo "fetch-onnxruntime: '$PYTHON' not found; install Python 3 with pip (e.g. apt-get install python3-pip) or set PYTHON." >&2
  exit 1
fi
if ! "$PYTHON" -m pip --version >/dev/null 2>&1; then
  echo "fetch-onnxruntime: pip is missing for '$PYTHON'; install it (e.g. apt-get install python3-pip, or '$PYTHON -m ensurepip')." >&2
  exit 1
fi

TMP="$(mktemp -d)"
trap 'rm -rf "$TMP"' EXIT

echo "fetch-onnxruntime: downloading onnxruntime==$ORT_VERSION wheel with pip" >&2
"$PYTHON" -m pip download --quiet --disable-pip-version-check --no-deps --only-binary=:all: \
  "onnxruntime==$ORT_VERSION" -d "$TMP" >&2

WHEEL="$(ls "$TMP"/onnxruntime-"$ORT_VERSION"-*.whl 2>/dev/null | head -n 1 || true)"
if [ -z "$WHEEL" ]; then
  echo "fetch-onnxruntime: pip did not produce an onnxruntime $ORT_VERSION wheel in $TMP" >&2
  exit 1
fi

mkdir -p "$DEST_DIR"
# Extract to a temporary name first so an interrupted run never leaves a truncated library.
"$PYTHON" - "$WHEEL" "onnxruntime/capi/$LIB_NAME" "$DEST.partial" <<'EOF'
import shutil
import sys
import zipfile

wheel, member, out = sys.argv[1:4]
with zipfile.ZipFile(wheel) as z:
    names = z.namelist()
    if member not in names:
        found = [n for n in names if "libonnxruntime" in n]
        sys.exit(f"fetch-onnxruntime: {member} not in {wheel}; found {found}")
    with z.open(member) as src, open(out, "wb") as dst:
        shutil.copyfileobj(src, dst)
EOF
chmod 0755 "$DEST.partial"
mv -f "$DEST.partial" "$DEST"
ln -sfn "$LIB_NAME" "$DEST_DIR/libonnxruntime.so"

echo "fetch-onnxruntime: installed ONNX Runtime $ORT_VERSION" >&2
echo "$DEST"
