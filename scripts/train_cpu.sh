#!/usr/bin/env bash
# The `cpu` recipe from nothing (docs/training_cpu.md): SimTown data, training, held-out test, the constant
# per-slot prior on the same frames, and the exported checkpoint. Everything goes to runs/cpu/; the exported
# model to checkpoints/lfp_cpu.ckpt. Resumable: after an interruption run the same command again (finished
# routes are kept, training continues from runs/cpu/checkpoints/last.ckpt with the same shuffle order).
#   scripts/train_cpu.sh          # about 85 min on 2 quiet CPU cores (7 min data, ~75 min training)
#   PERTURB=0 scripts/train_cpu.sh   # the same recipe without perturbed frames (the covariate-shift comparison)
set -euo pipefail
cd "$(dirname "$0")/.."
RUN=runs/cpu  # configs/cpu.yaml writes its logs and checkpoints here
PERTURB=${PERTURB:-0.5}  # share of training frames rendered from a perturbed ego pose
TRAIN_TOWNS=(town_grid town_grid_wide town_grid_mixed town_spider town_spider_priority town_random
  town_random_priority town_boulevard)
SIZES=(--width 128 --height 64 --n-lanes 8 --n-points 20 --workers 2 --no-progress)
stamp() { echo "[train_cpu $(date -u +%H:%M:%S)] $*"; }

stamp "SimTown training data: 300 routes x 24 frames in 8 towns, a share $PERTURB of the frames from perturbed poses"
lfp generate --out "$RUN/data/train" --towns "${TRAIN_TOWNS[@]}" --routes 300 --frames-per-route 24 \
  --perturb "$PERTURB" --seed 11 "${SIZES[@]}"
stamp "held-out town_eval: 16 routes x 24 frames, a seed the training never used, no perturbation"
lfp generate --out "$RUN/data/eval" --towns town_eval --test-towns town_eval --routes 16 --frames-per-route 24 \
  --seed 1001 "${SIZES[@]}"

resume=()
if [ -f "$RUN/checkpoints/last.ckpt" ]; then resume=(--ckpt_path last); fi
stamp "training (configs/cpu.yaml) ${resume[*]}"
lfp fit --config configs/cpu.yaml --data.data_dir "$RUN/data/train" "${resume[@]}"

stamp "test on the held-out town"
lfp test --config configs/cpu.yaml --data.data_dir "$RUN/data/eval" --trainer.logger false \
  --ckpt_path "$RUN/checkpoints/last.ckpt"
stamp "constant per-slot prior on the same frames"
lfp baseline --train "$RUN/data/train" --test "$RUN/data/eval" --out "$RUN/baseline_metrics.json" \
  --save checkpoints/lfp_cpu_prior.npz
lfp export "$RUN/checkpoints/last.ckpt" checkpoints/lfp_cpu.ckpt --rig "$RUN/data/train"
stamp "done"
