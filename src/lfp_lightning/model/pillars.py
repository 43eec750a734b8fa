"""Pure-PyTorch pillarisation of a LiDAR sweep (paper Sec. III-C; PointPillars).

Points ``[B, N, 4]`` (x, y, z in metres in the ego frame, intensity), valid
up to ``counts[b]``, are binned into pillars of ``pillar_size`` (default
``[0.5, 0.5, 8]`` m) over the BEV range; a point outside the range is
dropped. Each non-empty pillar's vertical extent is set from its own points
(``z_min``..``z_max``) instead of the nominal 8 m. Per pillar, the first
``max_points`` points in sweep order are kept (OpenPCDet keeps the first 32
as well). Only ``Tensor.scatter_reduce``/``scatter_add``/``sort``/``cumsum`` are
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


def _occupied_slots(occupied: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Non-empty cells of ``occupied [B, G]`` in increasing cell order, padded to ``M`` (the most of any sample).

    Returns ``cell [B, M]`` (-1 padding), ``valid [B, M]`` and ``slot_of_cell [B, G]`` (a non-empty cell's slot).
    """
    b = occupied.shape[0]
    slot_of_cell = torch.cumsum(occupied, dim=1) - 1  # [B, G]
    m = int(slot_of_cell[:, -1].max()) + 1 if b > 0 and occupied.shape[1] > 0 else 0
    bi, ci = torch.nonzero(occupied, as_tuple=True)  # row-major: increasing cells per sample
    cell = torch.full((b, m), -1, dtype=torch.long, device=occupied.device)
    cell.index_put_((bi, slot_of_cell[bi, ci]), ci)
    return cell, cell >= 0, slot_of_cell


def _point_table(
    points: Tensor, bins: Tensor, num: Tensor, slot_of_cell: Tensor, m: int, max_points: int
) -> tuple[Tensor, Tensor]:
    """The first ``max_points`` points of each pillar in sweep order: ``[B, M, T, 4]`` and their mask ``[B, M, T]``.

    ``bins [B, N]`` is each point's cell (``G`` for a dropped point) and ``num [B, G + 1]`` the points per bin.
    A stable sort by bin puts each pillar's points together in sweep order; a point's rank is its sorted
    position minus its bin's first position (from the running count of ``num``).
    """
    b, n = bins.shape
    g = slot_of_cell.shape[1]
    order = torch.sort(bins, dim=1, stable=True)
    start = torch.cumsum(num, dim=1) - num  # [B, G + 1] first sorted position of each bin
    rank = torch.arange(n, device=bins.device) - torch.gather(start, 1, order.values)  # [B, N] in sorted order
    keep = torch.nonzero(((order.values < g) & (rank < max_points)).view(-1), as_tuple=True)[0]  # into [B * N]
    batch = torch.div(keep, n, rounding_mode="floor")
    cell = order.values.view(-1).index_select(0, keep)
    slot = slot_of_cell.view(-1).index_select(0, batch * g + cell)
    dest = (batch * m + slot) * max_points + rank.view(-1).index_select(0, keep)  # into [B * M * T]
    source = batch * n + order.indices.view(-1).index_select(0, keep)  # into [B * N]
    table = points.new_zeros((b * m * max_points, 4)).index_copy_(
        0, dest, points.reshape(-1, 4).index_select(0, source)
    )
    mask = torch.zeros(b * m * max_points, dtype=torch.bool, device=points.device).index_fill_(0, dest, True)
    return table.view(b, m, max_points, 4), mask.view(b, m, max_points)


def pillarize(points: Tensor, counts: Tensor, grid: PillarGrid, max_points: int = 32) -> Pillars:
    """Bin ``points [B, N, 4]`` (valid up to ``counts [B]``) into the non-empty pillars of ``grid``."""
    if points.dim() != 3 or points.shape[-1] != 4:
        raise ValueError(f"pillarize: points must be [B, N, 4], got {list(points.shape)}")
    if counts.shape != points.shape[:1]:
        raise ValueError(f"pillarize: counts must be [B]={list(points.shape[:1])}, got {list(counts.shape)}")
    b = points.shape[0]
    g = grid.num_cells
    device = points.device
    cells = point_cells(points, counts.to(device), grid)  # [B, N]
    bins = torch.where(cells >= 0, cells, g)  # dump bin g for dropped points
    z = points[..., 2]
    num = torch.zeros((b, g + 1), dtype=torch.long, device=device).scatter_add_(1, bins, torch.ones_like(bins))
    inf = torch.full((b, g + 1), float("inf"), dtype=points.dtype, device=device)
    z_lo = inf.scatter_reduce(1, bins, z, reduce="amin", include_self=True)[:, :g]
    z_hi = (-inf).scatter_reduce(1, bins, z, reduce="amax", include_self=True)[:, :g]
    cell, valid, slot_of_cell = _occupied_slots(num[:, :g] > 0)
    table, mask = _point_table(points, bins, num, slot_of_cell, cell.shape[1], max_points)

    safe = cell.clamp(min=0)
    ix, iy = safe // grid.ny, safe % grid.ny
    zero = points.new_zeros(())
    z_min = torch.where(valid, torch.gather(z_lo, 1, safe), zero)
    z_max = torch.where(valid, torch.gather(z_hi, 1, safe), zero)
    sx, sy = grid.pillar_size[0], grid.pillar_size[1]
    x0 = grid.bev_min[0] + ix.to(points.dtype) * sx
    y0 = grid.bev_min[1] + iy.to(points.dtype) * sy
    lower = torch.stack([x0, y0, z_min], dim=-1)
    upper = torch.stack([x0 + sx, y0 + sy, z_max], dim=-1)
    return Pillars(
        points=table,
        point_mask=mask,
        cell=cell,
        valid=valid,
        num_points=torch.where(valid, torch.gather(num, 1, safe), torch.zeros_like(safe)),
        z_min=z_min,
        z_max=z_max,
        lower=lower,
        upper=upper,
        points_in_range=(cells >= 0).sum(1),
    )
