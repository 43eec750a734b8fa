"""LiDAR feature counts on SimTown scans (paper Table IV).

Per scan, in the BEV range x in [-20, 60), y in [-30, 30), z in [-4, 4) m:

* ``voxels``: non-empty voxels at ``[0.5, 0.5, 0.5]`` m (counted with numpy);
* ``pillars``: non-empty pillars at ``[0.5, 0.5, 8]`` m, counted with numpy
  (float64) and with the model's own ``pillarize`` (float32). They agree up
  to points within float32 rounding of a cell edge (e.g. a beam at exactly
  90 degrees azimuth gives x = -2e-15 m, which float32 puts in the cell at
  x >= 0): ``pillar_count_max_abs_diff``, and ``pillar_counts_agree`` when
  that is at most 0.1 % of the count (or 2);
* ``lane_level``: what the LFE keeps, ``N_d * N_p`` pillars (one per ROI
  point; ``sample_lane_pillars``), and how many of them are distinct, for
  the scan's lane ROI (ground-truth lanes of the frame, repeated
  cyclically to fill the ``N_d`` slots as a prior always fills all of them).

Reduction ratios are voxels and pillars over lane-level features, as the
paper's 7.27x and 5.74x. Counts come only from SimTown scans
(``scans.dataset_scans`` or ``scans.simtown_static_scans``).
"""

from __future__ import annotations

import statistics
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from lfp_lightning.bench.scans import Scan, fill_lane_slots, in_bev
from lfp_lightning.model.lane_sampling import sample_lane_pillars
from lfp_lightning.model.pillars import PillarGrid, pillarize
from lfp_lightning.model.priors import BEV_MIN

__all__ = ["count_cells", "count_features"]

VOXEL_SIZE = (0.5, 0.5, 0.5)
PILLAR_SIZE = (0.5, 0.5, 8.0)


def count_cells(points: NDArray[np.floating], cell_size: Sequence[float]) -> int:
    """Number of distinct non-empty cells of size ``cell_size`` (m, x y z) among BEV-range ``points [N, >=3]``."""
    xyz = points[in_bev(points), :3].astype(np.float64)
    index = np.floor((xyz - np.asarray(BEV_MIN)) / np.asarray(cell_size, dtype=np.float64)).astype(np.int64)
    return len(np.unique(index, axis=0))


def _stats(values: Sequence[float]) -> dict[str, float]:
    return {
        "mean": statistics.fmean(values),
        "std": statistics.pstdev(values) if len(values) > 1 else 0.0,
        "min": float(min(values)),
        "max": float(max(values)),
    }


def count_features(scans: Sequence[Scan], num_lanes: int = 30, points_per_lane: int = 20) -> dict[str, Any]:
    """Feature counts per scan and their summary over ``scans`` (JSON-ready)."""
    if not scans:
        raise ValueError("count_features: no scans")
    grid = PillarGrid(pillar_size=PILLAR_SIZE)
    rows = []
    for scan in scans:
        points = torch.from_numpy(np.ascontiguousarray(scan.points, dtype=np.float32))[None]
        counts = torch.tensor([scan.points.shape[0]])
        pillars = pillarize(points, counts, grid)
        row: dict[str, Any] = {
            "source": scan.source,
            "points": int(scan.points.shape[0]),
            "points_in_range": int(pillars.points_in_range[0]),
            "voxels": count_cells(scan.points, VOXEL_SIZE),
            "pillars": count_cells(scan.points, PILLAR_SIZE),
            "pillars_model": int(pillars.count[0]),
        }
        if scan.roi is not None and scan.roi.shape[1] == points_per_lane:
            roi = torch.from_numpy(fill_lane_slots(scan.roi, num_lanes))[None]
            kept = sample_lane_pillars(roi, pillars, grid)
            row["lanes_in_roi"] = len(scan.roi)
            row["lane_level"] = int(kept.found.sum())
            row["lane_level_distinct"] = int(kept.unique_count()[0])
            row["roi_mean_distance_m"] = float(kept.distance[kept.found].mean()) if bool(kept.found.any()) else None
        rows.append(row)
    with_lanes = [r for r in rows if "lane_level" in r]
    summary: dict[str, Any] = {
        key: _stats([float(r[key]) for r in rows]) for key in ("points", "points_in_range", "voxels", "pillars")
    }
    diffs = [abs(r["pillars"] - r["pillars_model"]) for r in rows]
    summary["pillar_count_max_abs_diff"] = max(diffs)
    summary["pillar_counts_agree"] = all(d <= max(2, 0.001 * r["pillars"]) for d, r in zip(diffs, rows, strict=True))
    summary["scans"] = len(rows)
    summary["scans_with_lanes"] = len(with_lanes)
    if with_lanes:
        lane = statistics.fmean(r["lane_level"] for r in with_lanes)
        distinct = statistics.fmean(r["lane_level_distinct"] for r in with_lanes)
        voxels = statistics.fmean(r["voxels"] for r in with_lanes)
        pillar = statistics.fmean(r["pillars"] for r in with_lanes)
        summary["lane_level"] = _stats([float(r["lane_level"]) for r in with_lanes])
        summary["lane_level_distinct"] = _stats([float(r["lane_level_distinct"]) for r in with_lanes])
        summary["ratio_voxels_over_lane_level"] = voxels / lane
        summary["ratio_pillars_over_lane_level"] = pillar / lane
        summary["ratio_pillars_over_lane_level_distinct"] = pillar / distinct
    return {
        "settings": {
            "voxel_size": list(VOXEL_SIZE),
            "pillar_size": list(PILLAR_SIZE),
            "bev_min": list(grid.bev_min),
            "bev_max": list(grid.bev_max),
            "num_lanes": num_lanes,
            "points_per_lane": points_per_lane,
            "sources": sorted({r["source"] for r in rows}),
            "roi": "ground-truth lane edges of each scan, repeated to fill N_d slots",
        },
        "summary": summary,
        "per_scan": rows,
        "paper_table_iv": {"voxels": 4364, "pillars": 3446, "lane_level": 600},
    }
