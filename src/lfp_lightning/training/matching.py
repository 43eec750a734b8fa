"""Pairing predicted with ground-truth lanes.

``match_lanes`` is the Hungarian (DETR style) matching of the paper. The cost
of pairing prediction ``i`` with ground-truth lane ``j`` is

    point_weight * mean_k |p_i,k - g_j,k|_1  -  exist_weight * sigmoid(exist_i)

(mean over both edges' points and x/y/z, metres), solved with
``scipy.optimize.linear_sum_assignment``. ``HungarianMatcher`` fixes the two
weights; ``SlotOrderMatcher`` pairs ground-truth slot ``j`` with predicted
slot ``j``.

One matching per step: ``LFPModule`` matches each step's output once and
hands the pairing explicitly to the loss (``LFPLoss(output, batch, match)``)
and to the metrics (``update(output, batch, match=...)``). With a
``HungarianMatcher`` in the loss both get the same ``LaneMatch``, whatever its
cost weights; with ``SlotOrderMatcher`` the loss trains by slot order and the
metrics get ``match_lanes`` at the default costs, so models trained either way
are scored alike. A metric updated without a ``match`` calls ``match_lanes``
at the default costs itself.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment
from torch import Tensor

from lfp_lightning.core.structures import DrivingLabels, LaneMatch, LFPOutput
from lfp_lightning.model.recording import RecordsInitArgs

__all__ = [
    "HungarianMatcher",
    "LaneMatch",
    "LaneMatcher",
    "SlotOrderMatcher",
    "lane_cost",
    "match_lanes",
    "match_output",
]

# (pred_points [B,N_d,2,P,3], gt_points [B,M,2,P,3], gt_valid [B,M] bool, pred_exist [B,N_d]) -> LaneMatch
LaneMatcher = Callable[[Tensor, Tensor, Tensor, Tensor], LaneMatch]


def lane_cost(
    pred_points: Tensor,
    gt_points: Tensor,
    pred_exist: Tensor | None = None,
    point_weight: float = 1.0,
    exist_weight: float = 1.0,
) -> Tensor:
    """Pairing cost ``[N, M]`` between ``pred_points [N,2,P,3]`` and ``gt_points [M,2,P,3]``."""
    if pred_points.shape[1:] != gt_points.shape[1:]:
        raise ValueError(
            f"lane_cost: predicted lanes {list(pred_points.shape)} and ground truth {list(gt_points.shape)} "
            "must share [2, P, 3]"
        )
    pred = pred_points.flatten(1).float()
    gt = gt_points.flatten(1).float()
    cost = point_weight * torch.cdist(pred, gt, p=1) / pred.shape[1]
    if pred_exist is not None:
        cost = cost - exist_weight * pred_exist.float().sigmoid()[:, None]
    return cost


@torch.no_grad()
def match_lanes(
    pred_points: Tensor,
    gt_points: Tensor,
    gt_valid: Tensor,
    pred_exist: Tensor | None = None,
    point_weight: float = 1.0,
    exist_weight: float = 1.0,
) -> LaneMatch:
    """Match each valid ground-truth lane to one prediction, per sample.

    Args:
        pred_points: ``[B, N_d, 2, P, 3]`` predicted edge points (metres).
        gt_points: ``[B, M, 2, P, 3]`` ground-truth edge points (metres).
        gt_valid: ``[B, M]`` bool, real ground-truth lanes.
        pred_exist: optional ``[B, N_d]`` existence logits.

    Returns:
        ``LaneMatch`` with ``min(N_d, #valid)`` pairs per sample, ordered by
        sample then ground-truth slot. The result does not depend on the order
        of the predicted or ground-truth slots (up to the same permutation).
    """
    if gt_valid.dtype != torch.bool or gt_valid.shape != gt_points.shape[:2]:
        raise ValueError(
            f"match_lanes: gt_valid must be bool of shape {list(gt_points.shape[:2])}, "
            f"got {gt_valid.dtype} {list(gt_valid.shape)}"
        )
    if pred_points.shape[0] != gt_points.shape[0]:
        raise ValueError(f"match_lanes: batch sizes differ (pred {pred_points.shape[0]}, gt {gt_points.shape[0]})")
    batches, preds, gts = [], [], []
    for b in range(gt_points.shape[0]):
        gt_slots = torch.nonzero(gt_valid[b], as_tuple=False).flatten()
        if gt_slots.numel() == 0:
            continue
        exist = None if pred_exist is None else pred_exist[b]
        cost = lane_cost(pred_points[b], gt_points[b, gt_slots], exist, point_weight, exist_weight)
        rows, cols = linear_sum_assignment(cost.detach().cpu().numpy().astype(np.float64))
        order = np.argsort(cols, kind="stable")
        rows, cols = rows[order], cols[order]
        batches.append(torch.full((len(rows),), b, dtype=torch.long))
        preds.append(torch.as_tensor(rows, dtype=torch.long))
        gts.append(gt_slots.cpu()[torch.as_tensor(cols, dtype=torch.long)])
    device = pred_points.device
    if not batches:
        empty = torch.zeros(0, dtype=torch.long, device=device)
        return LaneMatch(empty, empty, empty)
    return LaneMatch(torch.cat(batches).to(device), torch.cat(preds).to(device), torch.cat(gts).to(device))


class HungarianMatcher(RecordsInitArgs):
    """``match_lanes`` with fixed cost weights: the set matching of DETR and of the paper (``LFPLoss``'s default)."""

    def __init__(self, point_weight: float = 1.0, exist_weight: float = 1.0) -> None:
        self.point_weight, self.exist_weight = float(point_weight), float(exist_weight)

    def __call__(self, pred_points: Tensor, gt_points: Tensor, gt_valid: Tensor, pred_exist: Tensor) -> LaneMatch:
        return match_lanes(pred_points, gt_points, gt_valid, pred_exist, self.point_weight, self.exist_weight)


class SlotOrderMatcher(RecordsInitArgs):
    """Ground-truth slot ``j`` trains predicted slot ``j`` (no search): each prediction slot keeps one role.

    SimTown's labels are ordered nearest lane first, so slot 0 learns the
    ego's own lane, slot 1 the next nearest, and so on — a fixed assignment,
    as anchor- or slot-based detectors use against the slow convergence of
    set matching (hypothesis tested in ``docs/training_cpu.md``). Valid GT
    slots beyond the prediction's ``N_d`` are not trained.
    """

    def __call__(self, pred_points: Tensor, gt_points: Tensor, gt_valid: Tensor, pred_exist: Tensor) -> LaneMatch:
        n_pred = pred_points.shape[1]
        if gt_valid.dtype != torch.bool or gt_valid.shape != gt_points.shape[:2]:
            raise ValueError(
                f"SlotOrderMatcher: gt_valid must be bool of shape {list(gt_points.shape[:2])}, "
                f"got {gt_valid.dtype} {list(gt_valid.shape)}"
            )
        valid = gt_valid[:, :n_pred]
        batch, slot = torch.nonzero(valid, as_tuple=True)
        return LaneMatch(batch, slot, slot.clone())


def match_output(output: LFPOutput, labels: DrivingLabels, matcher: LaneMatcher | None = None) -> LaneMatch:
    """Pair ``output.lanes`` with ``labels.lanes`` by ``matcher`` (``match_lanes`` at the default costs if None)."""
    pred, gt = output.lanes, labels.lanes
    if matcher is None:
        return match_lanes(pred.points, gt.points, gt.valid, pred.exist)
    return matcher(pred.points, gt.points, gt.valid, pred.exist)
