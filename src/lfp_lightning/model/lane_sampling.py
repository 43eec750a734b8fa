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
x/y, so a candidate nearer than ``margin`` is provably the nearest. Only the
rows it cannot prove (no return near the ROI point) are compared with every
pillar, one axis at a time on ``[B, Q, M]`` planes.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from lfp_lightning.model.pillars import PillarGrid, Pillars

__all__ = ["LanePillars", "box_distance_sq", "sample_lane_pillars"]

WINDOW_RADIUS = 3  # cells each side of an ROI point searched before the brute force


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


def _slot_map(pillars: Pillars, grid: PillarGrid) -> Tensor:
    """``[B, G + 1]`` slot of each non-empty cell, -1 elsewhere (the extra last cell is always -1)."""
    b = pillars.valid.shape[0]
    slot_map = torch.full((b, grid.num_cells + 1), -1, dtype=torch.long, device=pillars.valid.device)
    bi, mi = torch.nonzero(pillars.valid, as_tuple=True)
    slot_map[bi, pillars.cell[bi, mi]] = mi
    return slot_map


def _window_search(roi: Tensor, pillars: Pillars, grid: PillarGrid, radius: int) -> tuple[Tensor, Tensor, Tensor]:
    """Nearest pillar among the window's cells: slot ``[B, Q]``, squared distance, and whether it is proven."""
    b, q, _ = roi.shape
    nx, ny = grid.nx, grid.ny
    low = roi.new_tensor(grid.bev_min[:2])
    size = roi.new_tensor(grid.pillar_size[:2])
    cell_xy = torch.floor((roi[..., :2] - low) / size).long()
    cx, cy = cell_xy[..., 0].clamp(0, nx - 1), cell_xy[..., 1].clamp(0, ny - 1)
    steps = torch.arange(-radius, radius + 1, device=roi.device)
    dx, dy = steps.repeat_interleave(len(steps)), steps.repeat(len(steps))  # dx-major: cell numbers increase
    wx, wy = cx[..., None] + dx, cy[..., None] + dy  # [B, Q, W]
    inside = (wx >= 0) & (wx < nx) & (wy >= 0) & (wy < ny)
    cells = torch.where(inside, wx * ny + wy, torch.full_like(wx, grid.num_cells))
    slots = torch.gather(_slot_map(pillars, grid), 1, cells.view(b, -1)).view(b, q, -1)  # -1: empty cell
    safe = slots.clamp(min=0).view(b, -1, 1).expand(-1, -1, 3)
    lower = torch.gather(pillars.lower, 1, safe).view(b, q, -1, 3)
    upper = torch.gather(pillars.upper, 1, safe).view(b, q, -1, 3)
    point = roi[:, :, None, :]
    gap = torch.clamp(lower - point, min=0) + torch.clamp(point - upper, min=0)
    dist = (gap * gap).sum(-1).masked_fill(slots < 0, float("inf"))
    best, k = dist.min(dim=-1)  # first minimum: the lowest cell number among ties
    index = torch.gather(slots, 2, k[..., None])[..., 0]
    # distance from the ROI point to the window's edge; no limit on a side past the grid's edge
    inf = roi.new_tensor(float("inf"))
    px, py = roi[..., 0], roi[..., 1]
    margin = torch.stack(
        [
            torch.where(cx - radius <= 0, inf, px - (low[0] + (cx - radius).to(roi.dtype) * size[0])),
            torch.where(cx + radius >= nx - 1, inf, low[0] + (cx + radius + 1).to(roi.dtype) * size[0] - px),
            torch.where(cy - radius <= 0, inf, py - (low[1] + (cy - radius).to(roi.dtype) * size[1])),
            torch.where(cy + radius >= ny - 1, inf, low[1] + (cy + radius + 1).to(roi.dtype) * size[1] - py),
        ],
        dim=-1,
    ).amin(-1)
    proven = best < margin.clamp(min=0) ** 2  # strict: an equal pillar outside could have a lower cell number
    return index, best, proven


@torch.no_grad()
def _nearest(roi: Tensor, pillars: Pillars, grid: PillarGrid | None = None) -> tuple[Tensor, Tensor]:
    b, q, _ = roi.shape
    if pillars.lower.shape[1] == 0:
        return torch.full((b, q), -1, dtype=torch.long, device=roi.device), roi.new_full((b, q), float("inf"))
    roi = roi.to(pillars.lower.dtype)
    if grid is None:  # no grid: compare every ROI point with every pillar
        index = torch.zeros((b, q), dtype=torch.long, device=roi.device)
        best = roi.new_full((b, q), float("inf"))
        proven = torch.zeros((b, q), dtype=torch.bool, device=roi.device)
    else:
        index, best, proven = _window_search(roi, pillars, grid, WINDOW_RADIUS)
    rb, rq = torch.nonzero(~proven, as_tuple=True)
    if rb.numel():
        dist = box_distance_sq(roi[rb, rq][:, None], pillars.lower[rb], pillars.upper[rb])[:, 0]  # [S, M]
        dist = dist.masked_fill(~pillars.valid[rb], float("inf"))
        rest_best, rest_index = dist.min(dim=-1)
        best, index = best.index_put((rb, rq), rest_best), index.index_put((rb, rq), rest_index)
    return index, best.sqrt()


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
