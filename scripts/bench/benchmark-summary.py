#!/usr/bin/env python3
"""Markdown tables from the JSON reports `scripts/bench/benchmark-table.sh` leaves in WORK_DIR:
`<preset><seed>-<set>.json` (the output of `lightsplat ablate --set SET --json`) and
`tiny-refinements.json`. Per-seed rows, then means over seeds; 2D figures are the LERF-OVS
protocol's mIoU / mAcc@0.25, 3D the mean IoU over Gaussians, semseg the 3D semantic
segmentation mIoU, coverage the share of Gaussians with a cluster."""

import json
import re
import sys
from collections import defaultdict
from pathlib import Path

COLUMNS = [
    ("top1 2D", lambda r: r["eval_top1"]["selection_2d"]["miou"]),
    ("top1 mAcc", lambda r: r["eval_top1"]["selection_2d"]["macc_25"]),
    ("top1 3D", lambda r: r["eval_top1"]["miou_3d"]),
    ("multi 2D", lambda r: r["eval_multi"]["selection_2d"]["miou"]),
    ("multi mAcc", lambda r: r["eval_multi"]["selection_2d"]["macc_25"]),
    ("multi 3D", lambda r: r["eval_multi"]["miou_3d"]),
    ("semseg", lambda r: (r["eval_top1"].get("semseg") or {}).get("miou")),
    ("clusters", lambda r: r["distill"]["counts"]["clusters"]),
    ("coverage %", lambda r: 100.0 * r["distill"]["counts"]["gaussians_assigned"]
     / max(1, r["distill"]["counts"]["gaussians"])),
    ("distill s", lambda r: r["distill"]["timings"]["total"]),
]


def fmt(v):
    if v is None:
        return "-"
    if isinstance(v, int):
        return str(v)
    return f"{v:.1f}"


def table(title, rows_by_variant, per_seed):
    """rows_by_variant: {variant: [(seed, report)]}, in insertion order."""
    out = [f"#### {title}", ""]
    head = ["variant"] + (["seed"] if per_seed else []) + [c for c, _ in COLUMNS]
    out.append("| " + " | ".join(head) + " |")
    out.append("|" + "---|" * len(head))
    for variant, runs in rows_by_variant.items():
        if per_seed:
            for seed, r in runs:
                out.append("| " + " | ".join([variant, str(seed)] + [fmt(f(r)) for _, f in COLUMNS]) + " |")
        values = []
        for _, f in COLUMNS:
            xs = [f(r) for _, r in runs if f(r) is not None]
            values.append(sum(xs) / len(xs) if xs else None)
        label = f"**{variant}** (mean of {len(runs)})" if per_seed else variant
        out.append("| " + " | ".join([label] + ([""] if per_seed else []) + [fmt(v) for v in values]) + " |")
    out.append("")
    return "\n".join(out)


def main():
    work = Path(sys.argv[1] if len(sys.argv) > 1 else "/tmp/lightsplat-benchmark")
    groups = defaultdict(lambda: defaultdict(list))
    for path in sorted(work.glob("*-*.json")):
        m = re.fullmatch(r"([a-z]+?)(\d+)-([a-z0-9]+)\.json", path.name)
        if not m:
            continue
        preset, seed, set_name = m.group(1), int(m.group(2)), m.group(3)
        for r in json.loads(path.read_text()):
            groups[(preset, set_name)][r["variant"]].append((seed, r))
    parts = []
    for (preset, set_name), variants in sorted(groups.items()):
        what = "the paper's Table 4 (paper method)" if set_name == "table4" else "paper vs refined"
        parts.append(table(f"{preset}, {what}, realistic SAM", variants, per_seed=True))
    tiny = work / "tiny-refinements.json"
    if tiny.is_file():
        variants = defaultdict(list)
        for r in json.loads(tiny.read_text()):
            variants[r["variant"]].append(("tiny", r))
        parts.append(table("scene_tiny, paper vs refined", variants, per_seed=False))
    print("\n".join(parts))


if __name__ == "__main__":
    main()
