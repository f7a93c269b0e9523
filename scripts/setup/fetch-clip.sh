#!/usr/bin/env bash
# Installs a real OpenCLIP text tower where lightsplat finds it by default, and its image tower
# beside it (for preprocessing: CLIP features of SAM's masks):
#   ${LIGHTSPLAT_CACHE:-~/.cache/lightsplat}/models/ViT-B-16-laion2b_s34b_b88k/{model.onnx,image.onnx,encoder.json}
# (LangSplat's features speak OpenCLIP ViT-B-16 / laion2b_s34b_b88k). Steps: a Python venv under
# the cache, CPU torch (the PyTorch CPU index; PyPI's torch, with its CUDA libraries, when that
# index is unreachable), open_clip_torch, onnx, onnxruntime; models/export_openclip.py exports
# the text tower (variable length) and checks ONNX Runtime's output against open_clip's own
# encode_text on several strings (max |diff| <= 1e-4, else it fails); then `--tower image` exports
# the image tower to image.onnx (unnormalised encode_image, checked the same way) and records it
# in encoder.json's "image_tower" (readers of "name" are unaffected); finally, if a lightsplat
# binary is at hand, `lightsplat embed --encoder` must encode with it.
# Needs the internet (PyPI, and the Hugging Face hub for the weights).
#
#   scripts/setup/fetch-clip.sh                          # ViT-B-16 / laion2b_s34b_b88k
#   scripts/setup/fetch-clip.sh --model ViT-B-32 --pretrained laion2b_s34b_b79k
#   scripts/setup/fetch-clip.sh --random-weights         # no hub: random weights, to test the pipeline
#   scripts/setup/fetch-clip.sh --dest DIR               # install into DIR/<name>/ instead
#   scripts/setup/fetch-clip.sh --no-image               # the text tower only
#   scripts/setup/fetch-clip.sh --python PY              # export with PY (torch, open_clip_torch, onnx,
#                                                        # onnxruntime) instead of the cache's venv
# Random weights install as <model>-random, which lightsplat never picks by default.
set -euo pipefail
cd "$(dirname "$0")/../.."
model=ViT-B-16
pretrained=laion2b_s34b_b88k
random=0
tiny=0
image=1
python=
cache="${LIGHTSPLAT_CACHE:-$HOME/.cache/lightsplat}"
dest="$cache/models"
torch_index="${TORCH_INDEX_URL:-https://download.pytorch.org/whl/cpu}"
while [ $# -gt 0 ]; do
  case "$1" in
    --model) model=$2; shift 2 ;;
    --pretrained) pretrained=$2; shift 2 ;;
    --random-weights) random=1; shift ;;
    --tiny) tiny=1; random=1; shift ;;
    --dest) dest=$2; shift 2 ;;
    --no-image) image=0; shift ;;
    --python) python=$2; shift 2 ;;
    -h|--help) sed -n '2,22p' "$0"; exit 0 ;;
    *) echo "fetch-clip: unknown option $1 (see --help)" >&2; exit 2 ;;
  esac
done
if [ $random -eq 1 ]; then
  name="$model-random"; [ $tiny -eq 1 ] && name="$model-random-tiny"
  export_args=(--model "$model" --pretrained none)
  [ $tiny -eq 1 ] && export_args+=(--tiny)
else
  name="$model-$pretrained"
  export_args=(--model "$model" --pretrained "$pretrained")
fi
out="$dest/$name/model.onnx"
venv="$cache/clip-venv"
log() { echo "fetch-clip: $*" >&2; }

if [ -n "$python" ]; then
  py="$python"
else
  command -v python3 >/dev/null || { log "python3 is missing (scripts/setup/install-system-packages.sh build installs it)"; exit 1; }
  if [ ! -x "$venv/bin/python" ]; then
    log "creating the venv $venv"
    python3 -m venv "$venv"
  fi
  py="$venv/bin/python"
  "$py" -m pip install --quiet --upgrade pip >/dev/null 2>&1 || true
  if ! "$py" -c "import torch" >/dev/null 2>&1; then
    log "installing CPU torch from $torch_index"
    if ! "$py" -m pip install --quiet --timeout 30 --index-url "$torch_index" torch; then
      log "the CPU index is unreachable; installing torch from PyPI (with its CUDA libraries: several GB)"
      "$py" -m pip install --quiet torch
    fi
  fi
  log "installing open_clip_torch, onnx, onnxruntime"
  "$py" -m pip install --quiet open_clip_torch onnx onnxruntime numpy
fi
mkdir -p "$(dirname "$out")"
log "exporting $name to $out"
"$py" models/export_openclip.py "${export_args[@]}" --out "$out"
if [ $image -eq 1 ]; then
  # After the text tower: its encoder.json then exists and gains the "image_tower" entry.
  log "exporting $name's image tower to $(dirname "$out")/image.onnx"
  "$py" models/export_openclip.py "${export_args[@]}" --tower image --out "$(dirname "$out")/image.onnx"
fi
for bin in target/release/lightsplat "$(command -v lightsplat || true)"; do
  if [ -n "$bin" ] && [ -x "$bin" ]; then
    log "checking with $bin embed --encoder $out"
    dim=$("$bin" -q embed "a photo of a cat" --encoder "$out" | "$py" -c "import json,sys; print(len(json.load(sys.stdin)))")
    log "lightsplat encodes with it: dimension $dim"
    break
  fi
done
log "installed $out"
if [ $random -eq 0 ] && [ "$dest" = "$cache/models" ]; then
  log "lightsplat now uses it by default (it says so in its log); LIGHTSPLAT_MODEL or --encoder override"
fi
echo "$out"
