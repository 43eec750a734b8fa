"""Dynamic-pillar reference, written the way public CARLA driving codebases do it.

LAV (``dotchen/LAV``, ``lav/models/point_pillar.py``, ``PointPillarNet``)
and OpenPCDet's ``DynamicPillarVFE`` (used by several CARLA agents) group
points into pillars with ``torch.unique(coords, return_inverse=True,
dim=0)`` and then ``torch_scatter.scatter_mean`` / ``scatter_max`` over the
inverse indices. ``torch_scatter`` is a compiled extension, so here the same
steps use PyTorch's own ``index_add_`` / ``scatter_reduce`` (equivalent
results). This is the baseline the benchmarks compare ``pillarize`` +
``sample_lane_pillars`` against; it is not used by the model.

* ``reference_pillar_generation``: range filter, integer pillar coordinates
  ``(batch, ix, iy)``, ``unique(..., dim=0)``, and OpenPCDet's 10 point
  features (x, y, z, intensity, offset from the pillar's point mean, offset
  from the pillar centre) for every point of the sweep;
* ``flat_key=True``: the same with a 1-D ``unique`` over one integer key
  per pillar instead of ``unique(dim=0)`` over coordinate rows (PyTorch's
  row-wise unique is slow on the CPU); a stronger baseline than the public
  code, reported beside it;
* ``ReferencePillarNet``: that, then Linear-BN-ReLU per point and a scatter
  max into one feature per non-empty pillar (all of them, not lane-level).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from lfp_lightning.model.pillars import PillarGrid

__all__ = ["DynamicPillars", "ReferencePillarNet", "reference_pillar_generation"]


@dataclass
class DynamicPillars:
    """Points of all samples ``[P, 10]`` decorated, their pillar ``inverse [P]``, pillars ``coords [M, 3]``."""

    features: Tensor
    inverse: Tensor
    coords: Tensor  # [M, 3] long: batch, ix, iy

    @property
    def num_pillars(self) -> int:
        return int(self.coords.shape[0])


def reference_pillar_generation(
    points: Tensor, counts: Tensor, grid: PillarGrid, flat_key: bool = False
) -> DynamicPillars:
    """``points [B, N, 4]`` (valid up to ``counts [B]``) -> decorated points and their dynamic pillars."""
    n = points.shape[1]
    low = points.new_tensor(grid.bev_min)
    high = points.new_tensor(grid.bev_max)
    size = points.new_tensor(grid.pillar_size)
    real = torch.arange(n, device=points.device)[None, :] < counts[:, None].to(points.device)
    keep = real & ((points[..., :3] >= low) & (points[..., :3] < high)).all(-1)
    batch_index, point_index = torch.nonzero(keep, as_tuple=True)
    kept = points[batch_index, point_index]  # [P, 4]
    cell = torch.floor((kept[:, :2] - low[:2]) / size[:2]).long()
    if flat_key:
        key = (batch_index * grid.nx + cell[:, 0]) * grid.ny + cell[:, 1]
        unique_key, inverse = torch.unique(key, return_inverse=True)
        cells = unique_key % (grid.nx * grid.ny)
        unique_coords = torch.stack([unique_key // (grid.nx * grid.ny), cells // grid.ny, cells % grid.ny], dim=1)
    else:
        coords = torch.cat([batch_index[:, None], cell], dim=1)  # [P, 3]
        unique_coords, inverse = torch.unique(coords, return_inverse=True, dim=0)
    m = unique_coords.shape[0]
    xyz = kept[:, :3]
    count = torch.zeros(m, dtype=kept.dtype, device=kept.device).index_add_(0, inverse, torch.ones_like(xyz[:, 0]))
    mean = torch.zeros(m, 3, dtype=kept.dtype, device=kept.device).index_add_(0, inverse, xyz) / count[:, None]
    z_lo = torch.full((m,), float("inf"), dtype=kept.dtype, device=kept.device)
    z_hi = torch.full((m,), float("-inf"), dtype=kept.dtype, device=kept.device)
    z_lo = z_lo.scatter_reduce(0, inverse, xyz[:, 2], reduce="amin")
    z_hi = z_hi.scatter_reduce(0, inverse, xyz[:, 2], reduce="amax")
    centre_xy = (unique_coords[:, 1:].to(kept.dtype) + 0.5) * size[:2] + low[:2]
    centre = torch.cat([centre_xy, ((z_lo + z_hi) / 2)[:, None]], dim=1)
    features = torch.cat([kept, xyz - mean[inverse], xyz - centre[inverse]], dim=1)
    return DynamicPillars(features=features, inverse=inverse, coords=unique_coords)


class ReferencePillarNet(nn.Module):
    """``reference_pillar_generation`` + Linear-BN-ReLU + scatter max -> ``[M, C]`` (every non-empty pillar)."""

    def __init__(self, grid: PillarGrid, out_channels: int = 64) -> None:
        super().__init__()
        self.grid = grid
        self.linear = nn.Linear(10, out_channels, bias=False)
        self.norm = nn.BatchNorm1d(out_channels, eps=1e-3, momentum=0.01)

    def forward(self, points: Tensor, counts: Tensor) -> Tensor:
        pillars = reference_pillar_generation(points, counts, self.grid)
        x = torch.relu(self.norm(self.linear(pillars.features)))
        index = pillars.inverse[:, None].expand_as(x)
        out = x.new_zeros((pillars.num_pillars, x.shape[1]))
        return out.scatter_reduce(0, index, x, reduce="amax", include_self=False)
