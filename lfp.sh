#!/bin/sh
# One entry point that sets itself up: creates (or reuses) the project's virtual environment, installs torch at
# the pinned versions and this package with its extras, then runs the command.
#   ./lfp.sh quickstart        the main job (lfp quickstart)
#   ./lfp.sh test [ARGS]       the tests (python -m pytest ARGS)
#   ./lfp.sh <lfp command>     any other lfp command, e.g. ./lfp.sh evaluate --help
# The set-up is redone only when pyproject.toml or the pins below change (a checksum is kept in the
# environment). LFP_VENV=DIR uses another environment folder.
set -eu
cd "$(dirname "$0")"
TORCH_PINS="torch==2.14.1 torchvision==0.29.1"
EXTRAS="dev,sweeps,simtown"  # simtown: SUMO, Panda3D, embree, PyAV for quickstart and the SimTown tests
VENV="${LFP_VENV:-.venv}"
STAMP="$VENV/.lfp-setup"

python3 -c 'import sys; sys.exit(0 if sys.version_info >= (3, 10) else 1)' || {
  echo "lfp.sh: Python 3.10 or newer is needed as python3 (found $(python3 --version 2>&1))" >&2
  exit 1
}
wanted=$(cksum < pyproject.toml | cut -d' ' -f1)-$(echo "$TORCH_PINS $EXTRAS" | cksum | cut -d' ' -f1)
if [ ! -x "$VENV/bin/python" ] || [ "$(cat "$STAMP" 2>/dev/null || true)" != "$wanted" ]; then
  echo "lfp.sh: setting up $VENV ($TORCH_PINS, lfp-lightning[$EXTRAS]); later calls skip this" >&2
  [ -x "$VENV/bin/python" ] || python3 -m venv "$VENV"
  "$VENV/bin/python" -m pip install --quiet --upgrade pip
  # shellcheck disable=SC2086  # the pins are two words on purpose
  "$VENV/bin/python" -m pip install --quiet $TORCH_PINS
  "$VENV/bin/python" -m pip install --quiet -e ".[$EXTRAS]"
  echo "$wanted" > "$STAMP"
fi
if [ $# -eq 0 ]; then
  exec "$VENV/bin/lfp" --help
fi
command=$1
shift
case "$command" in
  test) exec "$VENV/bin/python" -m pytest "$@" ;;
  *) exec "$VENV/bin/lfp" "$command" "$@" ;;
esac
