#!/usr/bin/env bash
# Builds the web viewer (web/ → web/dist/, which the server embeds when cargo builds it).
# Installs the pinned npm packages with `npm ci` from the committed lockfile when they changed,
# and rebuilds only when a source is newer than the last build (so cargo does not rebuild the
# server for nothing). Without npm it says so and leaves the viewer out: the server still
# builds and `/` says how to build the viewer.
#   --no-install   never run `npm ci` (no network: scripts/test.sh): when web/node_modules is
#                  missing or older than the lockfile, say so and leave web/dist as it is.
#   --check        build nothing: exit 0 when web/node_modules matches the lockfile, else 1.
set -euo pipefail
mode=${1:-}
cd "$(dirname "$0")/../../web"
stamp=node_modules/.lightsplat-lock.sha256
want=$(sha256sum package-lock.json | cut -d' ' -f1)
installed() { [ -d node_modules/puppeteer-core ] && [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ]; }
if [ "$mode" = --check ]; then
  installed
  exit
fi
if ! command -v npm >/dev/null 2>&1; then
  echo "build-web: npm not found; the viewer is not built (install nodejs and npm: scripts/setup/install-system-packages.sh build)" >&2
  exit 0
fi
if ! installed; then
  if [ "$mode" = --no-install ]; then
    echo "build-web: web/node_modules is missing or older than web/package-lock.json; the viewer is not rebuilt (bash scripts/setup/build-web.sh installs and builds it)" >&2
    exit 0
  fi
  echo "build-web: npm ci (web/package-lock.json)" >&2
  npm ci --no-audit --no-fund --loglevel=error >&2
  echo "$want" >"$stamp"
fi
if [ -f dist/index.html ] && [ -z "$(find src build.mjs package-lock.json tsconfig.json -newer dist/index.html -print -quit)" ]; then
  echo "build-web: web/dist is up to date" >&2
  exit 0
fi
echo "build-web: npm run build" >&2
npm run build --silent >&2
