#!/usr/bin/env bash
# One-shot GPU benchmark for a machine with a real GPU (e.g. an NVIDIA card with its Vulkan
# driver): builds, synthesises a `lerf`-preset scene (1M Gaussians, 150 views at 986x730),
# and benches the CPU and GPU backends side by side on it (distill per stage, ratio to a plain
# render, peak memory). The paper's anchor: 4.2 s per scene on one RTX 4090.
#   scripts/bench/gpu-bench.sh [WORK_DIR] [RUNS]
set -euo pipefail
cd "$(dirname "$0")/../.."
work=${1:-/tmp/lightsplat-gpu-bench}
runs=${2:-3}
bash scripts/setup.sh >&2
cargo build --release --quiet
bin=target/release/lightsplat
if command -v nvidia-smi >/dev/null 2>&1; then nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader; fi
[ -f "$work/lerf0/gt/synth.json" ] || $bin -q synth "$work/lerf0" --preset lerf --seed 0 --no-images
export WGPU_BACKEND="${WGPU_BACKEND:-vulkan}"
$bin bench "$work/lerf0" --backend "${BACKENDS:-gpu,cpu}" --runs "$runs"
