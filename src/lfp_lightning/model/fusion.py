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
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from lfp_lightning.model.recording import RecordsInitArgs

__all__ = ["CameraOnlyFusion", "EqualFusion", "LFPFusion", "QueryFeatureFusion"]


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

    def integrate_queries(self, q_image: Tensor, q_lidar: Tensor, lane_weight: Tensor) -> Tensor:
        alpha = _per_token(self.weights(lane_weight)[0], q_image.shape[1])
        return (1 - alpha) * q_image + alpha * q_lidar

    def enhance_features(self, f_image: Tensor, f_lidar: Tensor | None, lane_weight: Tensor) -> Tensor:
        if f_lidar is None:
            raise ValueError(f"{type(self).__name__}: needs LiDAR features (f_lidar), got None")
        beta = _per_token(self.weights(lane_weight)[1], f_image.shape[1])
        return beta * f_image + (1 - beta) * f_lidar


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

    def integrate_queries(self, q_image: Tensor, q_lidar: Tensor, lane_weight: Tensor) -> Tensor:
        raise ValueError("CameraOnlyFusion: there is no LiDAR query to integrate (variant C)")

    def enhance_features(self, f_image: Tensor, f_lidar: Tensor | None, lane_weight: Tensor) -> Tensor:
        if f_lidar is not None:
            raise ValueError("CameraOnlyFusion: got LiDAR features but variant C uses the camera only")
        return f_image
