"""CLM: image-guided coarse lane prior generation (paper Sec. III-B, Fig. 2a).

Per view, a torchvision ResNet (``weights=None``; optionally a local weights
file) gives a stride-32 map (stride 16 with ``backbone_stages=3``), a 1x1 convolution brings it to ``E`` channels,
and a fixed 2-D sinusoidal encoding plus a learned view embedding is added
to its ``h*w`` tokens. A lane prior component (``CLMLanePrior`` by default,
``RandomLanePrior`` for ablation A) produces ``R_lane``/``W_lane``. The
tokens of all views, plus one token for the driving condition (an injected
``model.condition`` layer: target point and ego speed by default, or the target
point alone), go through a transformer image block of ``K`` encoder and ``K``
decoder layers whose queries are ``N_d*N_p`` lane-level queries (a learned
embedding plus an embedding of their ``R_lane`` point) and one speed and one
traffic-signal query. It is ``nn.Transformer``; with the opt-in CPU kernels on
(``lfp_lightning.accel``) inference runs ``transformer_inference`` with oneDNN linears instead.

Shapes: images ``[B, V, 3, H, W]`` uint8 in; lane features
``[B, N_d*N_p, E]`` (lane-major, then left-edge points, then right-edge
points), speed/signal features ``[B, E]`` out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import torch
import torchvision
from torch import Tensor, nn

from lfp_lightning import accel
from lfp_lightning.core.structures import SensorBatch
from lfp_lightning.model.condition import TargetSpeedCondition
from lfp_lightning.model.priors import BEV_MAX, BEV_MIN, CLMLanePrior, bev_bounds
from lfp_lightning.model.recording import RecordsInitArgs
from lfp_lightning.model.transformer_inference import inference_supported, transformer_inference

__all__ = ["ImageBranch", "ImageFeatures", "ResNetBackbone", "sinusoidal_encoding_2d"]

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def sinusoidal_encoding_2d(height: int, width: int, dim: int, device: torch.device | None = None) -> Tensor:
    """Fixed DETR-style 2-D sine/cosine encoding ``[dim, height, width]`` (half the channels per axis)."""
    if dim % 4:
        raise ValueError(f"sinusoidal_encoding_2d: dim must be a multiple of 4, got {dim}")
    quarter = dim // 4
    freq = torch.exp(torch.arange(quarter, device=device, dtype=torch.float32) * (-math.log(10000.0) / quarter))
    ys = torch.arange(height, device=device, dtype=torch.float32)[:, None] * freq  # [h, q]
    xs = torch.arange(width, device=device, dtype=torch.float32)[:, None] * freq  # [w, q]
    y_enc = torch.cat([ys.sin(), ys.cos()], dim=1).T[:, :, None].expand(-1, height, width)
    x_enc = torch.cat([xs.sin(), xs.cos()], dim=1).T[:, None, :].expand(-1, height, width)
    return torch.cat([y_enc, x_enc], dim=0)


class ResNetBackbone(nn.Module):
    """torchvision ResNet trunk, randomly initialised or from a local file.

    ``num_stages`` residual stages are kept after the stem: 4 (``layer1`` to
    ``layer4``, stride 32, the paper's) or 3 (to ``layer3``, stride 16: a
    quarter fewer FLOPs, three quarters fewer parameters for ResNet-18, and
    four times as many tokens per view — the CPU recipe's choice). Its convolutions are torchvision's
    (``lfp_lightning.accel.apply`` swaps them for oneDNN ones when the opt-in kernels are on).
    """

    def __init__(self, name: str = "resnet18", weights_path: str | None = None, num_stages: int = 4) -> None:
        super().__init__()
        if not name.startswith("resnet"):
            raise ValueError(f"backbone: expected a torchvision ResNet name (resnet18, resnet50...), got {name!r}")
        if num_stages not in (1, 2, 3, 4):
            raise ValueError(f"backbone_stages: expected 1 to 4 residual stages, got {num_stages}")
        net = torchvision.models.get_model(name, weights=None)
        if weights_path is not None:
            path = Path(weights_path)
            if not path.is_file():
                raise ValueError(f"backbone_weights: no file at {str(path)!r}")
            net.load_state_dict(torch.load(path, map_location="cpu", weights_only=True))
        stages = [net.layer1, net.layer2, net.layer3, net.layer4][:num_stages]
        last = stages[-1][-1]  # a BasicBlock (conv2 last) or a Bottleneck (conv3 last)
        self.out_channels = int(getattr(last, "conv3", last.conv2).out_channels)
        self.stride = 2 ** (num_stages + 1)
        stem = [net.conv1, net.bn1, net.relu, net.maxpool]
        self.trunk = nn.Sequential(*stem, *stages)

    def forward(self, images: Tensor) -> Tensor:
        """``[N, 3, H, W]`` normalised float -> ``[N, C, H/stride, W/stride]`` (channels-last strides).

        The trunk runs on channels-last tensors: the same arithmetic, and on a CPU about twice as fast in
        training (the stem's max-pool alone is ~20x faster) as measured in docs/training_cpu.md.
        """
        return self.trunk(images.contiguous(memory_format=torch.channels_last))


@dataclass
class ImageFeatures:
    """What the image branch hands on (see module docstring for shapes)."""

    lane_prior: Tensor  # [B, N_d, N_p, 3] metres
    lane_weight: Tensor  # [B, N_d] in (0, 1)
    lane_features: Tensor  # [B, N_d*N_p, E]  f_image (also q_image)
    speed_feature: Tensor  # [B, E]
    signal_feature: Tensor  # [B, E]
    prior_learned: bool


class ImageBranch(RecordsInitArgs, nn.Module):
    """CLM of the paper; ``forward(SensorBatch) -> ImageFeatures``. Reads images, target point, ego speed only.

    ``condition`` maps the target point (and, for the default ``TargetSpeedCondition``, the ego speed) to the
    condition token; ``TargetPointCondition`` keeps the ego speed out of the network.
    """

    bev_low: Tensor
    bev_high: Tensor
    mean: Tensor
    std: Tensor

    def __init__(
        self,
        backbone: str = "resnet18",
        backbone_weights: str | None = None,
        backbone_stages: int = 4,
        num_views: int = 4,
        embed_dim: int = 64,
        num_lanes: int = 12,
        points_per_lane: int = 20,
        num_layers: int = 1,
        num_heads: int = 4,
        ffn_dim: int | None = None,
        dropout: float = 0.0,
        lane_prior: nn.Module | None = None,
        condition: nn.Module | None = None,
        bev_min: tuple[float, float, float] = BEV_MIN,
        bev_max: tuple[float, float, float] = BEV_MAX,
    ) -> None:
        super().__init__()
        self.num_views, self.embed_dim = num_views, embed_dim
        self.bev_min, self.bev_max = tuple(float(v) for v in bev_min), tuple(float(v) for v in bev_max)
        self.num_lanes, self.points_per_lane = num_lanes, points_per_lane
        self.backbone = ResNetBackbone(backbone, backbone_weights, backbone_stages)
        self.project = nn.Conv2d(self.backbone.out_channels, embed_dim, kernel_size=1)
        self.view_embedding = nn.Parameter(torch.randn(num_views, embed_dim) * 0.02)
        if lane_prior is None:
            lane_prior = CLMLanePrior(
                embed_dim, num_views, num_lanes, points_per_lane, bev_min=bev_min, bev_max=bev_max
            )
        self.lane_prior = lane_prior
        num_queries = num_lanes * points_per_lane
        self.query_embedding = nn.Parameter(torch.randn(num_queries + 2, embed_dim) * 0.02)
        self.prior_embedding = nn.Linear(3, embed_dim)
        condition = condition if condition is not None else TargetSpeedCondition(embed_dim)
        if getattr(condition, "out_features", embed_dim) != embed_dim:
            raise ValueError(
                f"ImageBranch: the condition layer gives {condition.out_features} channels, embed_dim is {embed_dim}"
            )
        self.condition_embedding = condition
        low, high = bev_bounds(bev_min, bev_max)
        self.register_buffer("bev_low", low, persistent=False)
        self.register_buffer("bev_high", high, persistent=False)
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)
        self.transformer = nn.Transformer(
            d_model=embed_dim,
            nhead=num_heads,
            num_encoder_layers=num_layers,
            num_decoder_layers=num_layers,
            dim_feedforward=ffn_dim or 4 * embed_dim,
            dropout=dropout,
            batch_first=True,
        )

    def _unit_bev(self, points: Tensor) -> Tensor:
        """Metres -> [-1, 1] over the BEV range."""
        return 2 * (points - self.bev_low) / (self.bev_high - self.bev_low) - 1

    def token_maps(self, images: Tensor) -> Tensor:
        """``[B, V, 3, H, W]`` uint8 -> ``v_i`` maps ``[B, V, E, h, w]`` (features + position + view embedding)."""
        if images.dtype != torch.uint8 or images.dim() != 5 or images.shape[1] != self.num_views:
            raise ValueError(
                f"SensorBatch.images: expected uint8 [B,{self.num_views},3,H,W], "
                f"got {str(images.dtype).removeprefix('torch.')} {list(images.shape)}"
            )
        b, v = images.shape[:2]
        x = (images.flatten(0, 1).to(self.mean.dtype) / 255.0 - self.mean) / self.std
        z = self.project(self.backbone(x))  # [B*V, E, h, w]
        h, w = z.shape[-2:]
        z = z + sinusoidal_encoding_2d(h, w, self.embed_dim, z.device).to(z.dtype)
        z = z.view(b, v, self.embed_dim, h, w) + self.view_embedding[None, :, :, None, None]
        return z

    def forward(self, sensors: SensorBatch) -> ImageFeatures:
        maps = self.token_maps(sensors.images)
        b = maps.shape[0]
        prior, weight = self.lane_prior(maps, self.num_lanes, self.points_per_lane)
        tokens = maps.flatten(3).permute(0, 1, 3, 2).reshape(b, -1, self.embed_dim)  # [B, V*h*w, E]
        low, high = self.bev_low[:2], self.bev_high[:2]
        target = 2 * (sensors.target_point.to(low.dtype) - low) / (high - low) - 1
        cond = self.condition_embedding(target, sensors.ego_speed).to(tokens.dtype)  # [B, E]
        memory_in = torch.cat([tokens, cond[:, None]], dim=1)
        lane_pos = self.prior_embedding(self._unit_bev(prior).flatten(1, 2))  # [B, N_d*N_p, E]
        queries = self.query_embedding[None].expand(b, -1, -1) + cond[:, None]
        queries = torch.cat([queries[:, :-2] + lane_pos, queries[:, -2:]], dim=1)
        if accel.enabled() and not self.training and inference_supported(self.transformer):
            out = transformer_inference(self.transformer, memory_in, queries)  # with the opt-in oneDNN kernels
        else:
            out = self.transformer(memory_in, queries)
        return ImageFeatures(
            lane_prior=prior,
            lane_weight=weight,
            lane_features=out[:, :-2],
            speed_feature=out[:, -2],
            signal_feature=out[:, -1],
            prior_learned=bool(getattr(self.lane_prior, "learned", True)),
        )
