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

Throughput is scan points per second. To show that the pillar encoder's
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
from torch.profiler import ProfilerActivity, profile

from lfp_lightning.bench.reference_pillars import ReferencePillarNet, reference_pillar_generation
from lfp_lightning.bench.scans import straight_lane_roi
from lfp_lightning.bench.timing import interleaved_samples, summarize
from lfp_lightning.model.lane_sampling import sample_lane_pillars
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
        return sample_lane_pillars(roi, pillarize(points, counts, grid, max_points))

    def ours_lfe_front() -> Any:
        kept = sample_lane_pillars(roi, pillarize(points, counts, grid, max_points))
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
    q = num_lanes * points_per_lane
    per_size: dict[str, Any] = {}
    largest: dict[str, Callable[[], Any]] = {}
    for size in sizes:
        pts = torch.from_numpy(subsample(scan, size, seed))[None].to(device)
        counts = torch.tensor([size], device=device)
        ops = _ops(pts, counts, roi, grid, encoder, reference, max_points)
        pillars = pillarize(pts, counts, grid, max_points)
        kept = sample_lane_pillars(roi, pillars)

        def encoder_only(kept: Any = kept) -> Any:
            return encoder(kept.points, kept.point_mask, kept.center)

        ref_pillars = reference_pillar_generation(pts, counts, grid)

        def reference_pointnet(ref: Any = ref_pillars) -> Any:
            x = torch.relu(reference.norm(reference.linear(ref.features)))
            out = x.new_zeros((ref.num_pillars, x.shape[1]))
            return out.scatter_reduce(0, ref.inverse[:, None].expand_as(x), x, reduce="amax", include_self=False)

        timed = dict(ops, encoder_on_kept=encoder_only, reference_pointnet_on_all=reference_pointnet)
        samples = interleaved_samples(timed, device, warmup=warmup, repeats=repeats)
        stats = {name: summarize(s) for name, s in samples.items()}
        median = {name: float(s["median"]) for name, s in stats.items()}
        per_size[str(size)] = {
            "points": size,
            "points_in_range": int(pillars.points_in_range[0]),
            "pillars": int(pillars.count[0]),
            "reference_pillars": ref_pillars.num_pillars,
            "kept_pillars": q,
            "unique_kept_pillars": int(kept.unique_count()[0]),
            "kept_points": int(kept.point_mask.sum()),  # points the encoder sees, <= kept_pillars * max_points
            "ms": stats,
            "points_per_s": {
                name: size / (m / 1000.0) for name, m in median.items() if not name.endswith(("_kept", "_all"))
            },
            "speedup_pillarize_vs_ref_generation": median["ref_pillar_generation"] / median["ours_pillarize"],
            "speedup_pillarize_sample_vs_ref_generation": median["ref_pillar_generation"]
            / median["ours_pillarize_sample"],
            "speedup_lfe_front_vs_ref_pillar_net": median["ref_pillar_net"] / median["ours_lfe_front"],
            "speedup_pillarize_vs_ref_flat_key": median["ref_pillar_generation_flat_key"] / median["ours_pillarize"],
        }
        largest = ops
    smallest, biggest = str(min(sizes)), str(max(sizes))

    def growth(name: str) -> float:
        return per_size[biggest]["ms"][name]["median"] / per_size[smallest]["ms"][name]["median"]

    # encoder cost against the number of kept pillars, at the middle scan size
    mid = sorted(sizes)[len(sizes) // 2]
    pts = torch.from_numpy(subsample(scan, mid, seed))[None].to(device)
    pillars = pillarize(pts, torch.tensor([mid], device=device), grid, max_points)
    kept_fns: dict[str, Callable[[], Any]] = {}
    for k in kept_sweep:
        lanes = max(1, k // points_per_lane)
        roi_k = torch.from_numpy(straight_lane_roi(lanes, points_per_lane))[None].to(device)
        kept_k = sample_lane_pillars(roi_k, pillars)

        def encode_kept(kept: Any = kept_k) -> Any:
            return encoder(kept.points, kept.point_mask, kept.center)

        kept_fns[str(lanes * points_per_lane)] = encode_kept
    kept_samples = interleaved_samples(kept_fns, device, warmup=warmup, repeats=repeats)
    by_kept = {k: summarize(s) for k, s in kept_samples.items()}
    result: dict[str, Any] = {
        "settings": {
            "device": str(device),
            "scan_source": scan_source,
            "source_scan_points": len(scan),
            "sizes": list(sizes),
            "kept_pillars": q,
            "roi": f"{num_lanes} straight lanes x {points_per_lane} points",
            "pillar_size": list(grid.pillar_size),
            "max_points_per_pillar": max_points,
            "repeats": repeats,
            "warmup_rounds": warmup,
            "interleaved": True,
        },
        "per_scan_size": per_size,
        "scaling": {
            "scan_growth": int(max(sizes)) / int(min(sizes)),
            "encoder_on_kept_growth": growth("encoder_on_kept"),
            "kept_points_growth": per_size[biggest]["kept_points"] / max(per_size[smallest]["kept_points"], 1),
            "kept_points_bound": q * max_points,
            "reference_pointnet_growth": growth("reference_pointnet_on_all"),
            "ours_pillarize_growth": growth("ours_pillarize"),
            "ours_pillarize_sample_growth": growth("ours_pillarize_sample"),
            "ref_pillar_generation_growth": growth("ref_pillar_generation"),
            "encoder_ms_by_kept_pillars": {k: float(v["median"]) for k, v in by_kept.items()},
            "encoder_scan_points_for_kept_sweep": mid,
        },
    }
    if device.type == "cpu":
        result["profile_largest_scan"] = {
            "pillarize": profile_ops(largest["ours_pillarize"]),
            "pillarize_sample": profile_ops(largest["ours_pillarize_sample"]),
            "ref_pillar_generation": profile_ops(largest["ref_pillar_generation"]),
        }
    return result
