#!/usr/bin/env python3
"""Checks that a fixture case is internally consistent (numpy only; no torch, no reference code).

    python3 models/reference/check_fixtures.py crates/preprocess/tests/fixtures/*/

For each case: every RLE covers H*W pixels and its ones add up to `area`; every bbox is the
inclusive box of its mask in XYWH (w = x_max - x_min); the updated levels are a subsequence of
the generator's levels; seg.npy.gz equals the seg map rebuilt from updated.json.gz by LangSplat's
rule (-1 background, later masks overwrite, ids offset by the counts of the earlier levels);
features.npy has one row per updated mask, each of unit L2 norm (to fp16 precision).
Prints one line per case and exits non-zero on the first inconsistency.
"""

import gzip
import io
import json
import sys
from pathlib import Path

import numpy as np


def rle_to_mask(counts, height, width):
    flat = np.zeros(height * width, dtype=bool)
    position, value = 0, False
    for count in counts:
        flat[position : position + count] = value
        position += count
        value = not value
    if position != height * width:
        raise ValueError(f"RLE covers {position} pixels, not {height * width}")
    return flat.reshape(width, height).T


def check_masks(levels, height, width, where):
    decoded = []
    for level_index, level in enumerate(levels):
        masks = []
        for mask_index, m in enumerate(level):
            mask = rle_to_mask(m["counts"], height, width)
            label = f"{where} level {level_index} mask {mask_index}"
            if int(mask.sum()) != m["area"]:
                raise ValueError(f"{label}: area {m['area']} but {mask.sum()} pixels set")
            ys, xs = np.nonzero(mask)
            box = [int(xs.min()), int(ys.min()), int(xs.max() - xs.min()), int(ys.max() - ys.min())]
            if box != m["bbox"]:
                raise ValueError(f"{label}: bbox {m['bbox']} but the mask's is {box}")
            masks.append(mask)
        decoded.append(masks)
    return decoded


def is_subsequence(part, whole):
    keys = iter(json.dumps(m, sort_keys=True) for m in whole)
    return all(any(json.dumps(m, sort_keys=True) == k for k in keys) for m in part)


def check_case(case):
    amg = json.load(gzip.open(case / "amg.json.gz"))
    updated = json.load(gzip.open(case / "updated.json.gz"))
    height, width = updated["height"], updated["width"]
    check_masks(amg["levels"], height, width, "amg")
    masks = check_masks(updated["levels"], height, width, "updated")
    for index, (part, whole) in enumerate(zip(updated["levels"], amg["levels"])):
        if not is_subsequence(part, whole):
            raise ValueError(f"updated level {index} is not a subsequence of the generator's")

    seg = np.load(io.BytesIO(gzip.open(case / "seg.npy.gz").read()))
    if seg.dtype != np.float32 or seg.shape != (4, height, width):
        raise ValueError(f"seg is {seg.dtype} {seg.shape}")
    offset = 0
    for level_index, level in enumerate(masks):
        expected = -np.ones((height, width), np.float32)
        for i, mask in enumerate(level):
            expected[mask] = i + offset
        if not np.array_equal(expected, seg[level_index]):
            raise ValueError(f"seg level {level_index} differs from the masks ({(expected != seg[level_index]).sum()} px)")
        offset += len(level)

    line = f"{case.name}: amg {[len(l) for l in amg['levels']]} updated {[len(l) for l in masks]}"
    features_path = case / "features.npy"
    if features_path.exists():
        features = np.load(features_path)
        if features.shape[0] != offset:
            raise ValueError(f"features has {features.shape[0]} rows, {offset} masks")
        norms = np.linalg.norm(features.astype(np.float64), axis=1)
        if np.abs(norms - 1).max() > 2e-3:
            raise ValueError(f"feature norms range {norms.min()}..{norms.max()}")
        line += f" features {features.dtype} {features.shape}"
    print(line)


def main():
    for arg in sys.argv[1:]:
        try:
            check_case(Path(arg))
        except (ValueError, OSError) as e:
            sys.exit(f"{arg}: {e}")


if __name__ == "__main__":
    main()
