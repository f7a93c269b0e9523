#!/usr/bin/env bash
# Debian packages LightSplat needs, installed only when missing (idempotent). The same script
# runs in CI (through scripts/setup.sh) and in both stages of docker/Dockerfile, so the image
# is built by the steps CI exercises.
#   scripts/install-system-packages.sh build     # building and testing: python3 + pip (fetching ONNX Runtime), ca-certificates
#   scripts/install-system-packages.sh runtime   # running the server image: ca-certificates, curl (health check)
# Later capabilities add their packages here (Mesa's software Vulkan for the GPU backend).
set -euo pipefail
role=${1:-build}
need=()
have_cmd() { command -v "$1" >/dev/null 2>&1; }
case "$role" in
  build)
    have_cmd python3 || need+=(python3)
    python3 -m pip --version >/dev/null 2>&1 || need+=(python3-pip)
    [ -e /etc/ssl/certs/ca-certificates.crt ] || need+=(ca-certificates)
    ;;
  runtime)
    [ -e /etc/ssl/certs/ca-certificates.crt ] || need+=(ca-certificates)
    have_cmd curl || need+=(curl)
    ;;
  *)
    echo "install-system-packages: unknown role '$role' (build or runtime)" >&2
    exit 2
    ;;
esac
if [ ${#need[@]} -eq 0 ]; then
  echo "install-system-packages ($role): nothing missing" >&2
  exit 0
fi
if [ "$(id -u)" -ne 0 ] && ! have_cmd sudo; then
  echo "install-system-packages ($role): missing ${need[*]}; install them (apt-get install ${need[*]}) or rerun as root" >&2
  exit 1
fi
SUDO=""
[ "$(id -u)" -ne 0 ] && SUDO=sudo
echo "install-system-packages ($role): installing ${need[*]}" >&2
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq --no-install-recommends "${need[@]}"
