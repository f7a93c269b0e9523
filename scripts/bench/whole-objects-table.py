#!/usr/bin/env python3
"""Markdown tables of `ablate --set methods --json` reports (scripts/bench/whole-objects.sh):
per preset and view count, the mean over seeds of each variant's coverage, multi-mode 3D
recall / precision / mIoU, 2D mIoU under top-1 and multi, and semseg; then the same per seed.

  whole-objects-table.py REPORT.json...   (names PRESET SEED-VIEWS.json, e.g. lerf0-40.json)
"""
import json
import re
import sys
from collections import defaultdict

COLS = [
    ("cover %", lambda r: r["eval_multi"]["coverage"]["objects"]),
    ("whole %", lambda r: r["eval_multi"]["coverage"]["whole"]),
    ("floaters %", lambda r: r["eval_multi"]["coverage"]["floaters"]),
    ("3D recall", lambda r: r["eval_multi"]["recall_3d"]),
    ("3D precision", lambda r: r["eval_multi"]["precision_3d"]),
    ("multi 3D", lambda r: r["eval_multi"]["miou_3d"]),
    ("multi 2D", lambda r: r["eval_multi"]["selection_2d"]["miou"]),
    ("top-1 2D", lambda r: r["eval_top1"]["selection_2d"]["miou"]),
    ("top-1 3D", lambda r: r["eval_top1"]["miou_3d"]),
    ("semseg", lambda r: r["eval_top1"]["semseg"]["miou"]),
    ("clusters", lambda r: r["distill"]["counts"]["clusters"]),
]


def main(paths):
    groups = defaultdict(lambda: defaultdict(list))  # (preset, views) -> variant -> rows
    per_seed = []
    for p in sorted(paths):
        m = re.search(r"([a-z]+)(\d+)-(\w+)\.json$", p)
        if not m:
            sys.exit(f"{p}: expected PRESET SEED-VIEWS.json")
        preset, seed, views = m.group(1), int(m.group(2)), m.group(3)
        for row in json.load(open(p)):
            vals = [f(row) for _, f in COLS]
            groups[(preset, views)][row["variant"]].append(vals)
            per_seed.append((preset, views, seed, row["variant"], vals))
    head = "| variant | " + " | ".join(c for c, _ in COLS) + " |"
    rule = "|---" * (len(COLS) + 1) + "|"
    for (preset, views), variants in sorted(groups.items()):
        n = len(next(iter(variants.values())))
        print(f"\n{preset}, {views} views, mean of {n} seeds:\n")
        print(head)
        print(rule)
        for v, rows in variants.items():
            means = [sum(col) / len(col) for col in zip(*rows)]
            cells = [f"{x:.0f}" if c == "clusters" else f"{x:.1f}" for (c, _), x in zip(COLS, means)]
            print(f"| {v} | " + " | ".join(cells) + " |")
    print("\nPer seed:\n")
    print("| preset | views | seed " + head)
    print("|---|---|---" + rule)
    for preset, views, seed, v, vals in per_seed:
        cells = [f"{x:.0f}" if c == "clusters" else f"{x:.1f}" for (c, _), x in zip(COLS, vals)]
        print(f"| {preset} | {views} | {seed} | {v} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    main(sys.argv[1:])
