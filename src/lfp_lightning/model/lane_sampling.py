"""Lane-level pillar sampling (paper Sec. III-C, ``V_lane``).

For every ROI point of ``R_lane`` keep the nearest non-empty pillar, so a
sample always yields exactly ``N_d * N_p`` kept pillars (600 in the paper
configuration; two ROI points may keep the same pillar). A pillar is the box
``lower..upper`` (its grid cell in x/y, its points' own z extent), and the
distance from an ROI point to a pillar is the Euclidean distance to that box
(0 inside it). Ties go to the pillar with the lowest cell number.

The search is exact but does not test every pillar when it can avoid it:
given the grid, it first looks at the (2R+1)^2 cells around each ROI point
(R = 3); a pillar outside that window is at least ``margin`` metres away in
x/y, so a candidate nearer than ``margin`` is provably the nearest. The rows
it cannot prove (no return near the point, or a point far above or below
the returns) are searched again in a window wide enough to prove the best
candidate found so far (twice as wide where none was found): windows of
3, 6, 12 and 24 cells, each row in the smallest one that can prove it.
Only the rows that are more than about 12 m from every return are compared
with every pillar. The cost follows the ROI points' distance to the returns, not the
number of pillars.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from lfp_lightning.model.pillars import PillarGrid, Pillars

__all__ = ["LanePillars", "box_distance_sq", "sample_lane_pillars"]

WINDOW_RADIUS = 3  # cells each side of an ROI point searched first
WINDOW_RADII = (3, 6, 12, 24)  # the growing windows (cells) tried before the brute force


@dataclass
class LanePillars:
    """The pillars kept for ``Q = N_d * N_p`` ROI points.

    ``index [B, Q]`` slot into ``Pillars`` (-1 where the sample has no
    pillar), ``found [B, Q]`` bool, ``points [B, Q, T, 4]`` and
    ``point_mask [B, Q, T]`` their points, ``center [B, Q, 3]`` (m),
    ``distance [B, Q]`` ROI-point-to-pillar distance (m, inf when not found).
    """

    index: Tensor
    found: Tensor
    points: Tensor
    point_mask: Tensor
    center: Tensor
    distance: Tensor

    def unique_count(self) -> Tensor:
        """``[B]`` number of distinct pillars kept per sample."""
        keys = torch.where(self.found, self.index, torch.full_like(self.index, -1)).sort(dim=1).values
        first = torch.ones_like(keys, dtype=torch.bool)
        first[:, 1:] = keys[:, 1:] != keys[:, :-1]
        return (first & (keys >= 0)).sum(dim=1)


def box_distance_sq(query: Tensor, lower: Tensor, upper: Tensor) -> Tensor:
    """Squared distance ``[B, Q, M]`` from points ``[B, Q, 3]`` to boxes ``[B, M, 3]`` (0 inside).

    Computed one axis at a time on ``[B, Q, M]`` planes: a ``[B, Q, M, 3]``
    tensor reduced over its size-3 last axis is about twice as slow on a CPU.
    """
    total = torch.zeros((), dtype=query.dtype, device=query.device)
    for axis in range(3):
        q = query[:, :, axis, None]
        gap = torch.clamp(lower[:, None, :, axis] - q, min=0) + torch.clamp(q - upper[:, None, :, axis], min=0)
        total = total + gap * gap
    return total


@dataclass
class _CellMaps:
    """Per-sample dense maps over the grid's cells (plus a last, always empty, cell): ``[B, G + 1]`` each.

    ``slot`` the pillar slot of a non-empty cell (-1 elsewhere); ``z_low`` / ``z_high`` its pillar's vertical
    extent (m; +inf / -inf for an empty cell, so that its distance is inf).
    """

    slot: Tensor
    z_low: Tensor
    z_high: Tensor

    @classmethod
    def of(cls, pillars: Pillars, grid: PillarGrid) -> _CellMaps:
        b = pillars.valid.shape[0]
        shape, device, dtype = (b, grid.num_cells + 1), pillars.valid.device, pillars.lower.dtype
        bi, mi = torch.nonzero(pillars.valid, as_tuple=True)
        cells = pillars.cell[bi, mi]
        slot = torch.full(shape, -1, dtype=torch.long, device=device)
        slot[bi, cells] = mi
        z_low = torch.full(shape, float("inf"), dtype=dtype, device=device)
        z_low[bi, cells] = pillars.lower[bi, mi, 2]
        z_high = torch.full(shape, -float("inf"), dtype=dtype, device=device)
        z_high[bi, cells] = pillars.upper[bi, mi, 2]
        return cls(slot, z_low, z_high)


def _axis_gaps(position: Tensor, cell: Tensor, offsets: Tensor, low: float, size: float) -> Tensor:
    """``[S, 2R + 1]`` distance (m) along one axis from ``position [S]`` to the cells ``cell + offsets``.

    The cell bounds are computed as ``pillarize`` computes its pillars' (``low + index * size``, then
    ``+ size``), so that the distances equal the brute force's bit for bit.
    """
    lower = low + (cell[:, None] + offsets).to(position.dtype) * size
    upper = lower + size
    point = position[:, None]
    return torch.clamp(lower - point, min=0) + torch.clamp(point - upper, min=0)


def _window_search(
    point: Tensor, batch: Tensor, maps: _CellMaps, grid: PillarGrid, radius: int
) -> tuple[Tensor, Tensor, Tensor]:
    """Nearest pillar among the ``(2 radius + 1)^2`` cells around each of ``point [S, 3]`` (sample ``batch [S]``).

    Returns its slot ``[S]`` (-1 where none), squared distance ``[S]`` (inf where none) and whether it is
    proven the nearest of all pillars: nearer than every cell outside the window can be. The x and y gaps
    depend on the cell's column and row only (``[S, 2R + 1]`` each); the z gap is read from ``maps``.
    """
    nx, ny = grid.nx, grid.ny
    (x_low, y_low), (sx, sy) = grid.bev_min[:2], grid.pillar_size[:2]
    cx = torch.floor((point[:, 0] - x_low) / sx).long().clamp(0, nx - 1)
    cy = torch.floor((point[:, 1] - y_low) / sy).long().clamp(0, ny - 1)
    steps = torch.arange(-radius, radius + 1, device=point.device)
    gap_x = _axis_gaps(point[:, 0], cx, steps, x_low, sx)  # [S, 2R + 1]
    gap_y = _axis_gaps(point[:, 1], cy, steps, y_low, sy)
    wx, wy = cx[:, None, None] + steps[:, None], cy[:, None, None] + steps  # [S, 2R + 1, 1], [S, 1, 2R + 1]
    inside = (wx >= 0) & (wx < nx) & (wy >= 0) & (wy < ny)
    cells = torch.where(inside, wx * ny + wy, grid.num_cells).flatten(1)  # [S, W], x-major: numbers increase
    flat = cells + (batch * (grid.num_cells + 1))[:, None]  # into the flattened [B * (G + 1)] maps
    z = point[:, 2, None]
    gap_z = torch.clamp(torch.take(maps.z_low, flat) - z, min=0) + torch.clamp(z - torch.take(maps.z_high, flat), min=0)
    dist = ((gap_x * gap_x)[:, :, None] + (gap_y * gap_y)[:, None, :]).flatten(1) + gap_z * gap_z
    best, k = dist.min(dim=-1)  # first minimum: the lowest cell number among ties
    index = torch.take(maps.slot, torch.gather(flat, 1, k[:, None])[:, 0])
    # distance from the point to the window's edge; no limit on a side past the grid's edge
    inf = point.new_tensor(float("inf"))
    px, py = point[:, 0], point[:, 1]
    margin = torch.stack(
        [
            torch.where(cx - radius <= 0, inf, px - (x_low + (cx - radius).to(point.dtype) * sx)),
            torch.where(cx + radius >= nx - 1, inf, x_low + (cx + radius + 1).to(point.dtype) * sx - px),
            torch.where(cy - radius <= 0, inf, py - (y_low + (cy - radius).to(point.dtype) * sy)),
            torch.where(cy + radius >= ny - 1, inf, y_low + (cy + radius + 1).to(point.dtype) * sy - py),
        ],
        dim=-1,
    ).amin(-1)
    proven = best < margin.clamp(min=0) ** 2  # strict: an equal pillar outside could have a lower cell number
    return index, best, proven


def _needed_radius(best: Tensor, radius: int, grid: PillarGrid) -> Tensor:
    """``[S]`` window radius (cells) that can prove a row whose best squared distance so far is ``best [S]``.

    A window's edge must lie farther than the candidate: its distance in cells plus one, plus one for the
    point's offset inside its own cell. A row with no candidate doubles the radius.
    """
    reach = torch.floor(best.sqrt() / min(grid.pillar_size[:2])).clamp(max=1e6).long() + 2
    return torch.where(torch.isfinite(best), reach.clamp(min=radius + 1), torch.full_like(reach, 2 * radius))


@torch.no_grad()
def _nearest(roi: Tensor, pillars: Pillars, grid: PillarGrid | None = None) -> tuple[Tensor, Tensor]:
    """Slot ``[B, Q]`` and box distance ``[B, Q]`` (m, inf where none) of each ROI point's nearest pillar.

    With ``grid``: windows of radius 3, 6, 12 and 24 cells, each for the rows that the smaller ones left
    unproven and that it can prove, then every pillar for the rest. Without: every pillar for every row.
    """
    b, q, _ = roi.shape
    if pillars.lower.shape[1] == 0:
        return torch.full((b, q), -1, dtype=torch.long, device=roi.device), roi.new_full((b, q), float("inf"))
    roi = roi.to(pillars.lower.dtype)
    index = torch.zeros(b * q, dtype=torch.long, device=roi.device)
    best = roi.new_full((b * q,), float("inf"))
    rows = torch.arange(b * q, device=roi.device)  # rows (b * Q + q) not yet proven
    if grid is not None:
        maps = _CellMaps.of(pillars, grid)
        flat = roi.reshape(b * q, 3)
        needed = torch.full_like(rows, WINDOW_RADIUS)
        for radius in WINDOW_RADII:
            here = needed <= radius
            if not bool(here.any()):
                continue
            sel = rows[here]
            found, dist, proven = _window_search(flat[sel], sel // q, maps, grid, radius)
            index[sel], best[sel] = found, dist
            needed[here] = _needed_radius(dist, radius, grid)
            keep = ~here
            keep[here] = ~proven
            rows, needed = rows[keep], needed[keep]
            if not rows.numel():
                break
    if rows.numel():
        rb, rq = rows // q, rows % q
        dist = box_distance_sq(roi[rb, rq][:, None], pillars.lower[rb], pillars.upper[rb])[:, 0]  # [S, M]
        dist = dist.masked_fill(~pillars.valid[rb], float("inf"))
        best[rows], index[rows] = dist.min(dim=-1)
    return index.view(b, q), best.view(b, q).sqrt()


def sample_lane_pillars(lane_prior: Tensor, pillars: Pillars, grid: PillarGrid | None = None) -> LanePillars:
    """Keep, for each ROI point of ``lane_prior [B, N_d, N_p, 3]`` (m), the nearest non-empty pillar.

    ``grid`` is the grid ``pillars`` were made on; with it the search skips
    most pillars (same result), without it every pillar is compared.
    """
    b = lane_prior.shape[0]
    roi = lane_prior.detach().reshape(b, -1, 3)
    index, distance = _nearest(roi, pillars, grid)
    found = torch.isfinite(distance)
    safe = torch.where(found, index, torch.zeros_like(index))
    if pillars.points.shape[1] == 0:
        t = pillars.points.shape[2]
        points = pillars.points.new_zeros((b, roi.shape[1], t, 4))
        mask = torch.zeros((b, roi.shape[1], t), dtype=torch.bool, device=roi.device)
        center = pillars.points.new_zeros((b, roi.shape[1], 3))
    else:
        batch = torch.arange(b, device=roi.device)[:, None]
        points = pillars.points[batch, safe]
        mask = pillars.point_mask[batch, safe] & found[..., None]
        center = pillars.center[batch, safe]
    return LanePillars(
        index=torch.where(found, index, torch.full_like(index, -1)),
        found=found,
        points=points,
        point_mask=mask,
        center=center,
        distance=distance,
    )
