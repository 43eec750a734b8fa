#!/usr/bin/env bash
# The `cpu` recipe from nothing (docs/training_cpu.md): SimTown data, training, held-out test, the constant
# per-slot prior on the same frames, and the exported checkpoint. Everything goes to runs/cpu/; the exported
# model to checkpoints/lfp_cpu.ckpt. Resumable: after an interruption run the same command again (finished
# routes are kept, training continues from runs/cpu/checkpoints/last.ckpt with the same shuffle order).
#   scripts/train_cpu.sh          # about 85 min on 2 quiet CPU cores (7 min data, ~75 min training)
#   RECIPE=v3 scripts/train_cpu.sh   # v3 (configs/cpu_v3.yaml): the signal camera and the driving-weighted loss,
#                                      in runs/cpu3/, exported to runs/cpu3/lfp_cpu_v3.ckpt
#   PERTURB=0 scripts/train_cpu.sh   # the same recipe without perturbed frames (the covariate-shift comparison):
#                                      everything in runs/cpu_perturb0/, the shipped checkpoint is left alone
set -euo pipefail
cd "$(dirname "$0")/.."
PERTURB=${PERTURB:-0.5}  # share of training frames rendered from a perturbed ego pose
RECIPE=${RECIPE:-v2}  # v2: the shipped checkpoint's recipe; v3: signal camera, near-first plan loss (configs/cpu_v3.yaml)
SIGNAL=()
if [ "$RECIPE" = "v3" ]; then
  [ "$PERTURB" = "0.5" ] || { echo "train_cpu.sh: RECIPE=v3 runs with PERTURB=0.5 only" >&2; exit 2; }
  CONFIG=configs/cpu_v3.yaml  # writes its logs and checkpoints to runs/cpu3
  RUN=runs/cpu3
  EXPORT=$RUN/lfp_cpu_v3.ckpt
  PRIOR=$RUN/lfp_cpu_prior.npz
  SIGNAL=(--signal-camera)
elif [ "$RECIPE" != "v2" ]; then
  echo "train_cpu.sh: RECIPE must be v2 or v3, got $RECIPE" >&2; exit 2
elif [ "$PERTURB" = "0.5" ]; then  # the shipped recipe
  CONFIG=configs/cpu.yaml  # writes its logs and checkpoints to runs/cpu
  RUN=runs/cpu
  EXPORT=checkpoints/lfp_cpu.ckpt
  PRIOR=checkpoints/lfp_cpu_prior.npz
else  # another share: its own folder and a copy of the config that writes there
  CONFIG=configs/cpu.yaml
  RUN=runs/cpu_perturb$PERTURB
  EXPORT=$RUN/lfp_cpu.ckpt
  PRIOR=$RUN/lfp_cpu_prior.npz
  mkdir -p "$RUN"
  sed "s#runs/cpu#$RUN#g" configs/cpu.yaml > "$RUN/cpu.yaml"
  CONFIG=$RUN/cpu.yaml
fi
TRAIN_TOWNS=(town_grid town_grid_wide town_grid_mixed town_spider town_spider_priority town_random
  town_random_priority town_boulevard)
SIZES=(--width 128 --height 64 --n-lanes 8 --n-points 20 --workers 2 --no-progress "${SIGNAL[@]}")
stamp() { echo "[train_cpu $(date -u +%H:%M:%S)] $*"; }

stamp "SimTown training data: 300 routes x 24 frames in 8 towns, a share $PERTURB of the frames from perturbed poses"
lfp generate --out "$RUN/data/train" --towns "${TRAIN_TOWNS[@]}" --routes 300 --frames-per-route 24 \
  --perturb "$PERTURB" --seed 11 "${SIZES[@]}"
stamp "held-out town_eval: 16 routes x 24 frames, a seed the training never used, no perturbation"
lfp generate --out "$RUN/data/eval" --towns town_eval --test-towns town_eval --routes 16 --frames-per-route 24 \
  --seed 1001 "${SIZES[@]}"

resume=()
if [ -f "$RUN/checkpoints/last.ckpt" ]; then resume=(--ckpt_path last); fi
stamp "training ($CONFIG) ${resume[*]}"
lfp fit --config "$CONFIG" --data.data_dir "$RUN/data/train" "${resume[@]}"

stamp "test on the held-out town"
lfp test --config "$CONFIG" --data.data_dir "$RUN/data/eval" --trainer.logger false \
  --ckpt_path "$RUN/checkpoints/last.ckpt"
stamp "constant per-slot prior on the same frames"
lfp baseline --train "$RUN/data/train" --test "$RUN/data/eval" --out "$RUN/baseline_metrics.json" \
  --save "$PRIOR"
lfp export "$RUN/checkpoints/last.ckpt" "$EXPORT" --rig "$RUN/data/train"
if [ "$RECIPE" = "v3" ]; then
  stamp "signal by distance to the stop line; loss terms' gradient shares before (v2 loss) and after"
  python scripts/signal_report.py --checkpoint "$EXPORT" --data "$RUN/data/eval" --out results/cpu3/signal_town_eval.md
  python scripts/loss_gradient_shares.py --checkpoint "$EXPORT" --data "$RUN/data/train" --config configs/cpu.yaml \
    --config "$CONFIG" --out results/cpu3/gradient_shares_trained.md
fi
stamp "done"
