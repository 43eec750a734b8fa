"""``LFPNet``: the whole LFP network as a plain ``nn.Module`` (paper Sec. III, Fig. 2).

``forward(SensorBatch) -> LFPOutput``::

    image_branch (CLM)  -> R_lane, W_lane, f_image (= q_image), speed/signal tokens
    lidar_branch (LFE)  -> f_lane, q_lidar                       (skipped if None)
    fusion (CQF)        -> q_int = (1-α) q_image + α q_lidar ; f_lidar = LiDAR block(q_int, f_lane)
                           f_enh = β f_image + (1-β) f_lidar
    heads               -> double-edge logits, speed, signal

Each part is an injected component, so an ablation (paper Table V) is a
different set of objects: see ``lfp_lightning.variants``. With
``lidar_branch=None`` (variant C) the LiDAR tensor is never read.

``LFPOutput.aux`` keys: ``lane_prior_learned [B]`` bool, ``fusion_alpha``
and ``fusion_beta`` ``[B, N_d]``; with a LiDAR branch also ``lidar_empty
[B]`` bool, ``lidar_points_in_range [B]``, ``lidar_pillars [B]`` (non-empty
pillars), ``lidar_kept_pillars [B]`` (ROI points that found a pillar,
``N_d*N_p`` unless the sweep is empty), ``lidar_unique_pillars [B]``
(distinct kept pillars) and ``lidar_roi_distance [B, N_d, N_p]`` (m).
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from lfp_lightning.model.fusion import QueryFeatureFusion
from lfp_lightning.model.heads import LFPHeads
from lfp_lightning.model.image_branch import ImageBranch
from lfp_lightning.model.lidar_branch import LidarBranch
from lfp_lightning.model.recording import RecordsInitArgs
from lfp_lightning.structures import LFPOutput, SensorBatch

__all__ = ["LFPNet"]


def _check_shared_sizes(image_branch: ImageBranch, lidar_branch: LidarBranch | None, heads: LFPHeads) -> None:
    """One ``ValueError`` listing every size the parts must share and do not (E, N_d, N_p, the BEV box)."""
    parts: dict[str, Any] = {"image_branch": image_branch, "heads": heads}
    if lidar_branch is not None:
        parts["lidar_branch"] = lidar_branch
    values: dict[str, dict[str, Any]] = {
        "embed_dim": {n: getattr(p, "embed_dim", None) for n, p in parts.items()},
        "num_lanes": {"image_branch": image_branch.num_lanes, "heads": heads.num_lanes},
        "points_per_lane": {"image_branch": image_branch.points_per_lane, "heads": heads.points_per_lane},
    }
    if lidar_branch is not None:
        grid = lidar_branch.grid
        values["bev_range"] = {
            "image_branch": (tuple(image_branch.bev_min), tuple(image_branch.bev_max)),
            "lidar_branch": (tuple(float(v) for v in grid.bev_min), tuple(float(v) for v in grid.bev_max)),
        }
    problems = [
        f"{name}: " + ", ".join(f"{part}={value}" for part, value in by_part.items())
        for name, by_part in values.items()
        if len({repr(v) for v in by_part.values() if v is not None}) > 1
    ]
    if problems:
        raise ValueError("LFPNet: its parts disagree on sizes they must share — " + "; ".join(problems))


class LFPNet(RecordsInitArgs, nn.Module):
    """LFP network from its four components (``lidar_branch=None`` for a camera-only model)."""

    def __init__(
        self,
        image_branch: ImageBranch,
        lidar_branch: LidarBranch | None,
        fusion: QueryFeatureFusion,
        heads: LFPHeads,
    ) -> None:
        super().__init__()
        if fusion.uses_lidar and lidar_branch is None:
            raise ValueError(f"LFPNet: fusion {type(fusion).__name__} needs a lidar_branch, got None")
        if not fusion.uses_lidar and lidar_branch is not None:
            raise ValueError(
                f"LFPNet: fusion {type(fusion).__name__} is camera-only; pass lidar_branch=None "
                f"instead of a {type(lidar_branch).__name__}"
            )
        _check_shared_sizes(image_branch, lidar_branch, heads)
        self.image_branch = image_branch
        self.lidar_branch = lidar_branch
        self.fusion = fusion
        self.heads = heads

    @property
    def bev_range(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """``(bev_min, bev_max)`` (m, ego x/y/z) the network's priors and pillars cover."""
        return tuple(self.image_branch.bev_min), tuple(self.image_branch.bev_max)

    @property
    def num_lanes(self) -> int:
        return int(self.heads.num_lanes)

    @property
    def points_per_lane(self) -> int:
        return int(self.heads.points_per_lane)

    def forward(self, sensors: SensorBatch) -> LFPOutput:
        image = self.image_branch(sensors)
        b = image.lane_weight.shape[0]
        alpha, beta = self.fusion.weights(image.lane_weight)
        aux = {
            "lane_prior_learned": torch.full((b,), image.prior_learned, dtype=torch.bool, device=alpha.device),
            "fusion_alpha": alpha,
            "fusion_beta": beta,
        }
        if self.lidar_branch is None:
            enhanced = self.fusion.enhance_features(image.lane_features, None, image.lane_weight)
        else:
            lidar = self.lidar_branch.encode(sensors, image.lane_prior)
            query = self.fusion.integrate_queries(image.lane_features, lidar.query, image.lane_weight)
            f_lidar = self.lidar_branch.refine(query, lidar.memory)
            enhanced = self.fusion.enhance_features(image.lane_features, f_lidar, image.lane_weight)
            aux.update(lidar.aux)
        lanes, speed, signal = self.heads(enhanced, image.lane_prior, image.speed_feature, image.signal_feature)
        return LFPOutput(
            lanes=lanes,
            lane_prior=image.lane_prior,
            lane_weight=image.lane_weight,
            speed=speed,
            signal=signal,
            aux=aux,
        )
