"""Pure-PyTorch pillarisation of a LiDAR sweep (paper Sec. III-C; PointPillars).

Points ``[B, N, 4]`` (x, y, z in metres in the ego frame, intensity), valid
up to ``counts[b]``, are binned into pillars of ``pillar_size`` (default
``[0.5, 0.5, 8]`` m) over the BEV range; a point outside the range is
dropped. Each non-empty pillar's vertical extent is set from its own points
(``z_min``..``z_max``) instead of the nominal 8 m. Per pillar, the first
``max_points`` points in sweep order are kept (OpenPCDet keeps the first 32
as well). Only ``sort``/``cumsum``/``cummax``/``scatter_reduce``/``index_copy_`` are
used: no compiled extension, the same code on CPU and CUDA.

Cells are numbered ``ix * ny + iy`` with ``ix`` along x and ``iy`` along y.
Non-empty pillars are listed per sample in increasing cell order, padded to
the largest count ``M`` in the batch.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from lfp_lightning.model.priors import BEV_MAX, BEV_MIN

__all__ = ["PillarGrid", "Pillars", "pillarize"]


@dataclass(frozen=True)
class PillarGrid:
    """A regular BEV grid: range ``[bev_min, bev_max)`` (m) split into ``pillar_size`` cells."""

    bev_min: tuple[float, float, float] = BEV_MIN
    bev_max: tuple[float, float, float] = BEV_MAX
    pillar_size: tuple[float, float, float] = (0.5, 0.5, 8.0)

    def __post_init__(self) -> None:
        for name in ("bev_min", "bev_max", "pillar_size"):
            value = getattr(self, name)
            if len(value) != 3:
                raise ValueError(f"PillarGrid.{name}: expected 3 values (x, y, z), got {value}")
        if any(s <= 0 for s in self.pillar_size):
            raise ValueError(f"PillarGrid.pillar_size: expected positive sizes, got {self.pillar_size}")
        if any(hi <= lo for lo, hi in zip(self.bev_min, self.bev_max, strict=True)):
            raise ValueError(f"PillarGrid: bev_max {self.bev_max} must exceed bev_min {self.bev_min}")

    @property
    def nx(self) -> int:
        return round((self.bev_max[0] - self.bev_min[0]) / self.pillar_size[0])

    @property
    def ny(self) -> int:
        return round((self.bev_max[1] - self.bev_min[1]) / self.pillar_size[1])

    @property
    def num_cells(self) -> int:
        return self.nx * self.ny


@dataclass
class Pillars:
    """Non-empty pillars of a batch (``M`` = most non-empty pillars of any sample).

    ``points [B, M, T, 4]`` holds up to ``T = max_points`` points per pillar
    (``point_mask [B, M, T]``); ``cell [B, M]`` the cell number (-1 padding);
    ``valid [B, M]``; ``num_points [B, M]`` all points that fell in it (before
    the ``T`` cap); ``z_min``/``z_max`` ``[B, M]`` its vertical extent (m);
    ``lower``/``upper`` ``[B, M, 3]`` the pillar box corners (x, y from the
    grid, z from its points).
    """

    points: Tensor
    point_mask: Tensor
    cell: Tensor
    valid: Tensor
    num_points: Tensor
    z_min: Tensor
    z_max: Tensor
    lower: Tensor
    upper: Tensor
    points_in_range: Tensor  # [B] long

    @property
    def count(self) -> Tensor:
        """``[B]`` non-empty pillars per sample."""
        return self.valid.sum(dim=1)

    @property
    def center(self) -> Tensor:
        """``[B, M, 3]`` pillar centres; z is the middle of the points' own extent."""
        return (self.lower + self.upper) / 2


def point_cells(points: Tensor, counts: Tensor, grid: PillarGrid) -> Tensor:
    """``[B, N]`` long cell number of each point, -1 for padding or out-of-range points.

    One coordinate at a time (``[B, N]`` planes: a reduction over a size-3 last axis is slow on a CPU).
    """
    real = torch.arange(points.shape[1], device=points.device)[None, :] < counts[:, None]
    inside, index = real, []
    for axis in range(3):
        c = points[..., axis]
        inside = inside & (c >= grid.bev_min[axis]) & (c < grid.bev_max[axis])
        if axis < 2:
            index.append(torch.floor((c - grid.bev_min[axis]) / grid.pillar_size[axis]).long())
    ix = index[0].clamp(0, grid.nx - 1)
    iy = index[1].clamp(0, grid.ny - 1)
    return torch.where(inside, ix * grid.ny + iy, -1)


@dataclass
class _Runs:
    """The points of a batch sorted by cell (stable: sweep order inside a cell), as runs of one cell each.

    ``cell``/``index`` ``[B, N]`` the sorted points' cells (``G`` for a dropped point, sorted last) and
    original positions; ``slot [B, N]`` the run's number (its pillar slot: cells in increasing order);
    ``rank [B, N]`` the point's position inside its run; ``first [B, N]`` whether it starts a run.
    """

    cell: Tensor
    index: Tensor
    slot: Tensor
    rank: Tensor
    first: Tensor

    @classmethod
    def of(cls, bins: Tensor) -> _Runs:
        order = torch.sort(bins, dim=1, stable=True)
        cell = order.values
        first = torch.ones_like(cell, dtype=torch.bool)
        first[:, 1:] = cell[:, 1:] != cell[:, :-1]
        position = torch.arange(cell.shape[1], device=cell.device).expand_as(cell)
        start = torch.cummax(torch.where(first, position, 0), dim=1).values
        return cls(cell, order.indices, torch.cumsum(first, dim=1) - 1, position - start, first)


def pillarize(points: Tensor, counts: Tensor, grid: PillarGrid, max_points: int = 32) -> Pillars:
    """Bin ``points [B, N, 4]`` (valid up to ``counts [B]``) into the non-empty pillars of ``grid``.

    One stable sort by cell: each non-empty cell is a run of the sorted points, its slot the run's number;
    counts, z extents and the first ``max_points`` points come from the runs (no pass over the empty cells).
    """
    if points.dim() != 3 or points.shape[-1] != 4:
        raise ValueError(f"pillarize: points must be [B, N, 4], got {list(points.shape)}")
    if counts.shape != points.shape[:1]:
        raise ValueError(f"pillarize: counts must be [B]={list(points.shape[:1])}, got {list(counts.shape)}")
    b, n = points.shape[:2]
    g, t, device = grid.num_cells, max_points, points.device
    cells = point_cells(points, counts.to(device), grid)  # [B, N]
    runs = _Runs.of(torch.where(cells >= 0, cells, g))  # dump bin g for dropped points: sorted last
    kept = runs.cell < g
    pillars = (runs.first & kept).sum(1)  # [B]
    m = int(pillars.max()) if b > 0 and n > 0 else 0
    batch = torch.arange(b, device=device)[:, None].expand(b, n)
    sel = torch.nonzero(kept.view(-1), as_tuple=True)[0]  # sorted in-range points, into [B * N]
    sel_batch, sel_slot = batch.reshape(-1).index_select(0, sel), runs.slot.view(-1).index_select(0, sel)
    flat_slot = sel_batch * m + sel_slot  # into [B * M]
    source = sel_batch * n + runs.index.view(-1).index_select(0, sel)  # into [B * N]
    z = points[..., 2].reshape(-1).index_select(0, source)
    inf = torch.full((b * m,), float("inf"), dtype=points.dtype, device=device)
    z_min = inf.scatter_reduce(0, flat_slot, z, reduce="amin").view(b, m)
    z_max = (-inf).scatter_reduce(0, flat_slot, z, reduce="amax").view(b, m)
    num = torch.zeros(b * m, dtype=torch.long, device=device).scatter_add_(0, flat_slot, torch.ones_like(flat_slot))
    cell = torch.full((b * m,), -1, dtype=torch.long, device=device).scatter_(
        0, flat_slot, runs.cell.view(-1).index_select(0, sel)
    )
    in_table = runs.rank.view(-1).index_select(0, sel)
    capped = torch.nonzero(in_table < t, as_tuple=True)[0]
    dest = flat_slot.index_select(0, capped) * t + in_table.index_select(0, capped)  # into [B * M * T]
    table = points.new_zeros((b * m * t, 4)).index_copy_(
        0, dest, points.reshape(-1, 4).index_select(0, source.index_select(0, capped))
    )
    mask = torch.zeros(b * m * t, dtype=torch.bool, device=device).index_fill_(0, dest, True)
    cell = cell.view(b, m)
    valid = cell >= 0
    zero = points.new_zeros(())
    z_min, z_max = torch.where(valid, z_min, zero), torch.where(valid, z_max, zero)
    safe = cell.clamp(min=0)
    sx, sy = grid.pillar_size[0], grid.pillar_size[1]
    x0 = grid.bev_min[0] + (safe // grid.ny).to(points.dtype) * sx
    y0 = grid.bev_min[1] + (safe % grid.ny).to(points.dtype) * sy
    return Pillars(
        points=table.view(b, m, t, 4),
        point_mask=mask.view(b, m, t),
        cell=cell,
        valid=valid,
        num_points=num.view(b, m),
        z_min=z_min,
        z_max=z_max,
        lower=torch.stack([x0, y0, z_min], dim=-1),
        upper=torch.stack([x0 + sx, y0 + sy, z_max], dim=-1),
        points_in_range=(cells >= 0).sum(1),
    )
