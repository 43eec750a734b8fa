"""Speed and traffic-signal metrics (paper Sec. III-E: speed and signal queries)."""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor
from torchmetrics import Metric

from lfp_lightning.metrics._inputs import labels_for
from lfp_lightning.structures import LFPBatch, LFPOutput

__all__ = ["SignalAccuracy", "SpeedError"]


class SpeedError(Metric):
    """Mean absolute error (m/s) of ``output.speed`` against the expert's ``labels.target_speed``; NaN if empty."""

    higher_is_better = False
    is_differentiable = False
    full_state_update = False

    abs_error_sum: Tensor
    speed_frames: Tensor

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.add_state("abs_error_sum", default=torch.tensor(0.0, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("speed_frames", default=torch.tensor(0.0, dtype=torch.float64), dist_reduce_fx="sum")

    def update(self, output: LFPOutput, batch: LFPBatch) -> None:
        labels = labels_for(output, batch, "SpeedError")
        self.abs_error_sum += (output.speed.double() - labels.target_speed.double()).abs().sum()
        self.speed_frames += output.batch_size

    def compute(self) -> Tensor:
        if self.speed_frames == 0:
            return torch.tensor(float("nan"), dtype=torch.float64)
        return self.abs_error_sum / self.speed_frames


class SignalAccuracy(Metric):
    """Share of frames whose argmax signal class (``Signal``) equals ``labels.signal``; NaN if empty."""

    higher_is_better = True
    is_differentiable = False
    full_state_update = False

    signal_correct: Tensor
    signal_frames: Tensor

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.add_state("signal_correct", default=torch.tensor(0.0, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("signal_frames", default=torch.tensor(0.0, dtype=torch.float64), dist_reduce_fx="sum")

    def update(self, output: LFPOutput, batch: LFPBatch) -> None:
        labels = labels_for(output, batch, "SignalAccuracy")
        if output.signal.dim() != 2 or output.signal.shape[0] != output.batch_size:
            raise ValueError(
                f"SignalAccuracy.update: output.signal must be [B, C] logits, got {list(output.signal.shape)}"
            )
        self.signal_correct += (output.signal.argmax(dim=1) == labels.signal).sum()
        self.signal_frames += output.batch_size

    def compute(self) -> Tensor:
        if self.signal_frames == 0:
            return torch.tensor(float("nan"), dtype=torch.float64)
        return self.signal_correct / self.signal_frames
