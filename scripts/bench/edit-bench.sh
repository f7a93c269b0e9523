#!/usr/bin/env bash
# Edit and export speed beside a plain copy of the same PLY, in one run: median of RUNS wall
# times per command, its ratio to `dd` (read and write every byte), and peak RSS against the
# PLY's size.
#   scripts/bench/edit-bench.sh [SCENE FIELD] [RUNS]
# Without SCENE/FIELD: the 1M-Gaussian, SH degree 3 `lerf` room (synth + distill, ~6 min once)
# under /tmp/lightsplat-edit-bench. Outputs go beside the scene's PLY (the same disk).
set -euo pipefail
cd "$(dirname "$0")/../.."
if [ -n "${LIGHTSPLAT_BIN:-}" ]; then
  bin=$LIGHTSPLAT_BIN
else
  cargo build --release --quiet
  bin=$PWD/target/release/lightsplat
fi
if [ $# -ge 2 ]; then
  scene=$1 field=$2 runs=${3:-3}
else
  work=/tmp/lightsplat-edit-bench
  scene=$work/room field=$work/room-field runs=${1:-3}
  [ -f "$scene/gt/synth.json" ] || $bin -q synth "$scene" --preset lerf --seed 0 --no-images
  [ -f "$field/meta.json" ] || $bin -q distill "$scene" --out "$field"
fi
ply=""
for p in "$scene"/point_cloud.ply "$scene"/point_cloud/iteration_*/point_cloud.ply; do
  [ -f "$p" ] && ply=$p
done
[ -n "$ply" ] || { echo "edit-bench: no point_cloud.ply under $scene" >&2; exit 1; }
out=$(dirname "$ply")/edit-bench-out
mkdir -p "$out"
trap 'rm -rf "$out"' EXIT
size=$(stat -c %s "$ply")
# Warm the page cache once, so every command reads from memory and writes the same way.
cat "$ply" > /dev/null
median() { sort -n | awk '{ a[NR] = $1 } END { print a[int((NR + 1) / 2)] }'; }
# run NAME CMD...: RUNS timings; RSS from the command's own "peak RSS" line (not for cp).
declare -A secs rss
run() {
  local name=$1; shift
  local times=() r="-"
  for _ in $(seq "$runs"); do
    local t0 t1 log
    t0=$(date +%s.%N)
    log=$("$@" 2>&1 >/dev/null) || { echo "edit-bench: $name failed: $log" >&2; exit 1; }
    t1=$(date +%s.%N)
    times+=("$(echo "$t1 - $t0" | bc -l)")
    r=$(echo "$log" | sed -nE 's/.*peak RSS ([0-9.]+) MiB.*/\1/p' | tail -1)
    rm -rf "$out"/*
  done
  secs[$name]=$(printf '%s\n' "${times[@]}" | median)
  rss[$name]=${r:--}
}
sel=(--clusters 0,1,2,3,4,5,6,7)
# dd: every byte read and written through user space, as the edit does (cp may use
# copy_file_range and never touch the data).
run "dd" dd if="$ply" of="$out/copy.ply" bs=1M status=none
run "cp" cp "$ply" "$out/copy.ply"
run "edit recolor" "$bin" edit "$field" --ply "$ply" "${sel[@]}" --op recolor=#ffd000 --out "$out/e.ply"
run "edit remove" "$bin" edit "$field" --ply "$ply" "${sel[@]}" --op remove --out "$out/e.ply"
run "edit rotate+scale" "$bin" edit "$field" --ply "$ply" "${sel[@]}" --op rotate=0,0,1,30 --op scale=1.5 --out "$out/e.ply"
run "export labels" "$bin" export "$field" --ply "$ply" --as labels --out "$out/e.ply"
run "export colors" "$bin" export "$field" --ply "$ply" --as colors --out "$out/e.ply"
n=$(head -c 4096 "$ply" | tr -c '[:print:]\n' '\n' | sed -n 's/^element vertex //p' | head -1)
printf 'edit-bench: %s (%s Gaussians, %.1f MB), median of %s runs, page cache warm\n' "$ply" "$n" "$(echo "$size / 1000000" | bc -l)" "$runs"
printf '%-20s %8s %8s %10s %10s\n' command seconds "vs dd" "RSS MiB" "RSS/PLY"
for name in "dd" "cp" "edit recolor" "edit remove" "edit rotate+scale" "export labels" "export colors"; do
  s=${secs[$name]} r=${rss[$name]}
  ratio=$(echo "$s / ${secs[dd]}" | bc -l)
  if [ "$r" = "-" ]; then frac="-"; else frac=$(printf '%.2f' "$(echo "$r * 1048576 / $size" | bc -l)"); fi
  printf '%-20s %8.2f %8.2f %10s %10s\n' "$name" "$s" "$ratio" "$r" "$frac"
done
