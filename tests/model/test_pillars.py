"""Pillarisation and lane-level pillar sampling against slow per-point Python references."""

from __future__ import annotations

import math

import pytest
import torch

from lfp_lightning.model import PillarGrid, pillarize, sample_lane_pillars
from lfp_lightning.model.pillar_encoder import PillarVFE, pillar_point_features
from model_helpers import random_lidar

SMALL_GRID = PillarGrid(bev_min=(-4.0, -3.0, -2.0), bev_max=(4.0, 3.0, 2.0), pillar_size=(1.0, 1.5, 4.0))


def reference_pillars(points: torch.Tensor, count: int, grid: PillarGrid, max_points: int) -> dict[int, dict]:
    """Per-point loop: cell -> {points kept (sweep order), count, z_min, z_max}."""
    out: dict[int, dict] = {}
    for i in range(count):
        x, y, z, _ = (float(v) for v in points[i])
        coords = (x, y, z)
        if not all(lo <= c < hi for c, lo, hi in zip(coords, grid.bev_min, grid.bev_max, strict=True)):
            continue
        ix = math.floor((x - grid.bev_min[0]) / grid.pillar_size[0])
        iy = math.floor((y - grid.bev_min[1]) / grid.pillar_size[1])
        cell = out.setdefault(ix * grid.ny + iy, {"points": [], "count": 0, "z": []})
        cell["count"] += 1
        cell["z"].append(z)
        if len(cell["points"]) < max_points:
            cell["points"].append(points[i].tolist())
    return out


def _away_from_edges(points: torch.Tensor, grid: PillarGrid) -> torch.Tensor:
    """Nudge points lying within 1e-3 m of a cell boundary, so float rounding cannot decide the cell."""
    low = torch.tensor(grid.bev_min)
    size = torch.tensor(grid.pillar_size)
    frac = ((points[..., :3] - low) / size) % 1.0
    near = (frac < 1e-3) | (frac > 1 - 1e-3)
    points[..., :3] = torch.where(near, points[..., :3] + 2e-3 * size, points[..., :3])
    return points


@pytest.mark.parametrize("grid", [SMALL_GRID, PillarGrid()], ids=["small", "paper"])
def test_pillarize_matches_per_point_reference(grid: PillarGrid) -> None:
    g = torch.Generator().manual_seed(3)
    b, n, cap = 3, 400, 3
    span = torch.tensor([grid.bev_max[i] - grid.bev_min[i] for i in range(3)] + [1.0])
    low = torch.tensor([*grid.bev_min, 0.0])
    points = torch.rand(b, n, 4, generator=g) * span * 1.2 + low - 0.1 * span  # some out of range
    if grid is SMALL_GRID:  # crowd a few cells to exercise the point cap
        points[:, :50, :2] = points[:, :50, :2] * 0.05
    points = _away_from_edges(points, grid)
    counts = torch.tensor([n, 250, 0])
    points[1, 250:] = 0.0
    pillars = pillarize(points, counts, grid, max_points=cap)
    for s in range(b):
        expected = reference_pillars(points[s], int(counts[s]), grid, cap)
        got_cells = pillars.cell[s][pillars.valid[s]].tolist()
        assert got_cells == sorted(expected)
        assert int(pillars.count[s]) == len(expected)
        for slot, cell in enumerate(got_cells):
            ref = expected[cell]
            assert int(pillars.num_points[s, slot]) == ref["count"]
            assert float(pillars.z_min[s, slot]) == pytest.approx(min(ref["z"]), abs=1e-6)
            assert float(pillars.z_max[s, slot]) == pytest.approx(max(ref["z"]), abs=1e-6)
            kept = pillars.points[s, slot][pillars.point_mask[s, slot]]
            assert torch.equal(kept, torch.tensor(ref["points"]).reshape(-1, 4))
            ix, iy = divmod(cell, grid.ny)
            lower = [grid.bev_min[0] + ix * grid.pillar_size[0], grid.bev_min[1] + iy * grid.pillar_size[1]]
            assert pillars.lower[s, slot, :2].tolist() == pytest.approx(lower, abs=1e-5)
            assert float(pillars.lower[s, slot, 2]) == pytest.approx(min(ref["z"]), abs=1e-6)
            assert float(pillars.upper[s, slot, 2]) == pytest.approx(max(ref["z"]), abs=1e-6)
        assert not pillars.valid[s, int(pillars.count[s]) :].any()
    assert int(pillars.count[2]) == 0
    if grid is SMALL_GRID:
        assert int(pillars.num_points.max()) > cap  # the cap was exercised


def test_pillarize_empty_and_out_of_range() -> None:
    grid = PillarGrid()
    empty = pillarize(torch.zeros(2, 1, 4), torch.tensor([0, 0]), grid)
    assert empty.points.shape == (2, 0, 32, 4)
    far = torch.tensor([[[100.0, 0.0, 0.0, 1.0], [0.0, 50.0, 0.0, 1.0], [0.0, 0.0, 9.0, 1.0]]])
    out = pillarize(far, torch.tensor([3]), grid)
    assert int(out.count[0]) == 0 and int(out.points_in_range[0]) == 0
    roi = torch.zeros(1, 2, 4, 3)
    kept = sample_lane_pillars(roi, out)
    assert kept.points.shape == (1, 8, 32, 4)
    assert not kept.found.any() and (kept.index == -1).all() and not kept.point_mask.any()


def brute_force_nearest(roi: torch.Tensor, lower: torch.Tensor, upper: torch.Tensor) -> tuple[int, float]:
    """Nearest box (Euclidean distance to the box, lowest index on ties) by a Python loop."""
    best, best_d = -1, math.inf
    for j in range(lower.shape[0]):
        d2 = 0.0
        for a in range(3):
            gap = max(float(lower[j, a]) - float(roi[a]), 0.0, float(roi[a]) - float(upper[j, a]))
            d2 += gap * gap
        if d2 < best_d:
            best, best_d = j, d2
    return best, math.sqrt(best_d)


def test_nearest_pillar_sampling_matches_brute_force() -> None:
    grid = PillarGrid()
    g = torch.Generator().manual_seed(5)
    points = random_lidar(g, 2, 300)
    pillars = pillarize(points, torch.tensor([300, 120]), grid)
    roi = torch.rand(2, 3, 6, 3, generator=g) * torch.tensor([80.0, 60.0, 8.0]) + torch.tensor([-20.0, -30.0, -4.0])
    roi[0, 0, 0] = pillars.center[0, 4]  # inside a pillar: distance 0
    kept = sample_lane_pillars(roi, pillars)
    assert kept.found.all() and kept.index.shape == (2, 18)
    for s in range(2):
        m = int(pillars.count[s])
        for q, point in enumerate(roi[s].reshape(-1, 3)):
            index, distance = brute_force_nearest(point, pillars.lower[s, :m], pillars.upper[s, :m])
            assert int(kept.index[s, q]) == index
            assert float(kept.distance[s, q]) == pytest.approx(distance, abs=1e-4)
            assert torch.equal(kept.points[s, q], pillars.points[s, index])
    assert float(kept.distance[0, 0]) == 0.0 and int(kept.index[0, 0]) == 4


def test_pillar_point_features_are_openpcdet_ten() -> None:
    points = torch.tensor([[[1.0, 2.0, 0.5, 0.3], [2.0, 2.0, 1.5, 0.7], [9.0, 9.0, 9.0, 9.0]]])
    mask = torch.tensor([[True, True, False]])
    center = torch.tensor([[1.25, 2.25, 1.0]])
    feats = pillar_point_features(points, mask, center)
    assert feats.shape == (1, 3, 10)
    expected_first = [1.0, 2.0, 0.5, 0.3, -0.5, 0.0, -0.5, -0.25, -0.25, -0.5]
    assert feats[0, 0].tolist() == pytest.approx(expected_first)
    assert (feats[0, 2] == 0).all()
    vfe = PillarVFE(8).eval()
    out = vfe(points[None], mask[None], center[None])
    assert out.shape == (1, 1, 8)
    none = vfe(points[None], torch.zeros_like(mask)[None], center[None])
    assert (none == 0).all()
    # max pooling ignores padded points: changing one changes nothing
    moved = points.clone()
    moved[0, 2] = -50.0
    assert torch.equal(vfe(moved[None], mask[None], center[None]), out)


def test_pillarize_is_deterministic() -> None:
    g = torch.Generator().manual_seed(9)
    points = random_lidar(g, 2, 500)
    counts = torch.tensor([500, 500])
    a = pillarize(points, counts, PillarGrid())
    b = pillarize(points, counts, PillarGrid())
    assert torch.equal(a.points, b.points) and torch.equal(a.cell, b.cell)
