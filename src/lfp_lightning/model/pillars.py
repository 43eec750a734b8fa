"""Pure-PyTorch pillarisation of a LiDAR sweep (paper Sec. III-C; PointPillars).

Points ``[B, N, 4]`` (x, y, z in metres in the ego frame, intensity), valid
up to ``counts[b]``, are binned into pillars of ``pillar_size`` (default
``[0.5, 0.5, 8]`` m) over the BEV range; a point outside the range is
dropped. Each non-empty pillar's vertical extent is set from its own points
(``z_min``..``z_max``) instead of the nominal 8 m. Per pillar, the first
``max_points`` points in sweep order are kept (OpenPCDet keeps the first 32
as well). Only ``Tensor.scatter_reduce``/``scatter_add``/``searchsorted`` are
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
    """``[B, N]`` long cell number of each point, -1 for padding or out-of-range points."""
    low = points.new_tensor(grid.bev_min)
    size = points.new_tensor(grid.pillar_size)
    xyz = points[..., :3]
    real = torch.arange(points.shape[1], device=points.device)[None, :] < counts[:, None]
    inside = real & (xyz >= low).all(-1) & (xyz < points.new_tensor(grid.bev_max)).all(-1)
    index = torch.floor((xyz - low) / size).long()
    ix = index[..., 0].clamp(0, grid.nx - 1)
    iy = index[..., 1].clamp(0, grid.ny - 1)
    return torch.where(inside, ix * grid.ny + iy, torch.full_like(ix, -1))


def pillarize(points: Tensor, counts: Tensor, grid: PillarGrid, max_points: int = 32) -> Pillars:
    """Bin ``points [B, N, 4]`` (valid up to ``counts [B]``) into the non-empty pillars of ``grid``."""
    if points.dim() != 3 or points.shape[-1] != 4:
        raise ValueError(f"pillarize: points must be [B, N, 4], got {list(points.shape)}")
    if counts.shape != points.shape[:1]:
        raise ValueError(f"pillarize: counts must be [B]={list(points.shape[:1])}, got {list(counts.shape)}")
    b, n = points.shape[:2]
    g = grid.num_cells
    device = points.device
    cells = point_cells(points, counts.to(device), grid)  # [B, N]
    bins = torch.where(cells >= 0, cells, torch.full_like(cells, g))  # dump bin g for dropped points
    z = points[..., 2]
    num = torch.zeros((b, g + 1), dtype=torch.long, device=device).scatter_add_(1, bins, torch.ones_like(bins))
    inf = torch.full((b, g + 1), float("inf"), dtype=points.dtype, device=device)
    z_lo = inf.scatter_reduce(1, bins, z, reduce="amin", include_self=True)[:, :g]
    z_hi = (-inf).scatter_reduce(1, bins, z, reduce="amax", include_self=True)[:, :g]
    num = num[:, :g]
    occupied = num > 0  # [B, G]
    m = int(occupied.sum(1).max()) if b > 0 else 0
    # non-empty cells first, in increasing cell order (stable sort of the empty flags)
    order = torch.sort((~occupied).to(torch.uint8), dim=1, stable=True).indices[:, :m]  # [B, M]
    valid = torch.gather(occupied, 1, order)
    cell = torch.where(valid, order, torch.full_like(order, -1))
    slot_of_cell = torch.cumsum(occupied.long(), dim=1) - 1  # [B, G] slot of a non-empty cell

    # rank of each point inside its pillar (sweep order), via a stable sort by cell
    sort = torch.sort(bins, dim=1, stable=True)
    sorted_bins = sort.values
    first = torch.searchsorted(sorted_bins, sorted_bins, right=False)
    rank_sorted = torch.arange(n, device=device)[None, :] - first
    rank = torch.empty_like(rank_sorted).scatter_(1, sort.indices, rank_sorted)
    keep = (cells >= 0) & (rank < max_points)
    table = points.new_zeros((b, m, max_points, 4))
    mask = torch.zeros((b, m, max_points), dtype=torch.bool, device=device)
    bi, pi = torch.nonzero(keep, as_tuple=True)
    slot = slot_of_cell[bi, cells[bi, pi]]
    table[bi, slot, rank[bi, pi]] = points[bi, pi]
    mask[bi, slot, rank[bi, pi]] = True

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
