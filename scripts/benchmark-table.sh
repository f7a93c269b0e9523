#!/usr/bin/env bash
# Reproduces the synthetic benchmark table of the README: the full method and the paper's three
# ablations on `lerf`-preset scenes for several seeds, and semantic segmentation on a
# `scannet`-preset scene. Takes ~10 minutes per lerf seed on 2 cores (CPU backend).
#   scripts/benchmark-table.sh [WORK_DIR] [SEEDS...]
set -euo pipefail
cd "$(dirname "$0")/.."
work=${1:-/tmp/lightsplat-benchmark}
shift || true
seeds=${*:-0 1 2}
# LIGHTSPLAT_BIN: measure an already-built binary (e.g. a copy, while the tree is being edited).
if [ -n "${LIGHTSPLAT_BIN:-}" ]; then
  bin=$LIGHTSPLAT_BIN
else
  cargo build --release --quiet
  bin=target/release/lightsplat
fi
mkdir -p "$work"
for s in $seeds; do
  [ -f "$work/lerf$s/gt/synth.json" ] || $bin -q synth "$work/lerf$s" --preset lerf --seed "$s" --no-images
  echo "== lerf seed $s (default lerf preset parameters)"
  $bin -q ablate "$work/lerf$s" --out "$work/lerf$s-fields" --json > "$work/lerf$s-ablate.json"
done
[ -f "$work/scannet0/gt/synth.json" ] || $bin -q synth "$work/scannet0" --preset scannet --seed 0 --no-images
echo "== scannet seed 0 (scannet preset)"
$bin -q ablate "$work/scannet0" --out "$work/scannet0-fields" --preset scannet --json > "$work/scannet0-ablate.json"
