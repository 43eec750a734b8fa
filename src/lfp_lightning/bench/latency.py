"""Batch-1 inference latency and FPS of the ablation variants (paper Table III).

All variants of one config are built with the same seed, put in ``eval``
mode and timed under ``torch.inference_mode`` round-robin
(``timing.interleaved_samples``), so the D/C ratio comes from one run with
C and D alternating. The ratio is given two ways: the ratio of the median
latencies, and the median of the per-round ratios ``D_i / C_i`` with its
IQR (paired, so slow phases of a shared machine cancel), and a third way
from the breakdown, ``(C_total + D_lidar_sections) / C_total``. On a GPU the
forward runs under bf16 autocast; ``compile=True`` wraps each net in
``torch.compile`` first (eager otherwise). A second, instrumented pass
(``sections.SectionTimer``, eager only, the variants again taking turns
round by round) gives the per-module breakdown.
"""

from __future__ import annotations

import contextlib
import statistics
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from lfp_lightning.bench.inputs import make_sensors, named_configs
from lfp_lightning.bench.sections import SECTIONS, SectionTimer
from lfp_lightning.bench.timing import interleaved_samples, summarize, synchronize
from lfp_lightning.core.structures import SensorBatch
from lfp_lightning.model.net import LFPNet
from lfp_lightning.variants import VARIANTS, ModelConfig, build

__all__ = ["autocast_for", "build_eval_nets", "run_latency"]


def autocast_for(device: torch.device, bf16: bool) -> contextlib.AbstractContextManager[Any]:
    """bf16 autocast on CUDA when ``bf16``; a null context otherwise (CPU runs float32)."""
    if device.type == "cuda" and bf16:
        return torch.autocast("cuda", dtype=torch.bfloat16)
    return contextlib.nullcontext()


def build_eval_nets(
    config: ModelConfig | str, variants: Sequence[str], device: torch.device, seed: int = 0
) -> dict[str, LFPNet]:
    """``{variant: LFPNet}`` in eval mode on ``device``, each built after ``torch.manual_seed(seed)`` (with the
    opt-in CPU kernels' convolutions when ``lfp_lightning.accel`` is on)."""
    from lfp_lightning import accel

    nets = {}
    for variant in variants:
        torch.manual_seed(seed)
        nets[variant] = accel.apply(build(variant, config)).eval().to(device)
    return nets


def _forward_fn(net: torch.nn.Module, sensors: SensorBatch, device: torch.device, bf16: bool) -> Callable[[], Any]:
    def run() -> Any:
        with torch.inference_mode(), autocast_for(device, bf16):
            return net(sensors)

    return run


@contextlib.contextmanager
def _threads(num_threads: int | None) -> Iterator[None]:
    before = torch.get_num_threads()
    if num_threads:
        torch.set_num_threads(num_threads)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _ratio(samples: dict[str, list[float]], num: str, den: str) -> dict[str, float]:
    per_round = [a / b for a, b in zip(samples[num], samples[den], strict=True)]
    paired = summarize(per_round, scale=1.0)
    return {
        "ratio_of_medians": statistics.median(samples[num]) / statistics.median(samples[den]),
        "median_paired_ratio": float(paired["median"]),
        "paired_ratio_q1": float(paired["q1"]),
        "paired_ratio_q3": float(paired["q3"]),
        "extra_ms": 1000 * (statistics.median(samples[num]) - statistics.median(samples[den])),
    }


def _breakdown(
    nets: dict[str, LFPNet], sensors: SensorBatch, device: torch.device, bf16: bool, repeats: int
) -> dict[str, dict[str, Any]]:
    """Median exclusive milliseconds per section (``sections.SECTIONS``) and share of the total, per variant.

    The variants take turns, one instrumented forward each per round (as in the latency rounds), so that a slow
    phase of the host falls on all of them alike rather than on whichever variant ran then.
    """
    timers = {name: SectionTimer(net, device) for name, net in nets.items()}
    runs = {name: _forward_fn(net, sensors, device, bf16) for name, net in nets.items()}
    per_section: dict[str, dict[str, list[float]]] = {name: {s: [] for s in SECTIONS} for name in nets}
    totals: dict[str, list[float]] = {name: [] for name in nets}
    for name in nets:
        with timers[name]:
            runs[name]()  # warm the wrappers' path
    for _ in range(repeats):
        for name in nets:
            timer = timers[name]  # one timer active at a time: they swap module functions while active
            with timer:
                timer.reset()
                runs[name]()
                synchronize(device)
            for section, seconds in timer.seconds.items():
                per_section[name][section].append(1000 * seconds)
            totals[name].append(1000 * sum(timer.seconds.values()))
    out: dict[str, dict[str, Any]] = {}
    for name in nets:
        total = statistics.median(totals[name])
        medians = {s: statistics.median(v) for s, v in per_section[name].items()}
        out[name] = {
            "ms": medians,
            "share": {s: (m / total if total > 0 else 0.0) for s, m in medians.items()},
            "total_ms": total,
            "lidar_total_ms": sum(medians[s] for s in ("pillarisation", "sampling", "lfe_encoder", "lfe_lidar_block")),
        }
    return out


def run_latency(
    configs: Sequence[str] | Mapping[str, Any],
    scan: NDArray[np.float32],
    scan_source: str,
    device: str | torch.device = "cpu",
    variants: Sequence[str] | None = None,
    warmup: int = 3,
    repeats: int = 20,
    breakdown_repeats: int = 5,
    bf16: bool = True,
    compile: bool = False,
    num_threads: int | None = None,
) -> dict[str, Any]:
    """Latency per config and variant (ms, FPS), the D/C ratio and the per-module breakdown.

    ``scan [N, 4]`` is the LiDAR sweep every frame uses (``scan_source`` says
    where it came from); ``configs`` are preset names or ``{name: config}``.
    ``variants`` default to every registered one. Returns a JSON-ready dict keyed by config name.
    """
    device = torch.device(device)
    variants = list(VARIANTS) if variants is None else list(variants)
    unknown = sorted(set(variants) - set(VARIANTS))
    if unknown:
        raise ValueError(f"variants: expected a subset of {list(VARIANTS)}, got unknown {unknown}")
    results: dict[str, Any] = {
        "settings": {
            "device": str(device),
            "batch_size": 1,
            "precision": "bf16-autocast" if (device.type == "cuda" and bf16) else "float32",
            "compile": compile,
            "warmup_rounds": warmup,
            "repeats": repeats,
            "interleaved": True,
            "scan_points": int(scan.shape[0]),
            "scan_source": scan_source,
            "torch_threads": num_threads or torch.get_num_threads(),
        },
        "configs": {},
    }
    with _threads(num_threads):
        for config, c in named_configs(configs):
            sensors = make_sensors(c, 1, scan, seed=0, device=str(device))
            nets = build_eval_nets(c, variants, device)
            runners: dict[str, torch.nn.Module] = dict(nets)
            if compile:
                runners = {v: torch.compile(n) for v, n in nets.items()}  # type: ignore[misc]
            fns = {v: _forward_fn(n, sensors, device, bf16) for v, n in runners.items()}
            samples = interleaved_samples(fns, device, warmup=warmup, repeats=repeats)
            per_variant = {}
            for v, s in samples.items():
                stats = summarize(s)
                per_variant[v] = {"ms": stats, "fps": 1000.0 / float(stats["median"])}
                if nets[v].lidar_branch is not None:  # sanity: the timed precision pillarises like float32
                    timed = _forward_fn(nets[v], sensors, device, bf16)().lidar
                    fp32 = _forward_fn(nets[v], sensors, device, False)().lidar
                    assert timed is not None and fp32 is not None  # a LiDAR branch reports its counts
                    per_variant[v]["lidar_pillars"] = int(timed.pillars[0])
                    per_variant[v]["lidar_pillars_float32"] = int(fp32.pillars[0])
            entry: dict[str, Any] = {"variants": per_variant}
            if "C" in samples and "D" in samples:
                entry["d_over_c"] = _ratio(samples, "D", "C")
            entry["breakdown"] = _breakdown(nets, sensors, device, bf16, breakdown_repeats)
            bd = entry["breakdown"]
            if "C" in bd and "D" in bd and bd["C"]["total_ms"] > 0:
                # the LiDAR sections of D on top of C's whole forward: not swayed by noise in the shared backbone
                entry["d_over_c_from_sections"] = (bd["C"]["total_ms"] + bd["D"]["lidar_total_ms"]) / bd["C"][
                    "total_ms"
                ]
            if device.type == "cuda":
                torch.cuda.empty_cache()
            results["configs"][config] = entry
            del nets, runners, fns
    return results
