"""``lfp bench``: run the efficiency benchmarks and write ``results/bench.json`` and ``results/bench.md``.

Examples::

    lfp bench                                  # CPU, tiny and paper configs, everything
    lfp bench --quick --configs tiny           # smoke run in well under a minute
    lfp bench --device cuda --compile          # GPU part (scripts/gpu_bench.sh)
    lfp bench --only features --dataset data/simtown

CPU timings use ``--threads`` torch threads (default 1: on a small shared
machine more threads than free cores make every number slower and noisier).
A benchmark that fails is reported under ``errors`` and the command exits 1;
the others still run and are written.
"""

from __future__ import annotations

import argparse
import sys
import time
import traceback
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from lfp_lightning.data.format_schema import DatasetFormatError
from lfp_lightning.variants import PRESETS, VARIANTS

__all__ = ["BENCHMARKS", "main"]

BENCHMARKS = ("latency", "features", "pillar_throughput", "memory", "flops", "simtown")


def _csv(text: str) -> list[str]:
    return [item.strip() for item in text.split(",") if item.strip()]


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="lfp bench", description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="few repeats, synthetic scans, small feature sample")
    p.add_argument("--configs", type=_csv, default=["tiny", "paper"], help="comma-separated presets (tiny,paper)")
    p.add_argument("--variants", type=_csv, default=list(VARIANTS), help="comma-separated variants (A,B,C,D)")
    p.add_argument("--device", default="cpu", help="cpu or cuda[:i]")
    p.add_argument("--out", default="results", help="folder for bench.json and bench.md (default results/)")
    p.add_argument("--only", type=_csv, default=list(BENCHMARKS), help=f"subset of {','.join(BENCHMARKS)}")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1)")
    p.add_argument("--repeats", type=int, default=None, help="timed repeats per measurement (default 15, quick 3)")
    p.add_argument("--warmup", type=int, default=None, help="warm-up rounds (default 2, quick 1)")
    p.add_argument("--compile", action="store_true", help="torch.compile the nets for the latency benchmark")
    p.add_argument("--no-bf16", action="store_true", help="float32 on the GPU instead of bf16 autocast")
    p.add_argument("--scan", choices=("simtown", "ring"), default=None,
                   help="LiDAR for timing: a SimTown scan (default) or a synthetic ring scan (quick)")  # fmt: skip
    p.add_argument("--town", default="town_grid", help="SimTown town for scans (default town_grid)")
    p.add_argument("--dataset", default=None, help="an lfp generate dataset: feature counts on its frames")
    p.add_argument("--feature-scans", type=int, default=None, help="scans for feature counts (default 12, quick 2)")
    p.add_argument("--train-batch", type=int, default=None, help="override the training batch of every config")
    return p


def _check(args: argparse.Namespace) -> None:
    for name, values, known in (
        ("--configs", args.configs, tuple(PRESETS)),
        ("--variants", args.variants, VARIANTS),
        ("--only", args.only, BENCHMARKS),
    ):
        unknown = sorted(set(values) - set(known))
        if unknown or not values:
            raise ValueError(f"{name}: expected a non-empty subset of {','.join(known)}, got {','.join(values)}")
    try:
        device = torch.device(args.device)
    except RuntimeError as err:  # torch's message lists some twenty device types
        raise ValueError(f"--device: expected cpu or cuda[:i], got {args.device!r}") from err
    if device.type not in ("cpu", "cuda"):
        raise ValueError(f"--device: expected cpu or cuda, got {args.device!r}")
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ValueError("--device cuda: torch sees no CUDA device here")
    if args.threads < 1:
        raise ValueError(f"--threads: expected >= 1, got {args.threads}")
    for option, value in (
        ("--repeats", args.repeats),
        ("--feature-scans", args.feature_scans),
        ("--train-batch", args.train_batch),
    ):
        if value is not None and value < 1:
            raise ValueError(f"{option}: expected >= 1, got {value}")
    if args.warmup is not None and args.warmup < 0:
        raise ValueError(f"--warmup: expected >= 0, got {args.warmup}")
    if args.dataset is not None and "features" in args.only:  # before the other benchmarks run
        from lfp_lightning.data.format import read_dataset_info

        if not read_dataset_info(args.dataset).routes:
            raise ValueError(f"--dataset: {args.dataset} indexes no route")
    from lfp_lightning.simtown.towns import TOWN_PRESETS

    if args.town not in TOWN_PRESETS:  # checked before any benchmark runs (only some of them read it)
        raise ValueError(f"--town: unknown town {args.town!r}; known: {', '.join(TOWN_PRESETS)}")


class _Inputs:
    """Scans, built lazily and once: a timing scan, a dense scan for throughput, scans for feature counts."""

    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        self.kind = args.scan or ("ring" if args.quick else "simtown")
        self._timing: tuple[NDArray[np.float32], str] | None = None
        self._dense: tuple[NDArray[np.float32], str] | None = None

    def timing_scan(self) -> tuple[NDArray[np.float32], str]:
        if self._timing is None:
            from lfp_lightning.bench.scans import ring_scan, simtown_static_scans

            if self.kind == "ring":
                self._timing = (ring_scan(30_000), "synthetic ring scan (not SimTown)")
            else:
                scan = simtown_static_scans(self.args.town, 1, seed=1)[0]
                self._timing = (scan.points, scan.source)
        return self._timing

    def dense_scan(self) -> tuple[NDArray[np.float32], str]:
        if self._dense is None:
            from lfp_lightning.bench.scans import ring_scan, simtown_static_scans

            if self.kind == "ring":
                self._dense = (ring_scan(30_000 if self.args.quick else 100_000), "synthetic ring scan (not SimTown)")
            else:
                scan = simtown_static_scans(self.args.town, 1, seed=2, azimuth_steps=4096)[0]
                self._dense = (scan.points, scan.source)
        return self._dense


def _run_one(name: str, args: argparse.Namespace, inputs: _Inputs, device: torch.device) -> dict[str, Any]:
    quick = args.quick
    repeats = args.repeats if args.repeats is not None else (3 if quick else 15)
    warmup = args.warmup if args.warmup is not None else (1 if quick else 2)
    bf16 = not args.no_bf16
    if name == "latency":
        from lfp_lightning.bench.latency import run_latency

        scan, source = inputs.timing_scan()
        return run_latency(args.configs, scan, source, device, args.variants, warmup, repeats,
                           breakdown_repeats=1 if quick else 5, bf16=bf16, compile=args.compile)  # fmt: skip
    if name == "features":
        from lfp_lightning.bench.features import count_features
        from lfp_lightning.bench.scans import dataset_scans, simtown_static_scans

        n = args.feature_scans if args.feature_scans is not None else (2 if quick else 12)
        c = PRESETS["paper"]
        if args.dataset:
            scans = dataset_scans(args.dataset, n)
        else:
            scans = simtown_static_scans(args.town, n, seed=3, points_per_lane=c.points_per_lane,
                                         max_lanes=c.num_lanes)  # fmt: skip
        return count_features(scans, c.num_lanes, c.points_per_lane)
    if name == "pillar_throughput":
        from lfp_lightning.bench.pillar_throughput import run_pillar_throughput

        scan, source = inputs.dense_scan()
        sizes = (3_000, 10_000, 30_000) if quick else (10_000, 30_000, 100_000)
        if len(scan) < max(sizes):
            raise ValueError(f"pillar_throughput: the dense scan has {len(scan)} points, fewer than {max(sizes)}")
        return run_pillar_throughput(scan, source, sizes, device=device, warmup=warmup, repeats=repeats)
    if name == "memory":
        from lfp_lightning.bench.memory import run_memory

        scan, source = inputs.timing_scan()
        note = None
        train = {c: args.train_batch for c in args.configs} if args.train_batch else {}
        if device.type == "cpu" and "paper" in args.configs and not args.train_batch:
            train["paper"] = 1
            note = ("CPU: the paper config trains at batch 1 here (one step takes about a minute on one core); "
                    "its batch-8 figure is the GPU run's (scripts/gpu_bench.sh).")  # fmt: skip
        variants = args.variants
        if quick:  # quick: the camera-only and the full model only
            variants = [v for v in args.variants if v in ("C", "D")] or args.variants
        return run_memory(args.configs, variants, scan, source, str(device), train, threads=args.threads,
                          note=note)  # fmt: skip
    if name == "flops":
        from lfp_lightning.bench.flops import run_flops

        scan, _ = inputs.timing_scan()
        return run_flops(args.configs, scan, device, args.variants, warmup=1, repeats=max(2, repeats // 3), bf16=bf16)
    if name == "simtown":
        from lfp_lightning.bench.simtown_speed import run_simtown_speed
        from lfp_lightning.simtown.towns import TOWN_PRESETS

        if quick:
            return run_simtown_speed([args.town], routes=1, frames=4, width=128, height=64, repeats=1)
        return run_simtown_speed(list(TOWN_PRESETS))
    raise ValueError(f"unknown benchmark {name!r}")


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``lfp bench``; returns the exit status."""
    args = _parser().parse_args(list(argv) if argv is not None else None)
    try:
        _check(args)
    except ValueError as err:
        print(f"lfp bench: error: {err}", file=sys.stderr)
        return 2
    device = torch.device(args.device)
    threads_before = torch.get_num_threads()
    torch.set_num_threads(args.threads)
    try:
        return _run_all(args, device)
    finally:  # called in-process (tests, notebooks), the caller keeps its own thread count
        torch.set_num_threads(threads_before)


def _run_all(args: argparse.Namespace, device: torch.device) -> int:
    from lfp_lightning.bench.machine import machine_info
    from lfp_lightning.bench.report import write_results

    run: dict[str, Any] = {"machine": machine_info(device), "arguments": vars(args), "errors": {}, "seconds": {}}
    inputs = _Inputs(args)
    run_key = device.type + ("-compile" if args.compile else "")  # a compiled run sits beside the eager one
    for name in BENCHMARKS:
        if name not in args.only:
            continue
        start = time.perf_counter()
        print(f"lfp bench: {name} ...", flush=True)
        try:
            run[name] = _run_one(name, args, inputs, device)
            run[name]["machine"] = machine_info(device)  # load and threads at the time of this benchmark
            run[name]["arguments"] = vars(args)
        except DatasetFormatError:  # the user's --dataset: one line and exit 2 (lfp_lightning.cli)
            raise
        except Exception as err:  # a failed benchmark is reported, the others still run
            run["errors"][name] = f"{type(err).__name__}: {err}"
            traceback.print_exc()
        run["seconds"][name] = time.perf_counter() - start
        json_path, md_path = write_results(args.out, run_key, run)  # partial results survive a crash
    print(f"lfp bench: wrote {json_path} and {md_path}")
    return 1 if run["errors"] else 0
