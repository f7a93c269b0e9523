#!/usr/bin/env bash
# Reproduces the benchmark tables of docs/benchmarks.md on the realistic synthetic benchmark
# (`synth --sam realistic`, docs/synthetic-benchmark.md):
#   1. the paper's Table 4 (full method and its three ablations, paper method) per seed;
#   2. paper vs refined, and refined without each refinement (docs/refined-method.md);
# for the lerf and scannet presets, then paper vs refined on scene_tiny when the shared test data
# is there. Per-seed JSON reports and the tables (markdown) land in WORK_DIR, and each table
# docs/benchmarks.md has a generated block for (the same set, presets, seeds and view count) is
# rewritten there in place (scripts/bench/benchmark-summary.py).
#   scripts/bench/benchmark-table.sh [WORK_DIR] [SEEDS...]
# Environment: VIEWS (training views per scene; default the preset's own: lerf 150, scannet
# 120; one WORK_DIR holds scenes of one view count), PRESETS (default "lerf scannet"), SETS
# (default "table4 refinements"), LIGHTSPLAT_BIN (measure an already-built binary, e.g. a copy
# while the tree is being edited), DOC (the page to write the tables into, from the repository
# root; default docs/benchmarks.md, empty for none).
# Measured here (2 cores, CPU backend): VIEWS=40 SETS=refinements, 3 seeds of both presets, about
# an hour; the presets' own view counts take 15-25 min per lerf seed and set, 5-8 per scannet one.
set -euo pipefail
cd "$(dirname "$0")/../.."
work=${1:-/tmp/lightsplat-benchmark}
shift || true
seeds=${*:-0 1 2}
presets=${PRESETS:-lerf scannet}
sets=${SETS:-table4 refinements}
if [ -n "${LIGHTSPLAT_BIN:-}" ]; then
  bin=$LIGHTSPLAT_BIN
else
  cargo build --release --quiet
  bin=target/release/lightsplat
fi
views_arg=()
[ -n "${VIEWS:-}" ] && views_arg=(--views "$VIEWS")
mkdir -p "$work"
# The scenes are made once per WORK_DIR, so a WORK_DIR holds one view count; the tables' names
# say which (views.txt, read by the summary).
views_tag=${VIEWS:-preset}
if [ -f "$work/views.txt" ] && [ "$(cat "$work/views.txt")" != "$views_tag" ]; then
  echo "benchmark-table: $work holds scenes made with VIEWS=$(cat "$work/views.txt"), not $views_tag; use another WORK_DIR" >&2
  exit 2
fi
echo "$views_tag" >"$work/views.txt"
for preset in $presets; do
  for s in $seeds; do
    d="$work/$preset$s"
    [ -f "$d/gt/synth.json" ] || $bin -q synth "$d" --preset "$preset" --seed "$s" --no-images \
      --sam realistic "${views_arg[@]}"
    for set in $sets; do
      echo "== $preset seed $s, $set"
      $bin -q ablate "$d" --out "$d-$set-fields" --preset "$preset" --set "$set" --json \
        > "$work/$preset$s-$set.json"
      rm -rf "$d-$set-fields"
    done
  done
done
tiny=../shared/testdata/scene_tiny
if [ -f "$tiny/gt/queries.json" ]; then
  echo "== scene_tiny, refinements (noise 50, iou 0.35, feat 0.8 as in docs/cli.md, Use)"
  $bin -q ablate "$tiny" --out "$work/tiny-fields" --noise 50 --iou 0.35 --feat 0.8 \
    --set refinements --json > "$work/tiny-refinements.json"
  rm -rf "$work/tiny-fields"
fi
doc=${DOC-docs/benchmarks.md}
python3 scripts/bench/benchmark-summary.py "$work" ${doc:+--doc "$doc"} | tee "$work/tables.md"
