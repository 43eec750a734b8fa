"""Pillarisation + lane-level sampling throughput against a dynamic-pillar reference.

On the same scans, in the same run, interleaved (``timing.interleaved_samples``):

* ``ours_pillarize``: ``pillarize`` (the model's pure-PyTorch pillariser);
* ``ours_pillarize_sample``: + ``sample_lane_pillars`` for an ROI of ``Q``
  points (``Q = N_d * N_p``, 600 in the paper config);
* ``ours_lfe_front``: + the model's ``PillarVFE`` on the ``Q`` kept pillars;
* ``ref_pillar_generation``: ``reference_pillars.reference_pillar_generation``
  (``torch.unique(..., return_inverse=True, dim=0)`` + scatter, every point
  decorated, as LAV / OpenPCDet's dynamic pillars);
* ``ref_pillar_generation_flat_key``: the same with a 1-D ``unique`` over an
  integer pillar key (a stronger baseline than the public code);
* ``ref_pillar_net``: + Linear-BN-ReLU + scatter max over every pillar.

Alone, on the pillars already made: ``sample_on_pillars`` (the pyramid
search) and ``sample_on_pillars_brute_force`` (every pillar, the same
result). Throughput is scan points per second. To show that the pillar encoder's
cost follows the kept pillars and not the scan, the encoder alone
(``PillarVFE`` on ``Q`` kept pillars) is timed for every scan size at fixed
``Q``, and for several ``Q`` at one scan size; the reference PointNet's cost
on all points is given next to it. A ``torch.profiler`` table of the
largest scan's ``pillarize`` and ``sample_lane_pillars`` says where their
time goes.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor
from torch.profiler import ProfilerActivity, profile

from lfp_lightning.bench.reference_pillars import DynamicPillars, ReferencePillarNet, reference_pillar_generation
from lfp_lightning.bench.scans import straight_lane_roi
from lfp_lightning.bench.timing import interleaved_samples, summarize
from lfp_lightning.model.lane_sampling import LanePillars, sample_lane_pillars
from lfp_lightning.model.pillar_encoder import PillarVFE
from lfp_lightning.model.pillars import PillarGrid, pillarize

__all__ = ["profile_ops", "run_pillar_throughput", "subsample"]


def subsample(points: NDArray[np.float32], num_points: int, seed: int = 0) -> NDArray[np.float32]:
    """``num_points`` rows of ``points`` drawn without replacement, kept in sweep order."""
    if num_points > len(points):
        raise ValueError(f"subsample: asked for {num_points} points from a scan of {len(points)}")
    rng = np.random.default_rng(seed)
    return points[np.sort(rng.choice(len(points), num_points, replace=False))]


def _ops(
    points: torch.Tensor,
    counts: torch.Tensor,
    roi: torch.Tensor,
    grid: PillarGrid,
    encoder: PillarVFE,
    reference: ReferencePillarNet,
    max_points: int,
) -> dict[str, Callable[[], Any]]:
    def ours_pillarize() -> Any:
        return pillarize(points, counts, grid, max_points)

    def ours_pillarize_sample() -> Any:
        return sample_lane_pillars(roi, pillarize(points, counts, grid, max_points), grid)

    def ours_lfe_front() -> Any:
        kept = sample_lane_pillars(roi, pillarize(points, counts, grid, max_points), grid)
        return encoder(kept.points, kept.point_mask, kept.center)

    def ref_pillar_generation() -> Any:
        return reference_pillar_generation(points, counts, grid)

    def ref_pillar_generation_flat_key() -> Any:
        return reference_pillar_generation(points, counts, grid, flat_key=True)

    def ref_pillar_net() -> Any:
        return reference(points, counts)

    return {
        "ours_pillarize": ours_pillarize,
        "ours_pillarize_sample": ours_pillarize_sample,
        "ours_lfe_front": ours_lfe_front,
        "ref_pillar_generation": ref_pillar_generation,
        "ref_pillar_generation_flat_key": ref_pillar_generation_flat_key,
        "ref_pillar_net": ref_pillar_net,
    }


def profile_ops(fn: Callable[[], Any], top: int = 8) -> list[dict[str, Any]]:
    """The ``top`` PyTorch ops of one call of ``fn`` by self CPU time: name, self ms, calls."""
    fn()
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        fn()
    rows = sorted(prof.key_averages(), key=lambda e: e.self_cpu_time_total, reverse=True)[:top]
    return [{"op": e.key, "self_cpu_ms": e.self_cpu_time_total / 1000.0, "calls": int(e.count)} for e in rows]


def _scan_tensor(scan: NDArray[np.float32], size: int, seed: int, device: torch.device) -> tuple[Tensor, Tensor]:
    """``size`` points of ``scan`` as a batch of one ``[1, size, 4]`` and its counts ``[1]``."""
    return torch.from_numpy(subsample(scan, size, seed))[None].to(device), torch.tensor([size], device=device)


def _encoder_fn(encoder: PillarVFE, kept: LanePillars) -> Callable[[], Any]:
    """``PillarVFE`` on already kept pillars (the encoder alone)."""

    def encode() -> Any:
        return encoder(kept.points, kept.point_mask, kept.center)

    return encode


def _reference_pointnet_fn(reference: ReferencePillarNet, ref: DynamicPillars) -> Callable[[], Any]:
    """The reference Linear-BN-ReLU + scatter max on already decorated points (every pillar)."""

    def pointnet() -> Any:
        x = torch.relu(reference.norm(reference.linear(ref.features)))
        out = x.new_zeros((ref.num_pillars, x.shape[1]))
        return out.scatter_reduce(0, ref.inverse[:, None].expand_as(x), x, reduce="amax", include_self=False)

    return pointnet


def _speedups(median: dict[str, float]) -> dict[str, float]:
    """Reference time over ours (median ms) for each pairing the benchmark reports."""
    return {
        "speedup_pillarize_vs_ref_generation": median["ref_pillar_generation"] / median["ours_pillarize"],
        "speedup_pillarize_sample_vs_ref_generation": median["ref_pillar_generation"] / median["ours_pillarize_sample"],
        "speedup_lfe_front_vs_ref_pillar_net": median["ref_pillar_net"] / median["ours_lfe_front"],
        "speedup_pillarize_vs_ref_flat_key": median["ref_pillar_generation_flat_key"] / median["ours_pillarize"],
    }


def _time_scan_size(
    points: Tensor, counts: Tensor, roi: Tensor, grid: PillarGrid, encoder: PillarVFE,
    reference: ReferencePillarNet, max_points: int, warmup: int, repeats: int,
) -> tuple[dict[str, Any], dict[str, Callable[[], Any]]]:  # fmt: skip
    """One scan size: counts, ms per op (interleaved), points/s and speed-ups; and the ops (to profile)."""
    ops = _ops(points, counts, roi, grid, encoder, reference, max_points)
    pillars = pillarize(points, counts, grid, max_points)
    kept = sample_lane_pillars(roi, pillars, grid)
    ref_pillars = reference_pillar_generation(points, counts, grid)
    timed = dict(
        ops,
        sample_on_pillars=lambda: sample_lane_pillars(roi, pillars, grid),
        sample_on_pillars_brute_force=lambda: sample_lane_pillars(roi, pillars),
        encoder_on_kept=_encoder_fn(encoder, kept),
        reference_pointnet_on_all=_reference_pointnet_fn(reference, ref_pillars),
    )
    samples = interleaved_samples(timed, points.device, warmup=warmup, repeats=repeats)
    stats = {name: summarize(s) for name, s in samples.items()}
    median = {name: float(s["median"]) for name, s in stats.items()}
    size = points.shape[1]
    row = {
        "points": size,
        "points_in_range": int(pillars.points_in_range[0]),
        "pillars": int(pillars.count[0]),
        "reference_pillars": ref_pillars.num_pillars,
        "kept_pillars": roi.shape[1] * roi.shape[2],
        "unique_kept_pillars": int(kept.unique_count()[0]),
        "kept_points": int(kept.point_mask.sum()),  # points the encoder sees, <= kept_pillars * max_points
        "ms": stats,
        "points_per_s": {name: size / (m / 1000.0) for name, m in median.items() if name.startswith(("ours_", "ref_"))},
        **_speedups(median),
        "speedup_sample_vs_brute_force": median["sample_on_pillars_brute_force"] / median["sample_on_pillars"],
    }
    return row, ops


def _encoder_by_kept(
    points: Tensor, counts: Tensor, grid: PillarGrid, encoder: PillarVFE, kept_sweep: Sequence[int],
    points_per_lane: int, max_points: int, warmup: int, repeats: int,
) -> dict[str, float]:  # fmt: skip
    """Median ms of the encoder alone for about ``k`` kept pillars, each ``k`` of ``kept_sweep`` (one scan)."""
    pillars = pillarize(points, counts, grid, max_points)
    fns: dict[str, Callable[[], Any]] = {}
    for k in kept_sweep:
        lanes = max(1, k // points_per_lane)
        roi = torch.from_numpy(straight_lane_roi(lanes, points_per_lane))[None].to(points.device)
        fns[str(lanes * points_per_lane)] = _encoder_fn(encoder, sample_lane_pillars(roi, pillars, grid))
    samples = interleaved_samples(fns, points.device, warmup=warmup, repeats=repeats)
    return {k: float(summarize(s)["median"]) for k, s in samples.items()}


def _scaling(per_size: dict[str, Any], sizes: Sequence[int], max_points: int) -> dict[str, Any]:
    """How each op's median time grows from the smallest to the largest scan, and the encoder's input bound."""
    smallest, biggest = per_size[str(min(sizes))], per_size[str(max(sizes))]

    def growth(name: str) -> float:
        return biggest["ms"][name]["median"] / smallest["ms"][name]["median"]

    return {
        "scan_growth": int(max(sizes)) / int(min(sizes)),
        "encoder_on_kept_growth": growth("encoder_on_kept"),
        "kept_points_growth": biggest["kept_points"] / max(smallest["kept_points"], 1),
        "kept_points_bound": biggest["kept_pillars"] * max_points,
        "reference_pointnet_growth": growth("reference_pointnet_on_all"),
        "ours_pillarize_growth": growth("ours_pillarize"),
        "ours_pillarize_sample_growth": growth("ours_pillarize_sample"),
        "ref_pillar_generation_growth": growth("ref_pillar_generation"),
    }


def _settings(
    scan: NDArray[np.float32], scan_source: str, sizes: Sequence[int], grid: PillarGrid, max_points: int,
    warmup: int, repeats: int,
) -> dict[str, Any]:  # fmt: skip
    """What the run measured on: the scan, its sizes, the pillar grid and the timing rounds."""
    return {
        "scan_source": scan_source,
        "source_scan_points": len(scan),
        "sizes": list(sizes),
        "pillar_size": list(grid.pillar_size),
        "max_points_per_pillar": max_points,
        "repeats": repeats,
        "warmup_rounds": warmup,
        "interleaved": True,
    }


@torch.inference_mode()
def run_pillar_throughput(
    scan: NDArray[np.float32],
    scan_source: str,
    sizes: Sequence[int] = (10_000, 30_000, 100_000),
    num_lanes: int = 30,
    points_per_lane: int = 20,
    kept_sweep: Sequence[int] = (150, 300, 600, 1200),
    device: str | torch.device = "cpu",
    warmup: int = 2,
    repeats: int = 10,
    max_points: int = 32,
    seed: int = 0,
) -> dict[str, Any]:
    """Times (ms), points/s and speed-ups per scan size; encoder scaling; op profiles (JSON-ready)."""
    device = torch.device(device)
    grid = PillarGrid()
    torch.manual_seed(seed)
    encoder = PillarVFE(64).eval().to(device)
    reference = ReferencePillarNet(grid, 64).eval().to(device)
    roi = torch.from_numpy(straight_lane_roi(num_lanes, points_per_lane))[None].to(device)
    per_size: dict[str, Any] = {}
    largest: dict[str, Callable[[], Any]] = {}
    for size in sizes:
        points, counts = _scan_tensor(scan, size, seed, device)
        per_size[str(size)], ops = _time_scan_size(
            points, counts, roi, grid, encoder, reference, max_points, warmup, repeats
        )
        largest = ops if size == max(sizes) else largest
    mid = sorted(sizes)[len(sizes) // 2]  # encoder cost against the number of kept pillars, at the middle size
    by_kept = _encoder_by_kept(
        *_scan_tensor(scan, mid, seed, device), grid, encoder, kept_sweep, points_per_lane, max_points, warmup, repeats
    )
    result: dict[str, Any] = {
        "settings": {
            **_settings(scan, scan_source, sizes, grid, max_points, warmup, repeats),
            "device": str(device),
            "kept_pillars": num_lanes * points_per_lane,
            "roi": f"{num_lanes} straight lanes x {points_per_lane} points",
        },
        "per_scan_size": per_size,
        "scaling": {
            **_scaling(per_size, sizes, max_points),
            "encoder_ms_by_kept_pillars": by_kept,
            "encoder_scan_points_for_kept_sweep": mid,
        },
    }
    if device.type == "cpu":
        result["profile_largest_scan"] = {
            name: profile_ops(largest[op])
            for name, op in (
                ("pillarize", "ours_pillarize"),
                ("pillarize_sample", "ours_pillarize_sample"),
                ("ref_pillar_generation", "ref_pillar_generation"),
            )
        }
    return result
