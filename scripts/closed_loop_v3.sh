#!/usr/bin/env bash
# Closed loop of the v3 recipe's checkpoint (RECIPE=v3 scripts/train_cpu.sh) beside the constant per-slot prior
# fitted on the same training labels and SUMO's driver, on the held-out town at traffic seeds 0, 1 and 2, the
# LFP row's network every 4th 20 Hz step (5 Hz perception, the project's closed-loop tables); then the table over
# seeds (scripts/seed_table.py). Resumable: rerun after an interruption, finished routes are kept.
#   scripts/closed_loop_v3.sh [CKPT] [PRIOR] [OUT]
#   defaults: runs/cpu3/lfp_cpu_v3.ckpt results/cpu3/lfp_cpu_v3_prior.npz results/cpu3
#   SUITE=long SEEDS="0" scripts/closed_loop_v3.sh       # the long suite, one seed
#   OCC=0.9 scripts/closed_loop_v3.sh   # also a row v3-occ0.9 that stops for occupancy > 0.9 only (the threshold
#                                         scripts/occupancy_threshold.py picks), driven into the same folders
set -euo pipefail
cd "$(dirname "$0")/.."
CKPT=${1:-runs/cpu3/lfp_cpu_v3.ckpt}
PRIOR=${2:-results/cpu3/lfp_cpu_v3_prior.npz}
OUT=${3:-results/cpu3}
SUITE=${SUITE:-short}
SEEDS=${SEEDS:-0 1 2}
WORKERS=${WORKERS:-2}
stamp() { echo "[closed_loop_v3 $(date -u +%H:%M:%S)] $*"; }
folders=()
for seed in $SEEDS; do
  folder=$OUT/closed_loop_${SUITE}_seed$seed
  stamp "$SUITE suite, traffic seed $seed -> $folder"
  lfp evaluate --suite "$SUITE" --seed "$seed" --ckpt "v3=$CKPT" --prior "prior=$PRIOR" --agent sumo \
    --rig "$CKPT" --perception-period 4 --workers "$WORKERS" --out "$folder" --resume
  if [ -n "${OCC:-}" ]; then
    stamp "the same with a row that stops for occupancy > $OCC"
    lfp evaluate --suite "$SUITE" --seed "$seed" --ckpt "v3-occ$OCC=$CKPT" --occupancy-threshold "$OCC" \
      --prior "prior=$PRIOR" --agent sumo --rig "$CKPT" --perception-period 4 --workers "$WORKERS" --out "$folder" \
      --resume
  fi
  folders+=("$folder")
done
python scripts/seed_table.py "${folders[@]}" --out "$OUT/closed_loop_${SUITE}.md" \
  --title "Closed loop, $SUITE suite, town_eval, v3${OCC:+ and v3 stopping for occupancy > $OCC} beside the constant prior and SUMO (perception 5 Hz)"
stamp "done"
