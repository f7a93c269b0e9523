#!/usr/bin/env bash
# Installs what LightSplat needs on a fresh Debian 12 machine. Idempotent; prints what it does.
# - the Rust toolchain must already be there (rustup);
# - the ONNX Runtime shared library for text queries comes from the PyPI onnxruntime wheel
#   (scripts/setup/fetch-onnxruntime.sh caches it under ~/.cache/lightsplat, where lightsplat finds it);
# - a small venv with plyfile for the tests (scripts/setup/fetch-plyfile.sh, same cache);
# - the web viewer, built from web/ with npm (scripts/setup/build-web.sh) before cargo embeds it.
# Later capabilities (Mesa's software Vulkan for the GPU backend) add their installs here, so CI
# and the Dockerfile get them through this one script.
set -euo pipefail
cd "$(dirname "$0")/.."

if ! command -v cargo >/dev/null 2>&1; then
  echo "setup: cargo not found. Install Rust (rustup) first: this project builds with stable Rust >= 1.88." >&2
  exit 1
fi
echo "setup: $(cargo --version)"
bash scripts/setup/install-system-packages.sh build
lib=$(bash scripts/setup/fetch-onnxruntime.sh)
echo "setup: ONNX Runtime library at $lib"
# Python's plyfile, for the tests that read the exported PLYs the way 3DGS tools do.
py=$(bash scripts/setup/fetch-plyfile.sh)
echo "setup: plyfile in $py"
# The web viewer (npm ci from the lockfile, esbuild): cargo embeds web/dist into the server.
bash scripts/setup/build-web.sh
