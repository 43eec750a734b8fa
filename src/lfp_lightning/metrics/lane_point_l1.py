"""Lane-point L1 (metres) between matched predicted and ground-truth edge points (docs/metrics.md).

Lanes are paired by the ``match`` passed to ``update`` (``LFPModule`` passes
its step's pairing, see ``lfp_lightning.training.matching``), else by
``match_lanes`` at the default costs. A pair counts only if the predicted
lane exists (``exist`` logit > 0): the geometry a downstream user receives;
lanes the model misses or invents are scored by ``AttributeF1``'s existence
F1.

Per GT point the error is the Manhattan distance ``|dx| + |dy| + |dz|``
(metres, as the paper's ``L_edg``), so ``lane_l1 = lane_l1_x + lane_l1_y +
lane_l1_z``. Near/far bins split points by the GT point's horizontal distance
to the ego (``sqrt(x² + y²) < near_distance``). ``lane_l1_along`` and
``lane_l1_across`` split the horizontal error in the GT edge's own frame:
``|e · t|`` and ``|e · n|`` for the horizontal error ``e`` and the GT edge's
unit tangent ``t`` at that point (central differences along the edge) and
normal ``n`` — how much of the error is a point slid along its lane rather
than off it. A mean with no points is NaN.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor
from torchmetrics import Metric

from lfp_lightning.core.structures import LaneMatch, LFPBatch, LFPOutput
from lfp_lightning.metrics._inputs import labels_for
from lfp_lightning.training.matching import match_output

__all__ = ["LanePointL1"]


def _mean(total: Tensor, count: Tensor) -> Tensor:
    return total / count if count > 0 else torch.full_like(total, float("nan"))


class LanePointL1(Metric):
    """Mean L1 of matched lane points. ``compute()`` →
    ``{"lane_l1", "lane_l1_x", "lane_l1_y", "lane_l1_z", "lane_l1_near", "lane_l1_far", "lane_l1_along",
    "lane_l1_across"}`` (metres)."""

    higher_is_better = False
    is_differentiable = False
    full_state_update = False

    abs_sum: Tensor
    count: Tensor
    near_sum: Tensor
    near_count: Tensor
    far_sum: Tensor
    far_count: Tensor
    along_sum: Tensor
    across_sum: Tensor

    def __init__(self, near_distance: float = 20.0, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        if near_distance <= 0:
            raise ValueError(f"LanePointL1: near_distance must be > 0 m, got {near_distance}")
        self.near_distance = float(near_distance)
        zero = torch.tensor(0.0, dtype=torch.float64)
        self.add_state("abs_sum", default=torch.zeros(3, dtype=torch.float64), dist_reduce_fx="sum")
        for name in ("count", "near_sum", "near_count", "far_sum", "far_count", "along_sum", "across_sum"):
            self.add_state(name, default=zero.clone(), dist_reduce_fx="sum")

    def update(self, output: LFPOutput, batch: LFPBatch, match: LaneMatch | None = None) -> None:
        """Add a batch; ``match`` pairs its lanes (``match_lanes`` at the default costs when None)."""
        labels = labels_for(output, batch, "LanePointL1")
        pred, gt = output.lanes, labels.lanes
        if match is None:
            match = match_output(output, labels)
        keep = pred.exist[match.batch, match.pred] > 0
        b, p, g = match.batch[keep], match.pred[keep], match.gt[keep]
        gt_edges = gt.points[b, g].double()  # [K, 2, P, 3]
        gt_points = gt_edges.reshape(-1, 3)
        signed = pred.points[b, p].reshape(-1, 3).double() - gt_points
        err = signed.abs()  # [K*2*P, 3]
        if gt_edges.shape[2] > 1:
            tangent = torch.gradient(gt_edges[..., :2], dim=2)[0].reshape(-1, 2)
            tangent = tangent / tangent.norm(dim=1, keepdim=True).clamp(min=1e-9)
            normal = torch.stack([-tangent[:, 1], tangent[:, 0]], dim=1)
            self.along_sum += (signed[:, :2] * tangent).sum(1).abs().sum()
            self.across_sum += (signed[:, :2] * normal).sum(1).abs().sum()
        l1 = err.sum(dim=1)
        near = gt_points[:, :2].norm(dim=1) < self.near_distance
        self.abs_sum += err.sum(dim=0)
        self.count += l1.numel()
        self.near_sum += l1[near].sum()
        self.near_count += near.sum()
        self.far_sum += l1[~near].sum()
        self.far_count += (~near).sum()

    def compute(self) -> dict[str, Tensor]:
        per_axis = _mean(self.abs_sum, self.count)
        return {
            "lane_l1": per_axis.sum(),
            "lane_l1_x": per_axis[0],
            "lane_l1_y": per_axis[1],
            "lane_l1_z": per_axis[2],
            "lane_l1_near": _mean(self.near_sum, self.near_count),
            "lane_l1_far": _mean(self.far_sum, self.far_count),
            "lane_l1_along": _mean(self.along_sum, self.count),
            "lane_l1_across": _mean(self.across_sum, self.count),
        }
