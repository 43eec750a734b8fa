"""Lane-level pillar sampling (paper Sec. III-C, ``V_lane``).

For every ROI point of ``R_lane`` keep the nearest non-empty pillar, so a
sample always yields exactly ``N_d * N_p`` kept pillars (600 in the paper
configuration; two ROI points may keep the same pillar). A pillar is the box
``lower..upper`` (its grid cell in x/y, its points' own z extent), and the
distance from an ROI point to a pillar is the Euclidean distance to that box
(0 inside it). Ties go to the pillar with the lowest cell number.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from lfp_lightning.model.pillars import Pillars

__all__ = ["LanePillars", "box_distance_sq", "sample_lane_pillars"]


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
        counts = []
        for b in range(self.index.shape[0]):
            kept = self.index[b][self.found[b]]
            counts.append(torch.unique(kept).numel())
        return torch.tensor(counts, dtype=torch.long, device=self.index.device)


def box_distance_sq(query: Tensor, lower: Tensor, upper: Tensor) -> Tensor:
    """Squared distance ``[B, Q, M]`` from points ``[B, Q, 3]`` to boxes ``[B, M, 3]`` (0 inside)."""
    q = query[:, :, None, :]
    gap = torch.clamp(lower[:, None] - q, min=0) + torch.clamp(q - upper[:, None], min=0)
    return (gap * gap).sum(-1)


@torch.no_grad()
def _nearest(roi: Tensor, pillars: Pillars) -> tuple[Tensor, Tensor]:
    dist = box_distance_sq(roi.to(pillars.lower.dtype), pillars.lower, pillars.upper)
    dist = dist.masked_fill(~pillars.valid[:, None, :], float("inf"))
    if dist.shape[-1] == 0:
        empty = roi.new_full(roi.shape[:2], float("inf"))
        return torch.full(roi.shape[:2], -1, dtype=torch.long, device=roi.device), empty
    best, index = dist.min(dim=-1)
    return index, best.sqrt()


def sample_lane_pillars(lane_prior: Tensor, pillars: Pillars) -> LanePillars:
    """Keep, for each ROI point of ``lane_prior [B, N_d, N_p, 3]`` (m), the nearest non-empty pillar."""
    b = lane_prior.shape[0]
    roi = lane_prior.detach().reshape(b, -1, 3)
    index, distance = _nearest(roi, pillars)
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
