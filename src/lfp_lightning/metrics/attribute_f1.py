"""Binary F1 of the double-edge attributes and of lane existence (docs/metrics.md).

Predicted booleans are logits > 0. Lanes are paired as in ``LanePointL1``
(the ``match`` passed to ``update``, else ``match_lanes`` at the default
costs), and a pair counts only when the predicted lane exists (``exist`` > 0).

* ``f1_intersection`` / ``f1_direction``: one decision per matched lane.
* ``f1_occupancy`` / ``f1_plan``: one decision per point (both edges) of
  every matched lane.
* ``f1_existence``: a true positive is an existing prediction paired with a
  valid GT lane; false positives are the other existing predictions; false
  negatives the valid GT lanes without an existing partner.

``F1 = 2 TP / (2 TP + FP + FN)``, NaN when there is nothing to score
(TP + FP + FN = 0), so an empty split does not read as perfect or as zero.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor
from torchmetrics import Metric

from lfp_lightning.core.structures import LaneMatch, LFPBatch, LFPOutput
from lfp_lightning.metrics._inputs import labels_for
from lfp_lightning.training.matching import match_output

__all__ = ["AttributeF1"]

ATTRIBUTES = ("intersection", "direction", "occupancy", "plan", "existence")


class AttributeF1(Metric):
    """``compute()`` → ``{"f1_intersection", "f1_direction", "f1_occupancy", "f1_plan", "f1_existence"}``."""

    higher_is_better = True
    is_differentiable = False
    full_state_update = False

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        for name in ATTRIBUTES:
            for kind in ("tp", "fp", "fn"):
                self.add_state(f"{kind}_{name}", default=torch.tensor(0.0, dtype=torch.float64), dist_reduce_fx="sum")

    def _add(self, name: str, pred: Tensor, gt: Tensor) -> None:
        pred, gt = pred.flatten(), gt.flatten()
        self._accumulate(name, (pred & gt).sum(), (pred & ~gt).sum(), (~pred & gt).sum())

    def _accumulate(self, name: str, tp: Tensor, fp: Tensor, fn: Tensor) -> None:
        setattr(self, f"tp_{name}", getattr(self, f"tp_{name}") + tp)
        setattr(self, f"fp_{name}", getattr(self, f"fp_{name}") + fp)
        setattr(self, f"fn_{name}", getattr(self, f"fn_{name}") + fn)

    def update(self, output: LFPOutput, batch: LFPBatch, match: LaneMatch | None = None) -> None:
        """Add a batch; ``match`` pairs its lanes (``match_lanes`` at the default costs when None)."""
        labels = labels_for(output, batch, "AttributeF1")
        pred, gt = output.lanes, labels.lanes
        if match is None:
            match = match_output(output, labels)
        exists = pred.exist > 0
        keep = exists[match.batch, match.pred]
        b, p, g = match.batch[keep], match.pred[keep], match.gt[keep]
        self._add("intersection", pred.intersection[b, p] > 0, gt.intersection[b, g])
        self._add("direction", pred.direction[b, p] > 0, gt.direction[b, g])
        self._add("occupancy", pred.occ[b, p] > 0, gt.occ[b, g])
        self._add("plan", pred.plan[b, p] > 0, gt.plan[b, g])
        tp = keep.sum()
        self._accumulate("existence", tp, exists.sum() - tp, gt.valid.sum() - tp)

    def compute(self) -> dict[str, Tensor]:
        result = {}
        for name in ATTRIBUTES:
            tp, fp, fn = (getattr(self, f"{kind}_{name}") for kind in ("tp", "fp", "fn"))
            denominator = 2 * tp + fp + fn
            result[f"f1_{name}"] = 2 * tp / denominator if denominator > 0 else torch.full_like(tp, float("nan"))
        return result
