#!/usr/bin/env bash
# Side-by-side CPU timings of two lightsplat binaries on the same scenes, run alternately
# (old, new, old, new, ...) so that load from anything else on the machine hits both alike.
# Prints medians and the old/new ratio per figure, then checks that both distill to the same
# bytes (field.safetensors) and the same counts (meta.json). Last, the medians of every scene
# as one markdown table in docs/performance.md's layout (a column group per scene, labelled with
# its folder's name and resolution); with DOC_BLOCK=NAME that table is also written in place
# into the block NAME of DOC (default docs/performance.md; scripts/bench/doc_table.py).
#
#   scripts/bench/perf-compare.sh OLD_BIN NEW_BIN RUNS SCENE...
#
# e.g. scripts/bench/perf-compare.sh /tmp/lightsplat-old target/release/lightsplat 3 /tmp/sc /tmp/lerf
set -euo pipefail
old=$1 new=$2 runs=$3
shift 3
here=$(cd "$(dirname "$0")" && pwd)
labels=("distill total, s" "render+inject, s" "plain alpha render, all views, s" "ratio distill / plain alpha" "clusters")
head_row="| |" rule="|---|"
declare -A cells
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
figure() { # FILE LABEL -> the bench table's value for LABEL
    grep -F "  $2" "$1" | head -1 | awk '{print $NF}'
}
median() { sort -g | awk '{v[NR]=$1} END {print (NR%2) ? v[(NR+1)/2] : (v[NR/2]+v[NR/2+1])/2}'; }
for scene in "$@"; do
    for r in $(seq "$runs"); do
        for which in old new; do
            bin=${!which}
            "$bin" bench "$scene" --runs 1 --backend cpu --text-runs 1 -q >"$work/$which.$r" 2>/dev/null
        done
    done
    echo "scene $scene: $(head -1 "$work/old.1" | sed 's/^scene: [^(]*//'), $runs alternating runs each"
    size=$(head -1 "$work/old.1" | sed -nE 's/.* views at ([0-9]+)x([0-9]+).*/\1×\2/p')
    head_row+=" $(basename "$scene") $size old | new | old/new |" rule+="---|---|---|"
    printf '  %-34s %10s %10s %8s\n' figure old new old/new
    for label in "${labels[@]}"; do
        o=$(for r in $(seq "$runs"); do figure "$work/old.$r" "$label"; done | median)
        n=$(for r in $(seq "$runs"); do figure "$work/new.$r" "$label"; done | median)
        ratio=$(awk -v o="$o" -v n="$n" 'BEGIN {printf "%.2f", o / n}')
        printf '  %-34s %10s %10s %8s\n' "$label" "$o" "$n" "$ratio"
        case "$label" in
            "distill total, s") ratio="**$ratio**" ;;
            "ratio distill / plain alpha" | clusters) ratio="" ;;
        esac
        cells[$label]+=" $o | $n | ${ratio:+$ratio }|"
    done
    for which in old new; do
        "${!which}" distill "$scene" --backend cpu --out "$work/field.$which" -q
    done
    if cmp -s "$work/field.old/field.safetensors" "$work/field.new/field.safetensors"; then
        echo "  field.safetensors: identical"
    else
        echo "  field.safetensors: DIFFERENT"
    fi
    counts() { python3 -c 'import json,sys; d=json.load(open(sys.argv[1])); print(json.dumps(d["distill"]["counts"], sort_keys=True))' "$1"; }
    if [ "$(counts "$work/field.old/meta.json")" = "$(counts "$work/field.new/meta.json")" ]; then
        echo "  meta.json counts: identical ($(counts "$work/field.new/meta.json" | cut -c1-120)...)"
    else
        echo "  meta.json counts: DIFFERENT"
    fi
done
table=$work/table.md
{
    echo "$head_row"
    echo "$rule"
    for label in "${labels[@]}"; do echo "| $label |${cells[$label]}"; done
} >"$table"
echo
cat "$table"
if [ -n "${DOC_BLOCK:-}" ]; then
    python3 "$here/doc_table.py" "${DOC:-$here/../../docs/performance.md}" "$DOC_BLOCK" "$table"
fi
