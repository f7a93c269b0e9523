#!/usr/bin/env bash
# Packs what `lightsplat serve` needs of a LangSplat / 3DGS scene into one archive to upload:
#   data/   from DATA (LangSplat -s): sparse/0/ (COLMAP), language_features/, cameras.json if any
#   model/  from MODEL (LangSplat -m): cameras.json, point_cloud/iteration_<highest>/point_cloud.ply
# Nothing else (no images, no other iterations, no checkpoints), links followed.
#   scripts/pack-scene.sh DATA MODEL OUT.tar.gz
#   curl -X POST --data-binary @OUT.tar.gz -H 'content-type: application/gzip' \
#        'http://127.0.0.1:7878/scenes?name=room'
set -euo pipefail
if [ $# -ne 3 ]; then
  echo "usage: scripts/pack-scene.sh DATA MODEL OUT.tar.gz" >&2
  exit 2
fi
data=$(cd "$1" && pwd) || { echo "pack-scene: no data folder $1" >&2; exit 1; }
model=$(cd "$2" && pwd) || { echo "pack-scene: no model folder $2" >&2; exit 1; }
out=$3
[ -d "$data/language_features" ] || { echo "pack-scene: $data/language_features does not exist (LangSplat's preprocessing writes it)" >&2; exit 1; }
ply=""
if [ -f "$model/point_cloud.ply" ]; then
  ply=point_cloud.ply
else
  best=$(ls -d "$model"/point_cloud/iteration_* 2>/dev/null | sed -E 's/.*iteration_//' | grep -E '^[0-9]+$' | sort -n | tail -1 || true)
  [ -n "$best" ] && [ -f "$model/point_cloud/iteration_$best/point_cloud.ply" ] && ply="point_cloud/iteration_$best/point_cloud.ply"
fi
[ -n "$ply" ] || { echo "pack-scene: no point_cloud.ply or point_cloud/iteration_<N>/point_cloud.ply in $model" >&2; exit 1; }
stage=$(mktemp -d)
trap 'rm -rf "$stage"' EXIT
ln -s "$data" "$stage/data"
ln -s "$model" "$stage/model"
files=("data/language_features" "model/$ply")
[ -d "$data/sparse/0" ] && files+=("data/sparse/0")
[ -f "$data/cameras.json" ] && files+=("data/cameras.json")
[ -f "$model/cameras.json" ] && files+=("model/cameras.json")
if [ ! -f "$model/cameras.json" ] && [ ! -d "$data/sparse/0" ] && [ ! -f "$data/cameras.json" ]; then
  echo "pack-scene: no cameras (model/cameras.json, data/sparse/0 or data/cameras.json)" >&2
  exit 1
fi
tar -C "$stage" -czhf "$out" "${files[@]}"
echo "pack-scene: $out ($(du -h "$out" | cut -f1)): ${files[*]}" >&2
