#!/usr/bin/env bash
# Closed-loop evaluation of the shipped cpu checkpoint beside the SUMO driver and the route expert
# (docs/training_cpu.md). Stages run in this order, each resumable (rerun the script after an interruption;
# finished routes are kept): the short suite at traffic seeds 0 and 1 and two recorded short routes (about an
# hour with two workers), then the long suite at seeds 0 and 1 and CARLA's Town05 Long and Short routes on CARLA's
# network when ../shared/carla is present (hours: a model that stops drives each long route until its timeout).
#   scripts/closed_loop_cpu.sh [CKPT] [OUT]      # defaults: checkpoints/lfp_cpu.ckpt results/cpu/closed_loop
#   PERIOD=4 REFERENCES=0 scripts/closed_loop_cpu.sh checkpoints/lfp_cpu.ckpt results/cpu/closed_loop_p4
#       the model's network every 4th 20 Hz step (5 Hz perception, lfp evaluate --perception-period; ~3.5x faster),
#       without the SUMO and expert rows (they do not depend on the model: drive them once, REFERENCES=1)
set -euo pipefail
cd "$(dirname "$0")/.."
CKPT=${1:-checkpoints/lfp_cpu.ckpt}
OUT=${2:-results/cpu/closed_loop}
WORKERS=${WORKERS:-2}
PERIOD=${PERIOD:-1}  # the LFP row runs its network every PERIOD steps (the reference rows are not affected)
ROWS=(--ckpt "lfp_cpu=$CKPT")
if [ "${REFERENCES:-1}" = "1" ]; then ROWS+=(--agent sumo --agent expert); fi
stamp() { echo "[closed_loop_cpu $(date -u +%H:%M:%S)] $*"; }
run() {  # run NAME ARGS...: one lfp evaluate into $OUT/NAME, resumed when it has results
  local name=$1
  shift
  stamp "$name"
  lfp evaluate "$@" --perception-period "$PERIOD" --workers "$WORKERS" --out "$OUT/$name" --resume
}

run short_seed0 --suite short --seed 0 "${ROWS[@]}"
run videos_short_seed0 --suite short --seed 0 --routes 2 --ckpt "lfp_cpu=$CKPT" --record "$OUT/videos"
run short_seed1 --suite short --seed 1 "${ROWS[@]}"
run long_seed0 --suite long --seed 0 "${ROWS[@]}"
run long_seed1 --suite long --seed 1 "${ROWS[@]}"
CARLA=../shared/carla
if [ -f "$CARLA/routes_town05_long.xml" ] && [ -f "$CARLA/Town05.net.xml" ]; then
  run town05_long_seed0 --suite "xml:$CARLA/routes_town05_long.xml" --net "$CARLA/Town05.net.xml" --seed 0 \
    "${ROWS[@]}"
  run town05_short_seed0 --suite "xml:$CARLA/routes_town05_short.xml" --net "$CARLA/Town05.net.xml" --seed 0 \
    "${ROWS[@]}"
else
  stamp "skipped CARLA Town05 Long and Short: $CARLA/routes_town05_*.xml or Town05.net.xml is not beside this checkout"
fi
stamp "done"
