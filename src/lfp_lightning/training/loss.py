"""The LFP training loss (paper Sec. III-F).

``total = γ L_roi + δ L_int + ε L_dir + ε' L_occ + ζ L_plan + η L_edg + θ L_spd + ι L_sig
+ w_exist L_exist + w_W L_W`` with the paper's weights ``3:2:1:3:4:5:1:0.1``.

Ground-truth lanes are paired with predicted slots by the injected
``matcher``: ``HungarianMatcher`` (the default, ``match_lanes`` weighted by
``match_point_weight``/``match_exist_weight``) or ``SlotOrderMatcher`` (GT
slot ``j`` trains predicted slot ``j``). ``LFPModule`` matches once per step
and passes the pairing in (``forward(output, batch, match)``); with the
Hungarian matcher the metrics score that very pairing
(``lfp_lightning.training.matching``). Called without ``match`` the loss runs its
matcher itself. The paper's ``N_gt`` is the number of matched pairs in the
batch, and every lane term is a sum over those pairs divided by ``N_gt``
(DETR style, so the loss does not grow with the batch size):

* ``L_roi`` and ``L_edg``: L1 (Manhattan) distance between the coarse prior
  ``R_lane`` (resp. the predicted points) and the ground-truth edge points,
  summed over both edges' points and x/y/z as in the paper's ``L_roi``
  equation (``point_reduction="sum"``) or averaged over them (``"mean"``).
* ``L_int``, ``L_dir`` (per lane) and ``L_occ`` (per point):
  ``torchvision.ops.sigmoid_focal_loss``.
* ``L_plan`` (per point): ``(ρ (1 − e^{−CE}))^γ_plan · CE · w``, with ``CE``
  the binary cross-entropy and ``w`` the injected ``plan_weight`` of each
  station: the paper's ``TargetDistanceWeight``, ``1 / D_p2t`` with ``D_p2t``
  the BEV distance (m) from the ground-truth edge point to the target point,
  clamped below at 1 m — the stations nearest the ego weigh least — or
  ``EgoDistanceWeight``, 1 within ``near_m`` of the ego and ``near_m / D_ego``
  beyond, so the stations the controller follows first weigh most.
* ``L_occ`` uses its own focal ``occupancy_alpha`` (the positive class's
  weight; default ``focal_alpha``): about 5 % of SimTown's lane stations are
  occupied, and at the paper's 0.25 a network learns never to predict one.
* ``L_exist``: focal loss on every predicted slot (1 for matched slots).
* ``L_W``: binary cross-entropy between ``W_lane`` and the detached target
  ``exp(−mean|R_lane − gt| / τ)`` of each matched lane (docs/model.md).
* ``L_spd``: SmoothL1 to the expert's speed (m/s); ``L_sig``: cross-entropy
  over the four signal classes, optionally weighted per class
  (``signal_class_weights``, e.g. inverse frequencies: yellow is rare), both
  averaged over the batch.

``L_roi`` and ``L_W`` are zero for samples whose prior is not learned
(``output.lane_prior_learned`` False, ablation A).

Under ``torch.distributed`` (DDP) the counts that divide the lane terms
(``N_gt``, and the learned pairs of ``L_W``) are summed over the processes
and divided by their number (``sync_dist``, DETR's ``num_boxes``): DDP
averages the processes' gradients, so ``N`` processes with batches of ``b``
then get the gradient of one process with the batch of ``N*b``, and the mean
of the processes' losses is that batch's loss. Every process must then call
the loss equally often (Lightning's steps do); ``sync_dist=False`` divides
by each process's own counts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Literal

import torch
import torch.distributed as dist
import torch.nn.functional as F
from torch import Tensor, nn
from torchvision.ops import sigmoid_focal_loss

from lfp_lightning.core.structures import DrivingLabels, LFPBatch, LFPOutput
from lfp_lightning.model.recording import RecordsInitArgs
from lfp_lightning.training.loss_weights import PAPER_LOSS_WEIGHTS
from lfp_lightning.training.matching import HungarianMatcher, LaneMatch, SlotOrderMatcher, match_output

__all__ = [
    "PAPER_LOSS_WEIGHTS",
    "EgoDistanceWeight",
    "LFPLoss",
    "LFPLossTerms",
    "TargetDistanceWeight",
    "gradient_shares",
]


class TargetDistanceWeight(RecordsInitArgs, nn.Module):
    """The paper's plan weight: ``1 / max(D_p2t, min_distance_m)`` per station (``D_p2t`` in metres, BEV)."""

    def __init__(self, min_distance_m: float = 1.0) -> None:
        super().__init__()
        if min_distance_m <= 0:
            raise ValueError(f"TargetDistanceWeight: min_distance_m must be > 0, got {min_distance_m}")
        self.min_distance_m = min_distance_m

    def forward(self, gt_points: Tensor, target_point: Tensor) -> Tensor:
        """``gt_points [K, 2, P, 3]`` m, ``target_point [K, 2]`` m -> ``[K, 2, P]`` weights."""
        distance = (gt_points[..., :2] - target_point[:, None, None, :]).norm(dim=-1)
        return 1.0 / distance.clamp(min=self.min_distance_m)


class EgoDistanceWeight(RecordsInitArgs, nn.Module):
    """Near stations first: ``near_m / max(D_ego, near_m)`` per station (1 within ``near_m`` metres of the ego)."""

    def __init__(self, near_m: float = 10.0) -> None:
        super().__init__()
        if near_m <= 0:
            raise ValueError(f"EgoDistanceWeight: near_m must be > 0, got {near_m}")
        self.near_m = near_m

    def forward(self, gt_points: Tensor, target_point: Tensor) -> Tensor:
        """``gt_points [K, 2, P, 3]`` m (ego frame), ``target_point [K, 2]`` (unused) -> ``[K, 2, P]`` weights."""
        del target_point
        return self.near_m / gt_points[..., :2].norm(dim=-1).clamp(min=self.near_m)


@dataclass
class LFPLossTerms:
    """Every loss term (unweighted, scalars) and the weighted ``total``."""

    total: Tensor
    roi: Tensor
    intersection: Tensor
    direction: Tensor
    occupancy: Tensor
    plan: Tensor
    edge: Tensor
    speed: Tensor
    signal: Tensor
    exist: Tensor
    lane_weight: Tensor
    num_matched: int

    def as_dict(self) -> dict[str, Tensor]:
        """``{"total": ..., "roi": ...}`` (tensors only)."""
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name != "num_matched"}


class LFPLoss(RecordsInitArgs, nn.Module):
    """Weighted LFP loss; ``forward(output, batch, match=None) -> LFPLossTerms`` (``batch.labels`` required)."""

    def __init__(
        self,
        gamma: float = PAPER_LOSS_WEIGHTS["gamma"],
        delta: float = PAPER_LOSS_WEIGHTS["delta"],
        epsilon: float = PAPER_LOSS_WEIGHTS["epsilon"],
        varepsilon: float = PAPER_LOSS_WEIGHTS["varepsilon"],
        zeta: float = PAPER_LOSS_WEIGHTS["zeta"],
        eta: float = PAPER_LOSS_WEIGHTS["eta"],
        theta: float = PAPER_LOSS_WEIGHTS["theta"],
        iota: float = PAPER_LOSS_WEIGHTS["iota"],
        rho: float = 0.25,
        plan_gamma: float = 2.0,
        focal_alpha: float = 0.25,
        focal_gamma: float = 2.0,
        exist_weight: float = 1.0,
        lane_weight_weight: float = 1.0,
        lane_weight_tau: float = 1.0,
        min_target_distance: float = 1.0,
        point_reduction: Literal["sum", "mean"] = "sum",
        match_point_weight: float = 1.0,
        match_exist_weight: float = 1.0,
        matcher: HungarianMatcher | SlotOrderMatcher | None = None,
        sync_dist: bool = True,
        plan_weight: TargetDistanceWeight | EgoDistanceWeight | None = None,
        occupancy_alpha: float | None = None,
        signal_class_weights: tuple[float, float, float, float] | None = None,
    ) -> None:
        super().__init__()
        if point_reduction not in ("sum", "mean"):
            raise ValueError(f"point_reduction: expected 'sum' or 'mean', got {point_reduction!r}")
        if lane_weight_tau <= 0 or min_target_distance <= 0:
            raise ValueError(
                f"lane_weight_tau and min_target_distance must be > 0, got {lane_weight_tau}, {min_target_distance}"
            )
        self.weights = {
            "roi": gamma,
            "intersection": delta,
            "direction": epsilon,
            "occupancy": varepsilon,
            "plan": zeta,
            "edge": eta,
            "speed": theta,
            "signal": iota,
            "exist": exist_weight,
            "lane_weight": lane_weight_weight,
        }
        self.rho, self.plan_gamma = rho, plan_gamma
        self.focal_alpha, self.focal_gamma = focal_alpha, focal_gamma
        self.lane_weight_tau, self.min_target_distance = lane_weight_tau, min_target_distance
        self.point_reduction = point_reduction
        self.match_point_weight, self.match_exist_weight = match_point_weight, match_exist_weight
        self.matcher = matcher if matcher is not None else HungarianMatcher(match_point_weight, match_exist_weight)
        self.sync_dist = sync_dist
        self.plan_weight = plan_weight if plan_weight is not None else TargetDistanceWeight(min_target_distance)
        self.occupancy_alpha = focal_alpha if occupancy_alpha is None else occupancy_alpha
        if not 0.0 <= self.occupancy_alpha <= 1.0:
            raise ValueError(f"occupancy_alpha: expected a weight in [0, 1], got {occupancy_alpha}")
        if signal_class_weights is not None:
            values = [float(v) for v in signal_class_weights]
            if len(values) != 4 or min(values) < 0 or not all(math.isfinite(v) for v in values):
                raise ValueError(f"signal_class_weights: expected four finite weights >= 0, got {signal_class_weights}")
            self.register_buffer("signal_class_weights", torch.tensor(values), persistent=False)
        else:
            self.signal_class_weights = None

    def _normalisers(self, counts: tuple[int, ...], device: torch.device) -> list[float]:
        """``max(n, 1)`` of each count ``n``; in a distributed run (``sync_dist``) ``n`` summed over the processes
        and the result divided by their number (the module docstring says why)."""
        if not (self.sync_dist and dist.is_available() and dist.is_initialized()) or dist.get_world_size() == 1:
            return [float(max(n, 1)) for n in counts]
        world = dist.get_world_size()
        totals = torch.tensor(counts, dtype=torch.float64, device=device)
        dist.all_reduce(totals)
        return [max(float(n), 1.0) / world for n in totals.tolist()]

    def match(self, output: LFPOutput, batch: LFPBatch) -> LaneMatch:
        """The pairing this loss trains with: its ``matcher`` on ``output`` and ``batch.labels`` (no gradient)."""
        return match_output(output, _labels(batch), self.matcher)

    def _point_l1(self, pred: Tensor, gt: Tensor) -> Tensor:
        """``[K, 2, P, 3]`` pairs -> ``[K]`` L1 per lane (sum or mean over points and x/y/z)."""
        diff = (pred - gt).abs().flatten(1)
        return diff.sum(1) if self.point_reduction == "sum" else diff.mean(1)

    def _focal(self, logits: Tensor, targets: Tensor, alpha: float | None = None) -> Tensor:
        alpha = self.focal_alpha if alpha is None else alpha
        return sigmoid_focal_loss(
            logits, targets.to(logits.dtype), alpha=alpha, gamma=self.focal_gamma, reduction="sum"
        )

    def plan_loss(self, logits: Tensor, targets: Tensor, gt_points: Tensor, target_point: Tensor) -> Tensor:
        """``L_plan`` summed over ``logits [K, 2, P]``; ``gt_points [K, 2, P, 3]``, ``target_point [K, 2]``."""
        ce = F.binary_cross_entropy_with_logits(logits, targets.to(logits.dtype), reduction="none")
        modulation = (self.rho * (1 - torch.exp(-ce))) ** self.plan_gamma
        return (modulation * ce * self.plan_weight(gt_points, target_point)).sum()

    def forward(self, output: LFPOutput, batch: LFPBatch, match: LaneMatch | None = None) -> LFPLossTerms:
        """All terms for ``output`` against ``batch.labels``, with ``match`` as the pairing (``self.match`` if None)."""
        labels = _labels(batch)
        gt = labels.lanes
        pred = output.lanes
        b, n_d, _, p, _ = pred.points.shape
        if match is None:
            match = self.match(output, batch)
        k = match.num_matched
        mb, mp, mg = match.batch, match.pred, match.gt
        learned = output.lane_prior_learned
        learned_pairs = torch.ones(k, dtype=torch.bool, device=pred.points.device) if learned is None else learned[mb]
        norm, learned_norm = self._normalisers((k, int(learned_pairs.sum())), pred.points.device)
        gt_points = gt.points[mb, mg].to(pred.points.dtype)
        zero = pred.points.sum() * 0.0

        edge = self._point_l1(pred.points[mb, mp], gt_points).sum() / norm
        intersection = self._focal(pred.intersection[mb, mp], gt.intersection[mb, mg]) / norm
        direction = self._focal(pred.direction[mb, mp], gt.direction[mb, mg]) / norm
        occupancy = self._focal(pred.occ[mb, mp], gt.occ[mb, mg], self.occupancy_alpha) / norm
        target_point = batch.sensors.target_point[mb].to(pred.plan.dtype)
        plan = self.plan_loss(pred.plan[mb, mp], gt.plan[mb, mg], gt_points, target_point) / norm
        exist_target = torch.zeros_like(pred.exist)
        exist_target[mb, mp] = 1.0
        exist = self._focal(pred.exist, exist_target) / norm

        prior = output.lane_prior.view(b, n_d, 2, p, 3)[mb, mp]
        roi_per_lane = self._point_l1(prior, gt_points)
        roi = (roi_per_lane * learned_pairs).sum() / norm
        with torch.no_grad():
            accuracy = torch.exp(-(prior - gt_points).abs().flatten(1).mean(1) / self.lane_weight_tau)
        weight_pred = output.lane_weight[mb, mp]
        if bool(learned_pairs.any()):
            w = weight_pred.float().clamp(1e-6, 1 - 1e-6)  # written out: F.binary_cross_entropy refuses autocast
            bce = -(accuracy * w.log() + (1 - accuracy) * (1 - w).log())
            lane_weight = (bce * learned_pairs).sum() / learned_norm
        else:
            lane_weight = zero + output.lane_weight.sum() * 0.0
        if k == 0:
            roi = roi + output.lane_prior.sum() * 0.0

        speed = F.smooth_l1_loss(output.speed, labels.target_speed.to(output.speed.dtype))
        signal = F.cross_entropy(output.signal, labels.signal, weight=self.signal_class_weights)
        terms = {
            "roi": roi,
            "intersection": intersection,
            "direction": direction,
            "occupancy": occupancy,
            "plan": plan,
            "edge": edge,
            "speed": speed,
            "signal": signal,
            "exist": exist,
            "lane_weight": lane_weight,
        }
        total = sum(self.weights[name] * value for name, value in terms.items())
        return LFPLossTerms(total=total + zero, num_matched=k, **terms)  # type: ignore[arg-type]


def _labels(batch: LFPBatch) -> DrivingLabels:
    if batch.labels is None:
        raise ValueError("LFPLoss: batch.labels is None; the loss needs a labelled LFPBatch")
    return batch.labels


def gradient_shares(
    loss: LFPLoss, terms: LFPLossTerms, parameters: list[nn.Parameter]
) -> dict[str, tuple[float, float]]:
    """Each weighted term's gradient on ``parameters``: ``{term: (L2 norm, share of the terms' summed norms)}``.

    The graph of ``terms`` is kept (``retain_graph``), so the caller may still backpropagate ``terms.total``.
    A term that does not reach ``parameters`` has norm 0.
    """
    norms: dict[str, float] = {}
    for name, weight in loss.weights.items():
        value = weight * getattr(terms, name)
        if not value.requires_grad:
            norms[name] = 0.0
            continue
        grads = torch.autograd.grad(value, parameters, retain_graph=True, allow_unused=True)
        squares = [(g.float() ** 2).sum() for g in grads if g is not None]
        norms[name] = float(torch.stack(squares).sum().sqrt()) if squares else 0.0  # none: the term misses them
    total = sum(norms.values()) or 1.0
    return {name: (norm, norm / total) for name, norm in norms.items()}
