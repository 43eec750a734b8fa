"""``PlanLateralError``: how far the interpreted path lies from the expert's, at fixed distances ahead.

What the controller follows is the path the ``DoubleEdgeInterpreter`` builds
from the predicted double-edge. For each labelled frame both the predicted
and the ground-truth double-edge are interpreted (GT: ``valid`` lanes and GT
plan flags, towards the frame's target point). At each distance ``d`` of
``distances`` (metres along the GT path, counted from the ego's projection
onto it) the GT path's point is taken, and its horizontal distance to the
predicted path polyline is the lateral error at ``d``. A frame counts at
``d`` only when its GT path reaches that far. A frame whose predicted path is
empty is scored against the ego's heading line (x axis), what a controller
with no plan holds, and counted in ``plan_missing``.

``compute()`` → ``plan_lat_{d}m`` (mean metres, NaN when no frame reached
``d``) for each distance, and ``plan_missing`` (share of frames with a GT
path whose predicted path is empty). Distances are horizontal, ego frame.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch import Tensor
from torchmetrics import Metric

from lfp_lightning.core.polyline import cumulative_length, point_at_arc_length, project_to_polyline
from lfp_lightning.core.structures import LFPBatch, LFPOutput
from lfp_lightning.metrics._inputs import interpreted_paths, labels_for
from lfp_lightning.planning.interpreter import DoubleEdgeInterpreter

__all__ = ["PlanLateralError"]


class PlanLateralError(Metric):
    """Mean lateral error (m) of the predicted path at ``distances`` metres ahead along the expert's path.

    Args:
        distances: metres ahead along the GT path (each > 0).
        interpreter: builds both paths (default ``DoubleEdgeInterpreter()``, as the agent drives with).
    """

    higher_is_better = False
    is_differentiable = False
    full_state_update = False

    error_sum: Tensor
    counts: Tensor
    frames: Tensor
    missing: Tensor

    def __init__(
        self,
        distances: Sequence[float] = (5.0, 10.0, 20.0),
        interpreter: DoubleEdgeInterpreter | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(**kwargs)
        values = [float(d) for d in distances]
        if not values or any(not np.isfinite(d) or d <= 0 for d in values):
            raise ValueError(f"PlanLateralError: distances must be finite numbers > 0 m, got {list(distances)}")
        self.distances = values
        self.interpreter = interpreter or DoubleEdgeInterpreter()
        n = len(values)
        self.add_state("error_sum", default=torch.zeros(n, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("counts", default=torch.zeros(n, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("frames", default=torch.tensor(0.0, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("missing", default=torch.tensor(0.0, dtype=torch.float64), dist_reduce_fx="sum")

    def update(self, output: LFPOutput, batch: LFPBatch) -> None:
        labels = labels_for(output, batch, "PlanLateralError")
        errors = np.zeros(len(self.distances))
        counts = np.zeros(len(self.distances))
        for _, gt_path, pred_path in interpreted_paths(self.interpreter, output, labels, batch):
            self.frames += 1
            errors_b, reached = self.frame_errors(pred_path.double().numpy(), gt_path.double().numpy())
            if pred_path.shape[0] == 0:
                self.missing += 1
            errors += np.where(reached, errors_b, 0.0)
            counts += reached
        self.error_sum += torch.as_tensor(errors, dtype=torch.float64, device=self.error_sum.device)
        self.counts += torch.as_tensor(counts, dtype=torch.float64, device=self.counts.device)

    def frame_errors(self, pred_path: np.ndarray, gt_path: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(errors [D] m, reached [D] bool)`` of one frame; paths ``[K, 3]`` ego frame, GT non-empty."""
        _, (ego_arc,) = project_to_polyline(np.zeros((1, 2)), gt_path)
        length = float(cumulative_length(gt_path)[-1])
        if pred_path.shape[0] == 0:
            pred_path = np.array([[0.0, 0.0, 0.0], [max(self.distances) + length, 0.0, 0.0]])
        errors, reached = np.zeros(len(self.distances)), np.zeros(len(self.distances), bool)
        for k, d in enumerate(self.distances):
            if ego_arc + d > length + 1e-6:
                continue
            point = point_at_arc_length(gt_path, ego_arc + d)
            errors[k] = float(project_to_polyline(point[None], pred_path)[0][0])
            reached[k] = True
        return errors, reached

    def compute(self) -> dict[str, Tensor]:
        nan = torch.tensor(float("nan"), dtype=torch.float64, device=self.counts.device)
        values = {
            f"plan_lat_{d:g}m": (self.error_sum[k] / self.counts[k] if self.counts[k] > 0 else nan)
            for k, d in enumerate(self.distances)
        }
        values["plan_missing"] = self.missing / self.frames if self.frames > 0 else nan
        return values
