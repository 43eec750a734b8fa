"""Speed and traffic-signal metrics (paper Sec. III-E: speed and signal queries)."""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor
from torchmetrics import Metric

from lfp_lightning.core.structures import LFPBatch, LFPOutput, Signal
from lfp_lightning.metrics._inputs import labels_for

__all__ = ["SignalAccuracy", "SignalRecall", "SpeedError"]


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


class SignalRecall(Metric):
    """Per signal state (``Signal``), the share of its labelled frames predicted as that state (argmax):
    ``{"signal_recall_none": ..., "signal_recall_green": ..., "signal_recall_yellow": ..., "signal_recall_red": ...}``,
    NaN for a state with no labelled frame."""

    higher_is_better = True
    is_differentiable = False
    full_state_update = False

    recall_hits: Tensor
    recall_frames: Tensor

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        zeros = torch.zeros(len(Signal), dtype=torch.float64)
        self.add_state("recall_hits", default=zeros.clone(), dist_reduce_fx="sum")
        self.add_state("recall_frames", default=zeros.clone(), dist_reduce_fx="sum")

    def update(self, output: LFPOutput, batch: LFPBatch) -> None:
        labels = labels_for(output, batch, "SignalRecall").signal
        hit = (output.signal.argmax(dim=1) == labels).double()
        self.recall_frames += torch.bincount(labels, minlength=len(Signal)).double()
        self.recall_hits += torch.zeros_like(self.recall_hits).index_add_(0, labels, hit)

    def compute(self) -> dict[str, Tensor]:
        recall = self.recall_hits / self.recall_frames  # 0 / 0 -> NaN: no frame of that state
        return {f"signal_recall_{state.name.lower()}": recall[state] for state in Signal}
