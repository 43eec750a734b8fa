#!/usr/bin/env bash
# GPU part of the efficiency benchmarks, about 2-3 minutes on one H100-class GPU.
#
#   scripts/gpu_bench.sh                 # writes ${OUT:-results}/bench.json and bench.md
#   GPU_BENCH_COMPILE=1 scripts/gpu_bench.sh   # also torch.compile'd C and D, paper config (+1-2 min)
#
# Runs from a checkout without installing it (PYTHONPATH=src); needs torch with CUDA, torchvision,
# numpy and scipy. Timing inputs are a synthetic 30k-point ring scan (--scan ring), so SUMO and
# embreex are not needed on the GPU machine; the LiDAR feature counts (CPU, SimTown) are not rerun.
# If results/bench.json exists (the CPU run), it is copied into OUT first, so the file that comes
# back holds both runs side by side. Without a CUDA device it says so and exits 3.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT="${OUT:-results}"
PY="${PYTHON:-python3}"
export PYTHONPATH="$PWD/src${PYTHONPATH:+:$PYTHONPATH}"
source scripts/gpu_check.sh
mkdir -p "$OUT"
if [[ -f results/bench.json && "$OUT" != "results" ]]; then cp results/bench.json "$OUT/bench.json"; fi
nvidia-smi --query-gpu=name,memory.total,memory.used,clocks.sm --format=csv || true
status=0
timeout 240 "$PY" -m lfp_lightning.bench --device cuda --scan ring --configs tiny,paper \
  --only latency,memory,flops,pillar_throughput --repeats 30 --warmup 5 --out "$OUT" || status=$?
if [[ "${GPU_BENCH_COMPILE:-0}" == "1" ]]; then
  timeout 150 "$PY" -m lfp_lightning.bench --device cuda --scan ring --configs paper --variants C,D \
    --only latency --compile --repeats 30 --warmup 5 --out "$OUT" || status=$?
fi
exit "$status"
