# Sourced by the scripts/gpu_*.sh: stop with a clear message (exit 3) unless $PY has torch with a CUDA device.
if ! "$PY" -c "import sys, torch; sys.exit(0 if torch.cuda.is_available() else 1)" 2>/dev/null; then
  echo "$(basename "$0"): no CUDA device for $PY (torch missing or torch.cuda.is_available() False): nothing was run" >&2
  exit 3
fi
"$PY" -c "import torch; print(torch.__version__, torch.cuda.get_device_name(0))"
