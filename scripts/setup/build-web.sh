#!/usr/bin/env bash
# Builds the web viewer (web/ → web/dist/, which the server embeds when cargo builds it).
# Installs the pinned npm packages with `npm ci` from the committed lockfile when they changed,
# and rebuilds only when a source is newer than the last build (so cargo does not rebuild the
# server for nothing). Without npm it says so and leaves the viewer out: the server still
# builds and `/` says how to build the viewer.
set -euo pipefail
cd "$(dirname "$0")/../../web"
if ! command -v npm >/dev/null 2>&1; then
  echo "build-web: npm not found; the viewer is not built (install nodejs and npm: scripts/setup/install-system-packages.sh build)" >&2
  exit 0
fi
stamp=node_modules/.lightsplat-lock.sha256
want=$(sha256sum package-lock.json | cut -d' ' -f1)
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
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
