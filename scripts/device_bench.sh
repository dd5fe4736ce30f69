#!/usr/bin/env bash
# The GPU figures of the fused kernel and of asynchronous expansions, on a machine with a GPU.
#
# Build the binary on the development machine (a cold release build with wgpu is ~25 min on 2
# cores, too long for a short device lease) and carry it:
#   cargo build --release --features wgpu && strip -o runs/pachs-release target/release/pachs
# then on the GPU machine, from the repository root:
#   scripts/device_bench.sh runs/pachs-release "$OUT"
# Writes into OUT: the adapter (vulkaninfo / nvidia-smi), bench_inference_gpu.json (fused vs
# Burn's wgpu vs flex by batch size; the Panda model's shapes 16 -> 256, 256 -> 7, K = 16; the
# GPU's default layout, cooperative), bench_inference_gpu_tiled.json (the tiled layout) and
# bench_async_pusht_gpu.json (PACHS with the fused backend, blocking vs in flight 16).
# Nothing here is timed by a test; the JSON files are what docs/ records.
set -euo pipefail
BIN=${1:?usage: scripts/device_bench.sh PACHS_BINARY OUT_DIR}
OUT=${2:?usage: scripts/device_bench.sh PACHS_BINARY OUT_DIR}
mkdir -p "$OUT"
(nvidia-smi || true) > "$OUT/nvidia-smi.txt" 2>&1
(vulkaninfo --summary || true) > "$OUT/vulkaninfo.txt" 2>&1
# The kernel picks the hardware adapter; WGPU_BACKEND=vulkan keeps wgpu off GL (vulkaninfo.txt
# says whether the NVIDIA driver or only lavapipe answered).
export WGPU_BACKEND=${WGPU_BACKEND:-vulkan}
timeout 300 "$BIN" bench inference --backend fused,wgpu,cpu --obs 16 --act 7 \
  --hidden 256,256 --layer-norm --json > "$OUT/bench_inference_gpu.json" 2> "$OUT/bench_inference_gpu.err" || true
# The tiled layout (the one lavapipe gets) on the GPU too, fused only: which layout a GPU wants.
PACHS_FUSED_KERNEL=tiled timeout 120 "$BIN" bench inference --backend fused --obs 16 --act 7 \
  --hidden 256,256 --layer-norm --json > "$OUT/bench_inference_gpu_tiled.json" 2> "$OUT/bench_inference_gpu_tiled.err" || true
PACHS_BACKEND=fused timeout 240 "$BIN" bench async --domain pusht --instances 8 --budget 20000 \
  --threads 2,8 --in-flight 0,16 --latency-us 0 --json \
  > "$OUT/bench_async_pusht_gpu.json" 2> "$OUT/bench_async_pusht_gpu.err" || true
ls -la "$OUT"
# Each bench's `|| true` lets the others run; the exit status says whether all three wrote JSON.
[ -s "$OUT/bench_inference_gpu.json" ] && [ -s "$OUT/bench_inference_gpu_tiled.json" ] \
  && [ -s "$OUT/bench_async_pusht_gpu.json" ]
