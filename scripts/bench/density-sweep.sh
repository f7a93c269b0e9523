#!/usr/bin/env bash
# The density sweep: one synthetic room (the lerf layout, 12 views at 640x480) re-densified to
# 0.3M, 1M, 4M and 10M Gaussians, distilled with the preset's thresholds and with
# `--thresholds auto`, each scored by `eval` (LERF-OVS 2D protocol, 3D IoU). Prints a markdown
# table and the two ratios docs/thresholds.md quotes, and writes the table in place into
# docs/thresholds.md where that page has a generated block for this seed and these counts
# ("seed 0, 0.3M 1M 4M 10M"; scripts/bench/doc_table.py). CPU backend; ~8 minutes per seed on 2
# cores, ~4 GB of disk in WORK_DIR (the 10M scene is 2.5 GB).
#   scripts/bench/density-sweep.sh [WORK_DIR] [SEED] [GAUSSIAN_COUNTS...]
#   LIGHTSPLAT_BIN=path   measure an already-built binary
#   DOC=page              the page to write the table into, from the repository root (default
#                         docs/thresholds.md; empty: none)
set -euo pipefail
cd "$(dirname "$0")/../.."
work=${1:-/tmp/lightsplat-density}
seed=${2:-0}
shift 2 || shift $# || true
counts=${*:-300000 1000000 4000000 10000000}
if [ -n "${LIGHTSPLAT_BIN:-}" ]; then
  bin=$LIGHTSPLAT_BIN
else
  cargo build --release --quiet
  bin=target/release/lightsplat
fi
command -v python3 >/dev/null || { echo "density-sweep: python3 is needed for the table (scripts/setup/install-system-packages.sh build installs it)" >&2; exit 1; }
mkdir -p "$work"
rows="$work/rows-seed$seed.jsonl"
: > "$rows"
for g in $counts; do
  scene="$work/room-s$seed-g$g"
  if [ ! -f "$scene/gt/synth.json" ]; then
    echo "density-sweep: writing $scene ($g Gaussians)" >&2
    $bin -q synth "$scene" --preset lerf --seed "$seed" --gaussians "$g" --views 12 --size 640x480 --no-images
  fi
  for t in preset auto; do
    field="$work/field-s$seed-g$g-$t"
    log="$work/distill-s$seed-g$g-$t.log"
    echo "density-sweep: $g Gaussians, thresholds $t" >&2
    # A field with no clusters is refused (exit 1): that is a row too, with nothing to score.
    if $bin distill "$scene" --out "$field" --thresholds "$t" > "$log" 2>&1; then
      $bin -q eval "$field" "$scene" --json > "$field.eval.json"
    else
      echo '{}' > "$field.eval.json"
    fi
    rss=$(sed -nE 's/.*peak RSS ([0-9.]+) MiB.*/\1/p' "$log" | tail -1)
    python3 - "$g" "$t" "$field" "$log" "${rss:-0}" >> "$rows" <<'EOF'
import json, os, sys
g, t, field, log, rss = sys.argv[1:]
row = {"gaussians": int(g), "thresholds": t, "rss_mib": float(rss)}
meta = os.path.join(field, "meta.json")
if os.path.exists(meta):
    d = json.load(open(meta))["distill"]
    c = d["counts"]
    row.update(contrib=d["params"]["contrib"], noise=d["params"]["noise"],
               kept=c["masks_kept"], reached=c["masks_with_gaussians"], clusters=c["clusters"],
               coverage=100.0 * c["gaussians_assigned"] / c["gaussians"],
               seconds=d["timings"]["total"])
    e = json.load(open(field + ".eval.json"))
    row.update(miou2d=e["selection_2d"]["miou"], macc=e["selection_2d"]["macc_25"],
               miou3d=e["miou_3d"])
else:
    row["error"] = open(log).read().strip().splitlines()[-1]
print(json.dumps(row))
EOF
    rm -rf "$field"
  done
done
python3 - "$rows" "$seed" "${DOC-docs/thresholds.md}" <<'EOF'
import json, sys
sys.path.insert(0, "scripts/bench")
import doc_table
rows = [json.loads(l) for l in open(sys.argv[1])]
print(f"\nDensity sweep, seed {sys.argv[2]} (synth --preset lerf --views 12 --size 640x480), CPU\n")
table = ["| Gaussians | thresholds | τ_contrib | τ_noise | masks kept / reached | clusters | coverage | 2D mIoU | mAcc@.25 | 3D mIoU | distill | peak RSS |",
         "|---|---|---|---|---|---|---|---|---|---|---|---|"]
for r in rows:
    g = f"{r['gaussians'] / 1e6:g}M"
    if "error" in r:
        table.append(f"| {g} | {r['thresholds']} | | | | 0 | | — | — | — | | | ({r['error']})")
        continue
    table.append(f"| {g} | {r['thresholds']} | {r['contrib']:.4g} | {r['noise']} | {r['kept']} / {r['reached']} "
                 f"| {r['clusters']} | {r['coverage']:.1f} % | {r['miou2d']:.1f} | {r['macc']:.1f} | {r['miou3d']:.1f} "
                 f"| {r['seconds']:.1f} s | {r['rss_mib']:.0f} MiB |")
print("\n".join(table))
doc = sys.argv[3]
counts = []
for r in rows:
    c = f"{r['gaussians'] / 1e6:g}M"
    if c not in counts:
        counts.append(c)
name = f"seed {sys.argv[2]}, {' '.join(counts)}"
if doc and doc_table.has_block(doc, name):
    doc_table.write_block(doc, name, "\n".join(table))
    print(f"density-sweep: wrote '{name}' in {doc}", file=sys.stderr)
elif doc:
    print(f"density-sweep: {doc} has no block '{name}'; printed above only", file=sys.stderr)
by = {(r["gaussians"], r["thresholds"]): r for r in rows}
def m(g, t):
    return by.get((g, t), {}).get("miou2d")
if m(1000000, "auto") and m(10000000, "auto"):
    print(f"\nauto: 2D mIoU at 10M / at 1M = {m(10000000, 'auto') / m(1000000, 'auto'):.3f} (target ≥ 0.9)")
if m(1000000, "auto") and m(1000000, "preset"):
    print(f"auto vs preset at 1M: {m(1000000, 'auto'):.1f} vs {m(1000000, 'preset'):.1f} (target: not worse)")
EOF
