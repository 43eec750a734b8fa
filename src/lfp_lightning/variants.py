"""The paper's ablation variants (Table V) as sets of injected components.

=====  ==========================  ==================  ===========
id     lane prior (CLM)            fusion (CQF)        LiDAR (LFE)
=====  ==========================  ==================  ===========
A      ``RandomLanePrior``         ``LFPFusion``       ``LidarBranch``
B      ``CLMLanePrior``            ``EqualFusion``     ``LidarBranch``
C      ``CLMLanePrior``            ``CameraOnlyFusion`` none
D      ``CLMLanePrior``            ``LFPFusion``       ``LidarBranch``
=====  ==========================  ==================  ===========

``build("D", "tiny")`` returns an ``LFPNet``; the YAML files in
``configs/variants/`` express the same choices through ``class_path``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from lfp_lightning.model import (
    CameraOnlyFusion,
    CLMLanePrior,
    EqualFusion,
    ImageBranch,
    LFPFusion,
    LFPHeads,
    LFPNet,
    LidarBranch,
    RandomLanePrior,
    TargetPointCondition,
    TargetSpeedCondition,
)

__all__ = ["PRESETS", "VARIANTS", "ModelConfig", "build", "resolve_config"]

VARIANTS = ("A", "B", "C", "D")


@dataclass(frozen=True)
class ModelConfig:
    """Sizes of an LFP network (docs/model.md)."""

    backbone: str = "resnet18"
    backbone_weights: str | None = None
    backbone_stages: int = 4  # residual stages kept (4: stride 32; 3: stride 16)
    num_views: int = 4
    image_size: tuple[int, int] = (128, 256)  # H, W in pixels (what the data must provide)
    embed_dim: int = 64  # E
    num_lanes: int = 12  # N_d
    points_per_lane: int = 20  # N_p (both edges)
    num_layers: int = 1  # K
    num_heads: int = 4
    dropout: float = 0.0
    prior_pool_size: tuple[int, int] = (2, 4)  # CLM token-map pooling; the map (H/32, W/32) must divide by it
    pillar_channels: int = 64
    max_points_per_pillar: int = 32
    pillar_size: tuple[float, float, float] = (0.5, 0.5, 8.0)
    ego_speed_input: bool = True  # condition token of target point + ego speed (paper); False: target point only


PRESETS: dict[str, ModelConfig] = {
    "tiny": ModelConfig(),
    "paper": ModelConfig(
        backbone="resnet50",
        image_size=(256, 512),
        embed_dim=256,
        num_lanes=30,
        points_per_lane=20,
        num_layers=6,
        num_heads=8,
        dropout=0.1,
    ),
}


def resolve_config(config: ModelConfig | str | Mapping[str, Any]) -> ModelConfig:
    """A preset name (``"tiny"``, ``"paper"``), a mapping of ``ModelConfig`` fields, or a ``ModelConfig``."""
    if isinstance(config, ModelConfig):
        return config
    if isinstance(config, str):
        if config not in PRESETS:
            raise ValueError(f"config: expected one of {sorted(PRESETS)}, got {config!r}")
        return PRESETS[config]
    names = {f.name for f in dataclasses.fields(ModelConfig)}
    unknown = sorted(set(config) - names)
    if unknown:
        raise ValueError(f"config: unknown ModelConfig fields {unknown}; known: {sorted(names)}")
    return ModelConfig(**dict(config))


def _lane_prior(variant: str, c: ModelConfig, seed: int) -> RandomLanePrior | CLMLanePrior:
    if variant == "A":
        return RandomLanePrior(seed=seed)
    return CLMLanePrior(c.embed_dim, c.num_views, c.num_lanes, c.points_per_lane, pool_size=c.prior_pool_size)


def build(variant: str, config: ModelConfig | str | Mapping[str, Any] = "tiny", prior_seed: int = 0) -> LFPNet:
    """``LFPNet`` of ablation ``variant`` ("A", "B", "C" or "D") with the sizes of ``config``."""
    if variant not in VARIANTS:
        raise ValueError(f"variant: expected one of {list(VARIANTS)}, got {variant!r}")
    c = resolve_config(config)
    image = ImageBranch(
        backbone=c.backbone,
        backbone_weights=c.backbone_weights,
        backbone_stages=c.backbone_stages,
        num_views=c.num_views,
        embed_dim=c.embed_dim,
        num_lanes=c.num_lanes,
        points_per_lane=c.points_per_lane,
        num_layers=c.num_layers,
        num_heads=c.num_heads,
        dropout=c.dropout,
        lane_prior=_lane_prior(variant, c, prior_seed),
        condition=(TargetSpeedCondition if c.ego_speed_input else TargetPointCondition)(c.embed_dim),
    )
    lidar = None
    if variant != "C":
        lidar = LidarBranch(
            embed_dim=c.embed_dim,
            num_layers=c.num_layers,
            num_heads=c.num_heads,
            dropout=c.dropout,
            pillar_channels=c.pillar_channels,
            max_points_per_pillar=c.max_points_per_pillar,
            pillar_size=c.pillar_size,
        )
    fusion = {"A": LFPFusion, "B": EqualFusion, "C": CameraOnlyFusion, "D": LFPFusion}[variant]()
    heads = LFPHeads(c.embed_dim, c.num_lanes, c.points_per_lane)
    return LFPNet(image, lidar, fusion, heads)
