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
    for search_grid in (None, grid):  # every pillar, and the pyramid search
        kept = sample_lane_pillars(roi, pillars, search_grid)
        assert kept.found.all() and kept.index.shape == (2, 18)
        for s in range(2):
            m = int(pillars.count[s])
            for q, point in enumerate(roi[s].reshape(-1, 3)):
                index, distance = brute_force_nearest(point, pillars.lower[s, :m], pillars.upper[s, :m])
                assert int(kept.index[s, q]) == index
                assert float(kept.distance[s, q]) == pytest.approx(distance, abs=1e-4)
                assert torch.equal(kept.points[s, q], pillars.points[s, index])
        assert float(kept.distance[0, 0]) == 0.0 and int(kept.index[0, 0]) == 4


def _clustered_lidar(g: torch.Generator, grid: PillarGrid, n: int) -> torch.Tensor:
    """``[1, n, 4]``: a dense patch, a sparse rest of the range and a few tall poles (varied z extents)."""
    low, high = torch.tensor(grid.bev_min), torch.tensor(grid.bev_max)
    xyz = torch.rand(n, 3, generator=g) * (high - low) + low
    patch = n // 2
    xyz[:patch, :2] = low[:2] + torch.rand(patch, 2, generator=g) * (high[:2] - low[:2]) * 0.15
    xyz[:patch, 2] = low[2] + torch.rand(patch, generator=g) * 0.3  # ground-like: low and flat
    xyz[patch : patch + 20, 2] = torch.linspace(float(low[2]), float(high[2]) - 1e-3, 20)  # spread z in a few cells
    return torch.cat([xyz, torch.rand(n, 1, generator=g)], dim=1)[None]


@pytest.mark.parametrize(
    "grid",
    [PillarGrid(), SMALL_GRID, PillarGrid((-3.0, -2.5, -1.0), (4.5, 9.5, 2.0), (0.5, 0.75, 3.0))],
    ids=["paper", "small", "not-whole-blocks"],
)
def test_pyramid_search_equals_the_brute_force_bit_for_bit(grid: PillarGrid) -> None:
    """Index and distance identical (``torch.equal``) to comparing every pillar, on clouds that stress the bounds."""
    g = torch.Generator().manual_seed(11)
    low, high = torch.tensor(grid.bev_min), torch.tensor(grid.bev_max)
    clouds = [_clustered_lidar(g, grid, 400), _clustered_lidar(g, grid, 60)]
    sparse = torch.zeros(1, 400, 4)
    sparse[0, :3, :3] = low + (high - low) * torch.tensor([[0.1, 0.1, 0.5], [0.9, 0.8, 0.1], [0.5, 0.95, 0.9]])
    clouds.append(sparse)  # three lone pillars: most rows are far from every return
    points = torch.cat([torch.cat([c, torch.zeros(1, 400 - c.shape[1], 4)], dim=1) for c in clouds] + [sparse * 0])
    counts = torch.tensor([400, 60, 3, 0])  # the last sample has no pillar at all
    pillars = pillarize(points, counts, grid)
    span = high - low
    roi = torch.rand(4, 40, 5, 3, generator=g) * span * 1.6 + low - 0.3 * span  # inside, around and outside the range
    roi[:, :10, :, 2] = high[2] + 5.0  # far above every return
    roi[:, 10:15] = pillars.center[:, :5, None, :].clamp(max=1e3)  # pillar centres
    corners = pillars.lower[:, :5, None, :].clone()
    corners[..., 2] = (pillars.lower[:, :5, None, 2] + pillars.upper[:, :5, None, 2]) / 2
    roi[:, 15:20] = corners  # on cell corners: equal distances to up to four pillars, ties to the lowest cell
    roi[:, 20:22] = roi[:, 20:22].round()  # on whole metres: more corners and edges
    fast = sample_lane_pillars(roi, pillars, grid)
    slow = sample_lane_pillars(roi, pillars)
    assert torch.equal(fast.index, slow.index) and torch.equal(fast.distance, slow.distance)
    assert torch.equal(fast.found, pillars.count[:, None].expand_as(fast.found) > 0)
    assert torch.equal(fast.points, slow.points) and torch.equal(fast.point_mask, slow.point_mask)
    for s in range(3):  # the Python loop on a few rows of each sample, ties included
        m = int(pillars.count[s])
        for q in (0, 12, 15, 16, 17, 18, 19, 25, 120, 199):
            index, distance = brute_force_nearest(roi[s].reshape(-1, 3)[q], pillars.lower[s, :m], pillars.upper[s, :m])
            assert int(fast.index[s, q]) == index
            assert float(fast.distance[s, q]) == pytest.approx(distance, rel=1e-6, abs=1e-6)
    assert (fast.index[3] == -1).all() and not fast.found[3].any()


def test_pyramid_search_breaks_an_exact_tie_to_the_lowest_cell() -> None:
    grid = PillarGrid(bev_min=(0.0, 0.0, -1.0), bev_max=(64.0, 64.0, 1.0), pillar_size=(1.0, 1.0, 2.0))
    # four single-point pillars around (32, 32), one per quadrant, all at the same height: equal distances
    xy = torch.tensor([[33.5, 33.5], [30.5, 33.5], [33.5, 30.5], [30.5, 30.5], [5.5, 60.5]])
    points = torch.cat([xy, torch.zeros(5, 1), torch.ones(5, 1)], dim=1)[None]
    pillars = pillarize(points, torch.tensor([5]), grid)
    roi = torch.tensor([[[[32.0, 32.0, 0.0], [32.0, 32.0, 0.5]]]])
    kept = sample_lane_pillars(roi, pillars, grid)
    assert float(kept.distance[0, 0]) == pytest.approx(2**0.5)
    lowest = int(torch.nonzero(pillars.cell[0] == 30 * grid.ny + 30)[0, 0])  # cell (30, 30): the lowest number
    assert kept.index[0].tolist() == [lowest, lowest]
    assert torch.equal(kept.index, sample_lane_pillars(roi, pillars).index)


def test_pyramid_search_cost_is_flat_in_the_number_of_pillars() -> None:
    """The pyramid search opens about as many cells for a full grid as for a sparse one (counted, not timed)."""
    from lfp_lightning.model import lane_sampling

    grid = PillarGrid()
    opened: list[int] = []
    original = lane_sampling._Level.distance_sq

    def counting(self, point, batch, jx, jy, edges):  # type: ignore[no-untyped-def]
        out = original(self, point, batch, jx, jy, edges)
        opened.append(out.numel())
        return out

    g = torch.Generator().manual_seed(2)
    roi = torch.rand(1, 30, 20, 3, generator=g) * torch.tensor([80.0, 60.0, 2.0]) + torch.tensor([-20.0, -30.0, -1.0])
    totals = []
    for n in (2_000, 200_000):
        xyz = torch.rand(1, n, 3, generator=g) * torch.tensor([80.0, 60.0, 2.0]) + torch.tensor([-20.0, -30.0, -1.0])
        pillars = pillarize(torch.cat([xyz, torch.ones(1, n, 1)], dim=2), torch.tensor([n]), grid)
        opened.clear()
        lane_sampling.__dict__["_Level"].distance_sq = counting
        try:
            sample_lane_pillars(roi, pillars, grid)
        finally:
            lane_sampling.__dict__["_Level"].distance_sq = original
        totals.append(sum(opened))
    assert totals[1] <= totals[0]  # 10x the pillars (nearly every cell full): no more distances computed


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
