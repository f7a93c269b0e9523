#!/usr/bin/env bash
# Debian packages LightSplat needs, installed only when missing (idempotent). The same script
# runs in CI (through scripts/setup.sh --test) and in both stages of docker/Dockerfile, so the
# image is built by the steps CI exercises.
#   scripts/setup/install-system-packages.sh build     # building and running: python3 + pip + venv (fetching ONNX Runtime, CLIP),
#                                                      # ca-certificates, Mesa >= 25 lavapipe (software Vulkan),
#                                                      # Node + npm (the web viewer)
#   scripts/setup/install-system-packages.sh test      # build's, and what only the tests need: Chromium + chromedriver
#                                                      # (the viewer's test), strace (the durability test), nats-server
#                                                      # (the distributed mode's integration tests: JetStream)
#   scripts/setup/install-system-packages.sh runtime   # running the server image: ca-certificates, curl (health
#                                                      # check), Mesa >= 25 lavapipe for hosts without a GPU
# Mesa comes from bookworm-backports: bookworm's Mesa 22.3 silently truncates shader loops after
# 65 535 iterations per invocation, which corrupts long per-tile loops (tests keep a canary).
set -euo pipefail
role=${1:-build}
need=()
have_cmd() { command -v "$1" >/dev/null 2>&1; }
case "$role" in
  build|test)
    have_cmd python3 || need+=(python3)
    python3 -m pip --version >/dev/null 2>&1 || need+=(python3-pip)
    # scripts/setup/fetch-clip.sh makes a venv (Debian's python3 needs python3-venv for that).
    python3 -c "import ensurepip, venv" >/dev/null 2>&1 || need+=(python3-venv)
    [ -e /etc/ssl/certs/ca-certificates.crt ] || need+=(ca-certificates)
    # The web viewer: built with Node and npm (web/), tested in headless Chromium.
    have_cmd node || need+=(nodejs)
    have_cmd npm || need+=(npm)
    if [ "$role" = test ]; then
      have_cmd chromium || need+=(chromium)
      have_cmd chromedriver || need+=(chromium-driver)
      # The durability test traces the server's fsyncs and renames.
      have_cmd strace || need+=(strace)
      # The distributed mode (serve --nats) is tested against a real JetStream server.
      have_cmd nats-server || need+=(nats-server)
    fi
    ;;
  runtime)
    [ -e /etc/ssl/certs/ca-certificates.crt ] || need+=(ca-certificates)
    have_cmd curl || need+=(curl)
    ;;
  *)
    echo "install-system-packages: unknown role '$role' (build, test or runtime)" >&2
    exit 2
    ;;
esac
# Mesa's lavapipe, major version >= 25 (every role).
mesa_major() {
  dpkg-query -W -f='${Version}' mesa-vulkan-drivers 2>/dev/null | sed -E 's/^([0-9]+:)?([0-9]+).*/\2/'
}
want_mesa=0
m=$(mesa_major || true)
if [ -z "$m" ] || [ "$m" -lt 25 ]; then want_mesa=1; fi
if [ ${#need[@]} -eq 0 ] && [ $want_mesa -eq 0 ]; then
  echo "install-system-packages ($role): nothing missing (Mesa $(dpkg-query -W -f='${Version}' mesa-vulkan-drivers))" >&2
  exit 0
fi
if [ "$(id -u)" -ne 0 ] && ! have_cmd sudo; then
  echo "install-system-packages ($role): missing ${need[*]}; install them (apt-get install ${need[*]}) or rerun as root" >&2
  exit 1
fi
SUDO=""
[ "$(id -u)" -ne 0 ] && SUDO=sudo
export DEBIAN_FRONTEND=noninteractive
if [ $want_mesa -eq 1 ]; then
  # bookworm-backports beside the machine's own Debian source (same mirror and keyring).
  list=/etc/apt/sources.list.d/lightsplat-bookworm-backports.sources
  if ! grep -rqs "bookworm-backports" /etc/apt/sources.list /etc/apt/sources.list.d/; then
    uri=$(grep -hsE '^URIs:.*debian/?$' /etc/apt/sources.list.d/*.sources | head -1 | awk '{print $2}')
    [ -n "$uri" ] || uri=$(grep -hsE '^deb .*debian/? bookworm' /etc/apt/sources.list | head -1 | awk '{print $2}')
    [ -n "$uri" ] || uri=http://deb.debian.org/debian
    echo "install-system-packages: adding bookworm-backports from $uri" >&2
    printf 'Types: deb\nURIs: %s\nSuites: bookworm-backports\nComponents: main\nSigned-By: /usr/share/keyrings/debian-archive-keyring.gpg\n' "$uri" | $SUDO tee "$list" >/dev/null
  fi
fi
echo "install-system-packages ($role): installing ${need[*]}${need[*]:+ }$( [ $want_mesa -eq 1 ] && echo 'mesa-vulkan-drivers (bookworm-backports)')" >&2
$SUDO apt-get update -qq
if [ ${#need[@]} -gt 0 ]; then
  $SUDO apt-get install -y -qq --no-install-recommends "${need[@]}"
fi
if [ $want_mesa -eq 1 ]; then
  $SUDO apt-get install -y -qq --no-install-recommends -t bookworm-backports mesa-vulkan-drivers libvulkan1
  m=$(mesa_major || true)
  if [ -z "$m" ] || [ "$m" -lt 25 ]; then
    echo "install-system-packages: mesa-vulkan-drivers is ${m:-missing} after install; need >= 25" >&2
    exit 1
  fi
fi
