#!/usr/bin/env bash
# The hostile-client probe of the edit, export and render routes (issue 35), rerun as a script:
# each case against two server binaries on the same data, side by side (status codes, wall
# time, peak RSS during the case, what was left on disk), then /healthz latency and peak RSS
# under 32 concurrent whole-scene requests.
#   scripts/dev/hostile-edits.sh OLD_BIN NEW_BIN
# The scene is the 1M-Gaussian `lerf` room (`lightsplat synth --preset lerf --seed 0
# --no-images`, 24 views instead of 150 so that it distills in minutes; the views only matter
# for the distillation), uploaded once to NEW_BIN and the data directory copied for each run.
# Work folder: HOSTILE_WORK (default /tmp/lightsplat-hostile, ~3 GB). Needs python3 (stdlib).
set -euo pipefail
cd "$(dirname "$0")/../.."
if [ $# -ne 2 ]; then
  echo "usage: scripts/dev/hostile-edits.sh OLD_BIN NEW_BIN" >&2
  exit 2
fi
old=$(realpath "$1")
new=$(realpath "$2")
work=${HOSTILE_WORK:-/tmp/lightsplat-hostile}
mkdir -p "$work"
# Both binaries get the bundled test encoder by path (an older build looks for it beside its
# own source tree).
export LIGHTSPLAT_MODEL=${LIGHTSPLAT_MODEL:-$PWD/models/test-encoder/model.onnx}
if [ ! -f "$work/room/gt/synth.json" ]; then
  echo "hostile-edits: writing the 1M-Gaussian room" >&2
  "$new" -q synth "$work/room" --preset lerf --seed 0 --no-images --views 24
fi
exec python3 scripts/dev/hostile_edits.py "$old" "$new" "$work"
