#!/usr/bin/env bash
# The ablation's `full` (GPU) profile in its smoke form, within 10 minutes of one GPU (docs/ablations.md):
# variants A-D x 1 seed with the paper model (ResNet-50, 4 x 256x512, E=256, N_d=30, K=6, bf16-mixed), each
# trained on 20 batches of 4, tested on 8 batches of the held-out town, then driven on the first 2 `short` routes
# (300 steps each, network every 2nd step, on the GPU) beside SUMO's driver, the route expert and the constant
# prior. It shows that the GPU path runs end to end; networks trained this briefly do not drive.
#
#   scripts/gpu_ablation_smoke.sh                  # SimTown data generated into data/simtown-full_smoke first
#   DATA=DIR OUT=DIR scripts/gpu_ablation_smoke.sh # a format-v1 dataset with N_d=30 lanes; results in OUT
#
# Needs the project's dependencies (SUMO and Panda3D for the data and the drives) and torch with CUDA; runs from
# a checkout without installing it. Without a CUDA device it says so and exits 3.
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-python3}"
OUT="${OUT:-results/gpu_smoke}"
export PYTHONPATH="$PWD:$PWD/src${PYTHONPATH:+:$PYTHONPATH}"
source scripts/gpu_check.sh
args=(--profile full_smoke --out "$OUT" --no-wandb --drive short --routes 2 --max-steps 300 --perception-period 2)
args+=(--workers 2 --device cuda)
if [[ -n "${DATA:-}" ]]; then args+=(--data "$DATA"); fi
timeout 570 "$PY" -m sweeps.ablations "${args[@]}"
