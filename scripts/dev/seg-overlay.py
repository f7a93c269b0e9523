#!/usr/bin/env python3
"""Draws a photo's four LangSplat levels (default, s, m, l) from its `_s.npy` as a 2x2 grid:
one colour per mask id, over the photo. For docs pictures of `lightsplat preprocess` output.

    python3 scripts/dev/seg-overlay.py PHOTO LANGUAGE_FEATURES/<name>_s.npy OUT.png
(needs numpy and Pillow)
"""
import sys

import numpy as np
from PIL import Image, ImageDraw


def main():
    if len(sys.argv) != 4:
        sys.exit(__doc__)
    photo = np.asarray(Image.open(sys.argv[1]).convert("RGB"), dtype=np.float32)
    seg = np.load(sys.argv[2])
    if seg.ndim != 3 or seg.shape[0] != 4 or seg.shape[1:] != photo.shape[:2]:
        sys.exit(f"{sys.argv[2]}: shape {seg.shape}, expected (4, {photo.shape[0]}, {photo.shape[1]})")
    rng = np.random.default_rng(7)
    colours = rng.integers(40, 256, size=(int(seg.max()) + 2, 3)).astype(np.float32)
    tiles = []
    for level, name in enumerate(["default", "s", "m", "l"]):
        ids = seg[level].astype(np.int64)
        out = photo.copy()
        inside = ids >= 0
        out[inside] = 0.45 * photo[inside] + 0.55 * colours[ids[inside]]
        tile = Image.fromarray(out.clip(0, 255).astype(np.uint8))
        n = len(np.unique(ids[inside]))
        ImageDraw.Draw(tile).text((4, 2), f"{name}: {n}", fill=(255, 255, 255))
        tiles.append(tile)
    h, w = photo.shape[:2]
    grid = Image.new("RGB", (2 * w, 2 * h))
    for i, tile in enumerate(tiles):
        grid.paste(tile, ((i % 2) * w, (i // 2) * h))
    grid.save(sys.argv[3])


if __name__ == "__main__":
    main()
