"""Driving-condition token of the image block: what the network is told besides the images.

The paper conditions the lane, speed and signal queries on the target
point and the ego speed (``TargetSpeedCondition``, the default). Feeding the
ego's own speed lets a behaviour-cloned policy copy it — the expert's next
speed is mostly its current one, and a standing expert usually has a car or a
red light ahead — so a model that stops once keeps predicting "stop" and
"occupied" (the inertia problem of Codevilla et al., ICCV 2019, "Exploring the
Limitations of Behavior Cloning for Autonomous Driving"). ``TargetPointCondition``
leaves the speed out: target speed, occupancy and signal must then come from
the sensors.

Both are ``nn.Linear`` layers (so their parameters keep the state-dict name
``condition_embedding.{weight,bias}`` inside ``ImageBranch``) mapping
``target_unit [B, 2]`` (the target point scaled to [-1, 1] over the BEV box)
and ``ego_speed [B]`` (m/s) to one token ``[B, E]``.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from lfp_lightning.model.recording import RecordsInitArgs

__all__ = ["SPEED_SCALE", "TargetPointCondition", "TargetSpeedCondition"]

SPEED_SCALE = 10.0  # m/s, normalises the ego speed fed to the condition token


class TargetSpeedCondition(RecordsInitArgs, nn.Linear):
    """Token from the target point and the ego speed (the paper's condition)."""

    def __init__(self, embed_dim: int, speed_scale: float = SPEED_SCALE) -> None:
        if speed_scale <= 0:
            raise ValueError(f"TargetSpeedCondition: speed_scale must be > 0 m/s, got {speed_scale}")
        super().__init__(3, embed_dim)
        self.speed_scale = speed_scale

    def forward(self, target_unit: Tensor, ego_speed: Tensor) -> Tensor:  # type: ignore[override]
        """``[B, 2]`` unit target, ``[B]`` m/s -> ``[B, E]``."""
        speed = ego_speed.to(target_unit.dtype)[:, None] / self.speed_scale
        return super().forward(torch.cat([target_unit, speed], dim=1).to(self.weight.dtype))


class TargetPointCondition(RecordsInitArgs, nn.Linear):
    """Token from the target point only; the ego speed is not an input of the network."""

    def __init__(self, embed_dim: int) -> None:
        super().__init__(2, embed_dim)

    def forward(self, target_unit: Tensor, ego_speed: Tensor) -> Tensor:  # type: ignore[override]
        """``[B, 2]`` unit target (``ego_speed`` is ignored) -> ``[B, E]``."""
        del ego_speed
        return super().forward(target_unit.to(self.weight.dtype))
