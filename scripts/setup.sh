#!/usr/bin/env bash
# Installs what LightSplat needs on a fresh Debian 12 machine. Idempotent; prints what it does.
# Today the core engine needs only the Rust toolchain. Later capabilities (ONNX Runtime, Mesa's
# software Vulkan) add their installs here, so CI and the Dockerfile get them through this script.
set -euo pipefail

if ! command -v cargo >/dev/null 2>&1; then
  echo "setup: cargo not found. Install Rust (rustup) first: this project builds with stable Rust >= 1.85." >&2
  exit 1
fi
echo "setup: $(cargo --version)"
