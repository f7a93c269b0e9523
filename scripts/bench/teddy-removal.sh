#!/usr/bin/env bash
# The teddy-bear removal of docs/whole-objects.md: `edit --text "teddy bear" --mode multi --op
# remove` on a synthetic room, scored against the ground truth per Gaussian (gt/).
#   scripts/bench/teddy-removal.sh FIELD SCENE [TEXT]
# Prints the object's Gaussians, how many of them the edit removed (recall), how many of the
# removed were the object's (precision). The removed set is `select` with the same selector
# (edit removes exactly that selection; the script checks the edited PLY's count against it).
# Environment: LIGHTSPLAT_BIN (default target/release/lightsplat), MODE (default multi).
set -euo pipefail
field=$1
scene=$2
text=${3:-teddy bear}
bin=${LIGHTSPLAT_BIN:-target/release/lightsplat}
mode=${MODE:-multi}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
$bin -q select "$field" --text "$text" --mode "$mode" --format indices > "$tmp/removed.txt"
$bin -q edit "$field" "$scene" --text "$text" --mode "$mode" --op remove --out "$tmp/edited.ply"
python3 - "$scene" "$text" "$tmp/removed.txt" "$tmp/edited.ply" <<'PY'
import array, json, struct, sys
scene, text, removed_path, ply = sys.argv[1:]
raw = open(f"{scene}/gt/gaussian_object.npy", "rb").read()
header_len = struct.unpack("<H", raw[8:10])[0]
gt = array.array("i")
gt.frombytes(raw[10 + header_len:])
objects = json.load(open(f"{scene}/gt/objects.json"))["objects"]
ids = {o["id"] for o in objects if o["class"] == text}
if not ids:
    sys.exit(f"no object of class {text!r} in {scene}/gt/objects.json")
removed = {int(t) for t in open(removed_path).read().split()}
with open(ply, "rb") as f:
    head = b""
    while not head.endswith(b"end_header\n"):
        head += f.readline()
kept = next(int(l.split()[2]) for l in head.decode().splitlines() if l.startswith("element vertex"))
if kept != len(gt) - len(removed):
    sys.exit(f"the edited PLY has {kept} Gaussians, expected {len(gt)} - {len(removed)}")
obj = {i for i, o in enumerate(gt) if o in ids}
hit = len(obj & removed)
recall = hit / len(obj)
precision = hit / len(removed) if removed else 0.0
print(f"{text}: {len(obj)} Gaussians; removed {len(removed)}, of them {hit} the object's: "
      f"recall {recall:.3f}, precision {precision:.3f}")
PY
