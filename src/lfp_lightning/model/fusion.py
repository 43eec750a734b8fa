"""CQF: lane-level cross-modal query integration and feature enhancement (paper Sec. III-D).

``q_integrated = (1 - α) q_image + α q_lidar`` and
``f_enhanced = β f_image + (1 - β) f_lidar``, with per-lane weights
``α, β [B, N_d]`` applied to all ``N_p`` tokens of a lane (tokens are
``[B, N_d*N_p, E]``, lane-major).

* ``LFPFusion`` (full LFP, variant D): ``α = 1 − W_lane``, ``β = W_lane`` — a
  confident image prior leans on the image, a doubtful one on the LiDAR.
  ``W_lane`` is detached here by default so that it only learns its own
  target (the prior's accuracy) and keeps that meaning.
* ``EqualFusion`` (ablation B): ``α = 1`` (``q_integrated = q_lidar``), ``β = 0.5``.
* ``CameraOnlyFusion`` (ablation C): ``f_enhanced = f_image``; used with no
  LiDAR branch at all (``uses_lidar = False``).

``forward(image, sensors, lidar_branch)`` is the whole CQF step: it computes
``α, β`` once, runs the LiDAR branch's encoder, integrates the queries, runs
its LiDAR block and enhances the features; a new fusion scheme is a subclass
of ``QueryFeatureFusion`` and nothing else changes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch
from torch import Tensor, nn

from lfp_lightning.model.recording import RecordsInitArgs

if TYPE_CHECKING:
    from lfp_lightning.core.structures import LidarDiagnostics, SensorBatch
    from lfp_lightning.model.image_branch import ImageFeatures
    from lfp_lightning.model.lidar_branch import LidarBranch

__all__ = ["CameraOnlyFusion", "EqualFusion", "FusedFeatures", "LFPFusion", "QueryFeatureFusion"]


@dataclass
class FusedFeatures:
    """CQF's result: ``features [B, N_d*N_p, E]`` for the heads, the weights ``alpha, beta [B, N_d]`` it used and
    the LiDAR branch's diagnostics (None without a LiDAR branch)."""

    features: Tensor
    alpha: Tensor
    beta: Tensor
    lidar: LidarDiagnostics | None


def _per_token(weight: Tensor, num_tokens: int) -> Tensor:
    """``[B, N_d]`` -> ``[B, N_d * N_p, 1]`` (each lane's weight repeated over its points)."""
    b, n_d = weight.shape
    if num_tokens % n_d:
        raise ValueError(f"fusion: {num_tokens} lane tokens are not a multiple of N_d={n_d}")
    return weight[:, :, None].expand(b, n_d, num_tokens // n_d).reshape(b, num_tokens, 1)


class QueryFeatureFusion(RecordsInitArgs, nn.Module):
    """Weighted query integration and feature enhancement; subclasses give ``weights``."""

    uses_lidar = True

    def weights(self, lane_weight: Tensor) -> tuple[Tensor, Tensor]:
        """``W_lane [B, N_d]`` -> ``(α, β)``, each ``[B, N_d]``."""
        raise NotImplementedError

    def integrate_queries(self, q_image: Tensor, q_lidar: Tensor, alpha: Tensor) -> Tensor:
        """``(1 - α) q_image + α q_lidar``; queries ``[B, N_d*N_p, E]``, ``alpha [B, N_d]``."""
        a = _per_token(alpha, q_image.shape[1])
        return (1 - a) * q_image + a * q_lidar

    def enhance_features(self, f_image: Tensor, f_lidar: Tensor | None, beta: Tensor) -> Tensor:
        """``β f_image + (1 - β) f_lidar``; features ``[B, N_d*N_p, E]``, ``beta [B, N_d]``."""
        if f_lidar is None:
            raise ValueError(f"{type(self).__name__}: needs LiDAR features (f_lidar), got None")
        b = _per_token(beta, f_image.shape[1])
        return b * f_image + (1 - b) * f_lidar

    def forward(self, image: ImageFeatures, sensors: SensorBatch, lidar_branch: LidarBranch | None) -> FusedFeatures:
        """The CQF step around ``lidar_branch`` (None: camera only) for the image branch's ``image``."""
        alpha, beta = self.weights(image.lane_weight)
        if lidar_branch is None:
            return FusedFeatures(self.enhance_features(image.lane_features, None, beta), alpha, beta, None)
        lidar = lidar_branch.encode(sensors, image.lane_prior)
        query = self.integrate_queries(image.lane_features, lidar.query, alpha)
        f_lidar = lidar_branch.refine(query, lidar.memory)
        return FusedFeatures(self.enhance_features(image.lane_features, f_lidar, beta), alpha, beta, lidar.diagnostics)


class LFPFusion(QueryFeatureFusion):
    """Variant D: ``α = 1 − W_lane``, ``β = W_lane``."""

    def __init__(self, detach_lane_weight: bool = True) -> None:
        super().__init__()
        self.detach_lane_weight = detach_lane_weight

    def weights(self, lane_weight: Tensor) -> tuple[Tensor, Tensor]:
        w = lane_weight.detach() if self.detach_lane_weight else lane_weight
        return 1 - w, w


class EqualFusion(QueryFeatureFusion):
    """Variant B: ``α = 1`` (LiDAR query only), ``β = 0.5`` (equal-weight features)."""

    def weights(self, lane_weight: Tensor) -> tuple[Tensor, Tensor]:
        ones = torch.ones_like(lane_weight).detach()
        return ones, 0.5 * ones


class CameraOnlyFusion(QueryFeatureFusion):
    """Variant C: no LiDAR; ``f_enhanced = f_image`` (``α = 0``, ``β = 1``)."""

    uses_lidar = False

    def weights(self, lane_weight: Tensor) -> tuple[Tensor, Tensor]:
        zeros = torch.zeros_like(lane_weight).detach()
        return zeros, 1 + zeros

    def integrate_queries(self, q_image: Tensor, q_lidar: Tensor, alpha: Tensor) -> Tensor:
        raise ValueError("CameraOnlyFusion: there is no LiDAR query to integrate (variant C)")

    def enhance_features(self, f_image: Tensor, f_lidar: Tensor | None, beta: Tensor) -> Tensor:
        if f_lidar is not None:
            raise ValueError("CameraOnlyFusion: got LiDAR features but variant C uses the camera only")
        return f_image
