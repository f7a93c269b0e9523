#!/usr/bin/env bash
# The whole-object tables of docs/whole-objects.md: paper, refined (with `whole`) and
# refined-coverage (refined as it was before `whole`: `--with coverage --without whole`) on the
# realistic synthetic benchmark, `ablate --set methods` per preset and seed, then one markdown
# table of the means (scripts/bench/whole-objects-table.py).
#   scripts/bench/whole-objects.sh [WORK_DIR] [SEEDS...]
# Environment: VIEWS (training views; default the preset's own), PRESETS (default "lerf
# scannet"), LIGHTSPLAT_BIN (an already-built binary).
set -euo pipefail
cd "$(dirname "$0")/../.."
work=${1:-/tmp/lightsplat-whole}
shift || true
seeds=${*:-0 1 2}
presets=${PRESETS:-lerf scannet}
if [ -n "${LIGHTSPLAT_BIN:-}" ]; then
  bin=$LIGHTSPLAT_BIN
else
  cargo build --release --quiet
  bin=target/release/lightsplat
fi
views_arg=()
[ -n "${VIEWS:-}" ] && views_arg=(--views "$VIEWS")
tag=${VIEWS:-preset}
mkdir -p "$work"
for preset in $presets; do
  for s in $seeds; do
    d="$work/$preset$s-$tag"
    [ -f "$d/gt/synth.json" ] || $bin -q synth "$d" --preset "$preset" --seed "$s" --no-images \
      --sam realistic "${views_arg[@]}"
    echo "== $preset seed $s, views $tag" >&2
    $bin -q ablate "$d" --out "$d-fields" --preset "$preset" --set methods --json \
      > "$work/$preset$s-$tag.json"
    rm -rf "$d-fields" "$d"
  done
done
python3 scripts/bench/whole-objects-table.py "$work"/*.json | tee "$work/tables.md"
