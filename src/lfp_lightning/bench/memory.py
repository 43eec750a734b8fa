"""Peak memory per variant: RSS on the CPU, allocated memory on a GPU.

For each config and variant, two workloads: inference at batch 1 (eval,
``inference_mode``) and one training step at the config's training batch
size (forward, ``LFPLoss``, backward, AdamW step, run twice so the
optimiser's state exists; the peak covers both).

* CPU: every measurement runs in a fresh Python process
  (``python -m lfp_lightning.bench.memory --worker ...``), so the peak
  resident set is that workload's alone: ``VmHWM`` of ``/proc/self/status``
  (the high-water mark of the process's own memory map, reset by ``exec``;
  ``getrusage``'s ``ru_maxrss`` is not, it keeps the forking parent's peak),
  falling back to ``ru_maxrss`` where there is no procfs. The RSS after
  imports, model and inputs (``baseline_rss_mib``) is reported too.
* CUDA: in this process, ``torch.cuda.reset_peak_memory_stats`` then
  ``max_memory_allocated`` / ``max_memory_reserved`` around each workload.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

__all__ = ["measure_workload", "run_memory", "training_batch_sizes"]

DEFAULT_TRAIN_BATCH = {"tiny": 2, "paper": 8}
_CONFIG_DIR = Path(__file__).resolve().parents[3] / "configs"


def training_batch_sizes(configs: Sequence[str], config_dir: Path = _CONFIG_DIR) -> dict[str, int]:
    """``data.init_args.batch_size`` of ``configs/<name>.yaml`` when it exists, else 2 (tiny) / 8 (paper)."""
    sizes = {}
    for name in configs:
        size = DEFAULT_TRAIN_BATCH.get(name, 2)
        path = config_dir / f"{name}.yaml"
        if path.is_file():
            try:
                import yaml
            except ImportError:  # a bare environment without PyYAML keeps the defaults
                sizes[name] = size
                continue

            data = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
            size = int(((data.get("data") or {}).get("init_args") or {}).get("batch_size", size))
        sizes[name] = size
    return sizes


def _proc_status_mib(field: str) -> float | None:
    """``field`` (e.g. ``VmRSS``, ``VmHWM``) of ``/proc/self/status`` in MiB; None where there is no procfs."""
    try:
        with open("/proc/self/status", encoding="utf-8") as handle:
            for line in handle:
                if line.startswith(f"{field}:"):
                    return int(line.split()[1]) / 1024.0  # kB
    except OSError:
        pass
    return None


def _rss_mib() -> float:
    """Current resident set (MiB); NaN where there is no procfs."""
    value = _proc_status_mib("VmRSS")
    return float("nan") if value is None else value


def _peak_rss_mib() -> float:
    """Peak resident set (MiB) of this process image (see module docstring)."""
    value = _proc_status_mib("VmHWM")
    if value is not None:
        return value
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / 1024.0 if sys.platform != "darwin" else peak / 2**20  # Linux: KiB, macOS: bytes


def measure_workload(
    config: str,
    variant: str,
    mode: str,
    batch_size: int,
    scan: NDArray[np.float32],
    device: str = "cpu",
    bf16: bool = False,
) -> dict[str, Any]:
    """Run one workload (``mode`` ``"inference"`` or ``"train"``) and return its memory figures (MiB) and time (s)."""
    from lfp_lightning.bench.inputs import make_batch
    from lfp_lightning.bench.latency import autocast_for
    from lfp_lightning.training.loss import LFPLoss
    from lfp_lightning.variants import build, resolve_config

    if mode not in ("inference", "train"):
        raise ValueError(f"mode: expected 'inference' or 'train', got {mode!r}")
    dev = torch.device(device)
    torch.manual_seed(0)
    net = build(variant, config).to(dev)
    batch = make_batch(resolve_config(config), batch_size, scan, device=device)
    if dev.type == "cuda":
        torch.cuda.synchronize(dev)
        torch.cuda.empty_cache()
        torch.cuda.reset_peak_memory_stats(dev)
    baseline = _rss_mib()
    start = time.perf_counter()
    if mode == "inference":
        net.eval()
        with torch.inference_mode(), autocast_for(dev, bf16):
            net(batch.sensors)
    else:
        net.train()
        loss_fn = LFPLoss()
        optimizer = torch.optim.AdamW(net.parameters(), lr=1e-4, weight_decay=0.01)
        for _ in range(2):
            optimizer.zero_grad(set_to_none=True)
            with autocast_for(dev, bf16):
                output = net(batch.sensors)
            loss_fn(output, batch).total.backward()
            optimizer.step()
    if dev.type == "cuda":
        torch.cuda.synchronize(dev)
    out: dict[str, Any] = {
        "config": config,
        "variant": variant,
        "mode": mode,
        "batch_size": batch_size,
        "device": str(dev),
        "seconds": time.perf_counter() - start,
        "parameters": sum(p.numel() for p in net.parameters()),
    }
    if dev.type == "cuda":
        out["peak_allocated_mib"] = torch.cuda.max_memory_allocated(dev) / 2**20
        out["peak_reserved_mib"] = torch.cuda.max_memory_reserved(dev) / 2**20
        out["precision"] = "bf16-autocast" if bf16 else "float32"
    else:
        out["baseline_rss_mib"] = baseline
        out["peak_rss_mib"] = _peak_rss_mib()
        out["precision"] = "float32"
    return out


def _cpu_worker(
    config: str, variant: str, mode: str, batch_size: int, scan_path: Path, threads: int, timeout_s: float
) -> dict[str, Any]:
    cmd = [
        sys.executable, "-m", "lfp_lightning.bench.memory", "--worker",
        "--config", config, "--variant", variant, "--mode", mode,
        "--batch-size", str(batch_size), "--scan", str(scan_path), "--threads", str(threads),
    ]  # fmt: skip
    env = dict(os.environ, OMP_NUM_THREADS=str(threads))
    try:
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, env=env, check=False)
    except subprocess.TimeoutExpired:
        return {"config": config, "variant": variant, "mode": mode, "batch_size": batch_size,
                "error": f"timed out after {timeout_s:.0f} s"}  # fmt: skip
    lines = [line for line in done.stdout.splitlines() if line.startswith("{")]
    if done.returncode != 0 or not lines:
        tail = (done.stderr or done.stdout).strip().splitlines()[-3:]
        return {"config": config, "variant": variant, "mode": mode, "batch_size": batch_size,
                "error": f"worker exit {done.returncode}: {' | '.join(tail)}"}  # fmt: skip
    return dict(json.loads(lines[-1]))


def run_memory(
    configs: Sequence[str],
    variants: Sequence[str],
    scan: NDArray[np.float32],
    scan_source: str,
    device: str = "cpu",
    train_batch: Mapping[str, int] | None = None,
    modes: Sequence[str] = ("inference", "train"),
    threads: int = 1,
    bf16: bool = False,
    timeout_s: float = 900.0,
    note: str | None = None,
) -> dict[str, Any]:
    """Memory figures for every (config, variant, mode); JSON-ready."""
    batches = dict(training_batch_sizes(configs))
    batches.update(train_batch or {})
    rows = []
    dev = torch.device(device)
    with tempfile.TemporaryDirectory(prefix="lfp-bench-") as tmp:
        scan_path = Path(tmp) / "scan.npy"
        np.save(scan_path, scan)
        for config in configs:
            for variant in variants:
                for mode in modes:
                    size = 1 if mode == "inference" else batches[config]
                    if dev.type == "cuda":
                        try:
                            rows.append(measure_workload(config, variant, mode, size, scan, device, bf16))
                        except torch.OutOfMemoryError as err:
                            rows.append({"config": config, "variant": variant, "mode": mode, "batch_size": size,
                                         "error": f"out of memory: {str(err).splitlines()[0]}"})  # fmt: skip
                        torch.cuda.empty_cache()
                    else:
                        rows.append(_cpu_worker(config, variant, mode, size, scan_path, threads, timeout_s))
    return {
        "settings": {
            "device": str(dev),
            "method": "cuda max_memory_allocated" if dev.type == "cuda" else "fresh process per row, VmHWM",
            "train_batch": {c: batches[c] for c in configs},
            "train_step": "forward + LFPLoss + backward + AdamW step, twice",
            "scan_points": len(scan),
            "scan_source": scan_source,
            "threads": threads if dev.type == "cpu" else None,
            "note": note,
        },
        "rows": rows,
    }


def _worker_main(argv: Sequence[str]) -> int:
    parser = argparse.ArgumentParser(prog="python -m lfp_lightning.bench.memory")
    parser.add_argument("--worker", action="store_true", required=True)
    parser.add_argument("--config", required=True)
    parser.add_argument("--variant", required=True)
    parser.add_argument("--mode", required=True, choices=("inference", "train"))
    parser.add_argument("--batch-size", type=int, required=True)
    parser.add_argument("--scan", type=Path, required=True)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    scan = np.load(args.scan).astype(np.float32)
    print(json.dumps(measure_workload(args.config, args.variant, args.mode, args.batch_size, scan)))
    return 0


if __name__ == "__main__":
    raise SystemExit(_worker_main(sys.argv[1:]))
