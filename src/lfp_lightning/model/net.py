"""``LFPNet``: the whole LFP network as a plain ``nn.Module`` (paper Sec. III, Fig. 2).

``forward(SensorBatch) -> LFPOutput``::

    image_branch (CLM)  -> R_lane, W_lane, f_image (= q_image), speed/signal tokens
    lidar_branch (LFE)  -> f_lane, q_lidar                       (skipped if None)
    fusion (CQF)        -> q_int = (1-α) q_image + α q_lidar ; f_lidar = LiDAR block(q_int, f_lane)
                           f_enh = β f_image + (1-β) f_lidar   (the fusion drives the LiDAR branch's
                           encoder and block around its query integration: fusion.forward)
    heads               -> double-edge logits, speed, signal
    signal_head         -> signal logits from the signal camera instead (optional: SignalCameraHead)

Each part is an injected component, so an ablation (paper Table V) is a
different set of objects: see ``lfp_lightning.variants``. With
``lidar_branch=None`` (variant C) the LiDAR tensor is never read.

Besides the predictions, ``LFPOutput`` carries ``lane_prior_learned [B]``
(False with ablation A's random prior; the loss reads it), the LiDAR
branch's ``LidarDiagnostics`` (``lidar``, None for a camera-only network)
and, in ``aux``, the fusion weights ``fusion_alpha``/``fusion_beta``
``[B, N_d]`` as plain diagnostics.

``LFPNet`` refuses parts that disagree on a size they must share (E, the
number of views, N_d, N_p, the BEV box), with one message naming every
part and its value.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from lfp_lightning.core.structures import LFPOutput, SensorBatch
from lfp_lightning.data.rig import SensorRig
from lfp_lightning.model.fusion import QueryFeatureFusion
from lfp_lightning.model.heads import LFPHeads
from lfp_lightning.model.image_branch import ImageBranch
from lfp_lightning.model.lidar_branch import LidarBranch
from lfp_lightning.model.recording import RecordsInitArgs
from lfp_lightning.model.signal_camera import SignalCameraHead

__all__ = ["LFPNet"]

_SIZES = ("embed_dim", "num_views", "num_lanes", "points_per_lane")


def _bev_range(part: nn.Module) -> tuple[tuple[float, ...], tuple[float, ...]] | None:
    """``(bev_min, bev_max)`` (m) a part covers (its pillar grid's, or its own); None if it has none."""
    grid = getattr(part, "grid", None)
    source = grid if grid is not None else part
    low, high = getattr(source, "bev_min", None), getattr(source, "bev_max", None)
    if low is None or high is None:
        return None
    return tuple(float(v) for v in low), tuple(float(v) for v in high)


def _check_shared_sizes(parts: dict[str, nn.Module]) -> None:
    """One ``ValueError`` listing every size the parts must share and do not.

    Each part is read for ``embed_dim`` (E), ``num_views``, ``num_lanes`` (N_d), ``points_per_lane`` (N_p) and
    its BEV box; a part without one of them is not compared on it.
    """
    values: dict[str, dict[str, Any]] = {name: {} for name in (*_SIZES, "bev_range")}
    for part_name, part in parts.items():
        for size in _SIZES:
            if (value := getattr(part, size, None)) is not None:
                values[size][part_name] = value
        if (bev := _bev_range(part)) is not None:
            values["bev_range"][part_name] = bev
    problems = [
        f"{name}: " + ", ".join(f"{part}={value}" for part, value in by_part.items())
        for name, by_part in values.items()
        if len({repr(v) for v in by_part.values()}) > 1
    ]
    if problems:
        raise ValueError("LFPNet: its parts disagree on sizes they must share — " + "; ".join(problems))


class LFPNet(RecordsInitArgs, nn.Module):
    """LFP network from its four components (``lidar_branch=None`` for a camera-only model), and optionally a
    ``signal_head`` that reads the rig's signal camera (``SensorBatch.signal_image``) for the signal logits."""

    def __init__(
        self,
        image_branch: ImageBranch,
        lidar_branch: LidarBranch | None,
        fusion: QueryFeatureFusion,
        heads: LFPHeads,
        signal_head: SignalCameraHead | None = None,
    ) -> None:
        super().__init__()
        if fusion.uses_lidar and lidar_branch is None:
            raise ValueError(f"LFPNet: fusion {type(fusion).__name__} needs a lidar_branch, got None")
        if not fusion.uses_lidar and lidar_branch is not None:
            raise ValueError(
                f"LFPNet: fusion {type(fusion).__name__} is camera-only; pass lidar_branch=None "
                f"instead of a {type(lidar_branch).__name__}"
            )
        parts: dict[str, nn.Module | None] = {
            "image_branch": image_branch,
            "image_branch.lane_prior": getattr(image_branch, "lane_prior", None),
            "lidar_branch": lidar_branch,
            "heads": heads,
        }
        _check_shared_sizes({name: part for name, part in parts.items() if part is not None})
        self.image_branch = image_branch
        self.lidar_branch = lidar_branch
        self.fusion = fusion
        self.heads = heads
        self.signal_head = signal_head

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

    def rig_mismatch(self, rig: SensorRig) -> str | None:
        """Why ``rig`` cannot feed this network (camera count, a missing signal camera), or None when it can."""
        views = int(self.image_branch.num_views)
        if len(rig.cameras) != views:
            return f"the rig has {len(rig.cameras)} cameras {list(rig.camera_names)}, the network reads {views} views"
        if self.signal_head is not None and rig.signal is None:
            return "the network's signal head reads a signal camera, the rig has none (lfp generate --signal-camera)"
        return None

    def forward(self, sensors: SensorBatch) -> LFPOutput:
        image = self.image_branch(sensors)
        fused = self.fusion(image, sensors, self.lidar_branch)
        lanes, speed, signal = self.heads(fused.features, image.lane_prior, image.speed_feature, image.signal_feature)
        if self.signal_head is not None:
            if sensors.signal_image is None:
                raise ValueError(
                    "LFPNet: its signal_head reads SensorBatch.signal_image, which is None — the data's rig has no "
                    "signal camera (lfp generate --signal-camera)"
                )
            signal = self.signal_head(sensors.signal_image)
        b = image.lane_weight.shape[0]
        return LFPOutput(
            lanes=lanes,
            lane_prior=image.lane_prior,
            lane_weight=image.lane_weight,
            speed=speed,
            signal=signal,
            lane_prior_learned=torch.full((b,), image.prior_learned, dtype=torch.bool, device=fused.alpha.device),
            lidar=fused.lidar,
            aux={"fusion_alpha": fused.alpha, "fusion_beta": fused.beta},
        )
