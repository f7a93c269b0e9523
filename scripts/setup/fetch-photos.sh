#!/usr/bin/env bash
# Installs three real photos for lightsplat's preprocessing tests and demos:
#   ${LIGHTSPLAT_CACHE:-~/.cache/lightsplat}/photos/{astronaut,coffee,chelsea}.png
# They are scikit-image's sample images (skimage/data, BSD-licensed test data): pip downloads the
# scikit-image wheel (no install, no dependencies) and only the three PNGs are extracted.
# Idempotent: with all three present it downloads nothing. Needs PyPI otherwise.
# Prints the photos' folder on stdout (progress on stderr).
#
#   scripts/setup/fetch-photos.sh               # into the cache
#   scripts/setup/fetch-photos.sh --dest DIR    # into DIR instead
# Environment: LIGHTSPLAT_CACHE (cache root), PYTHON (python with pip; default python3),
# SKIMAGE_VERSION (default 0.25.2).
set -euo pipefail
cache="${LIGHTSPLAT_CACHE:-$HOME/.cache/lightsplat}"
dest="$cache/photos"
version="${SKIMAGE_VERSION:-0.25.2}"
python="${PYTHON:-python3}"
photos=(astronaut coffee chelsea)
while [ $# -gt 0 ]; do
  case "$1" in
    --dest) dest=$2; shift 2 ;;
    -h|--help) sed -n '2,12p' "$0"; exit 0 ;;
    *) echo "fetch-photos: unknown option $1 (see --help)" >&2; exit 2 ;;
  esac
done
log() { echo "fetch-photos: $*" >&2; }

missing=0
for p in "${photos[@]}"; do [ -s "$dest/$p.png" ] || missing=1; done
if [ $missing -eq 0 ]; then
  log "already present"
  echo "$dest"
  exit 0
fi
command -v "$python" >/dev/null || { log "'$python' not found; install Python 3 with pip or set PYTHON"; exit 1; }
"$python" -m pip --version >/dev/null 2>&1 || { log "pip is missing for '$python' (apt-get install python3-pip)"; exit 1; }
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
log "downloading the scikit-image $version wheel with pip"
if ! "$python" -m pip download --quiet --disable-pip-version-check --no-deps --only-binary=:all: \
  "scikit-image==$version" -d "$tmp" >&2; then
  log "pip could not download scikit-image==$version (is PyPI reachable?)"
  exit 1
fi
wheel="$(ls "$tmp"/scikit_image-*.whl 2>/dev/null | head -n 1 || true)"
[ -n "$wheel" ] || { log "no scikit-image wheel in the download"; exit 1; }
mkdir -p "$dest"
# A wheel is a zip; Python's zipfile needs no unzip binary.
"$python" - "$wheel" "$dest" "${photos[@]}" <<'PY'
import os, sys, zipfile
wheel, dest, names = sys.argv[1], sys.argv[2], sys.argv[3:]
with zipfile.ZipFile(wheel) as z:
    for name in names:
        data = z.read("skimage/data/%s.png" % name)
        tmp = os.path.join(dest, ".%s.png.part" % name)
        with open(tmp, "wb") as f:
            f.write(data)
        os.replace(tmp, os.path.join(dest, name + ".png"))
PY
log "installed ${photos[*]} (.png) into $dest"
echo "$dest"
