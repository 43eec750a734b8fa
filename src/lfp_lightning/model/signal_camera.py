"""``SignalCameraHead``: traffic-signal logits from the rig's narrow signal camera (``data.rig.signal_camera``).

At the training resolution of the view cameras (4 × 64×128, HFOV 100°) a far-side signal lamp is under a
pixel; in the signal camera (128×128, HFOV 26°) it is 2–3 px from the stop line to 10 m before it
(docs/simtown.md, traffic-light heads). This head reads that image alone, as TransFuser's light head reads the
full-resolution front camera and InterFuser its focus view: a ResNet-18 trunk to ``layer2`` (stride 8; the
stem's max-pool keeps a 2 px lamp's peak), a max-pool to a ``pool`` grid — where in the image a lit lamp is
matters (the ego lane's head is near the centre column) — and a two-layer MLP to the four ``Signal`` logits.

``forward(signal_image [B, 3, H_s, W_s] uint8) -> [B, 4]`` logits (none, green, yellow, red).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from lfp_lightning.core.structures import Signal
from lfp_lightning.model.image_branch import IMAGENET_MEAN, IMAGENET_STD, ResNetBackbone
from lfp_lightning.model.recording import RecordsInitArgs

__all__ = ["SignalCameraHead"]


class SignalCameraHead(RecordsInitArgs, nn.Module):
    """Signal classifier on the signal camera: ResNet trunk (``backbone_stages`` stages), grid max-pool, MLP."""

    mean: Tensor
    std: Tensor

    def __init__(
        self, backbone: str = "resnet18", backbone_stages: int = 2, pool: tuple[int, int] = (4, 4), hidden: int = 128
    ) -> None:
        super().__init__()
        if len(pool) != 2 or min(pool) < 1 or hidden < 1:
            raise ValueError(f"SignalCameraHead: pool must be two sizes >= 1 and hidden >= 1, got {pool}, {hidden}")
        self.trunk = ResNetBackbone(backbone, num_stages=backbone_stages)
        self.pool = nn.AdaptiveMaxPool2d(tuple(pool))
        self.classifier = nn.Sequential(
            nn.Flatten(),
            nn.Linear(self.trunk.out_channels * pool[0] * pool[1], hidden),
            nn.ReLU(inplace=True),
            nn.Linear(hidden, len(Signal)),
        )
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    def forward(self, signal_image: Tensor) -> Tensor:
        """``[B, 3, H_s, W_s]`` uint8 -> ``[B, 4]`` signal logits."""
        if signal_image.dim() != 4 or signal_image.shape[1] != 3 or signal_image.dtype != torch.uint8:
            raise ValueError(
                f"SignalCameraHead: expected a [B, 3, H, W] uint8 signal image, got {signal_image.dtype} "
                f"{list(signal_image.shape)}"
            )
        x = (signal_image.to(self.mean.dtype) / 255.0 - self.mean) / self.std
        return self.classifier(self.pool(self.trunk(x)).float())
