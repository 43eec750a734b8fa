"""LFE: lane-level LiDAR feature extraction (paper Sec. III-C, Fig. 2b).

``encode``: pillarise the sweep, keep the nearest non-empty pillar of every
ROI point of ``R_lane`` (``N_d * N_p`` pillars), run the pillar encoder on
those only -> ``f_lane [B, N_d, N_p, C]``; ``q_lidar`` is a linear map of
``f_lane`` and the LiDAR block's memory another one (both ``[B, Q, E]``).
``refine``: the LiDAR transformer block (``K`` decoder layers: self-attention
over the integrated queries, cross-attention to ``f_lane``) -> ``f_lidar``.

An empty or all-out-of-range sweep is valid input: its lanes get zero
pillar features and ``empty`` is set in the diagnostics (``LidarDiagnostics``).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from lfp_lightning.model.lane_sampling import sample_lane_pillars
from lfp_lightning.model.pillar_encoder import PillarVFE
from lfp_lightning.model.pillars import PillarGrid, pillarize
from lfp_lightning.model.priors import BEV_MAX, BEV_MIN
from lfp_lightning.model.recording import RecordsInitArgs
from lfp_lightning.structures import LidarDiagnostics, SensorBatch

__all__ = ["LaneLidarFeatures", "LidarBranch"]


@dataclass
class LaneLidarFeatures:
    """``f_lane [B, N_d, N_p, C]``, ``q_lidar``/``memory`` ``[B, Q, E]`` and the sweep's counts."""

    lane_features: Tensor
    query: Tensor
    memory: Tensor
    diagnostics: LidarDiagnostics


class LidarBranch(RecordsInitArgs, nn.Module):
    """The LFE of the paper: ``encode(sensors, lane_prior)`` then ``refine(q_integrated, memory)``."""

    def __init__(
        self,
        embed_dim: int = 64,
        num_layers: int = 1,
        num_heads: int = 4,
        ffn_dim: int | None = None,
        dropout: float = 0.0,
        pillar_channels: int = 64,
        max_points_per_pillar: int = 32,
        pillar_size: tuple[float, float, float] = (0.5, 0.5, 8.0),
        bev_min: tuple[float, float, float] = BEV_MIN,
        bev_max: tuple[float, float, float] = BEV_MAX,
    ) -> None:
        super().__init__()
        self.embed_dim = embed_dim
        self.grid = PillarGrid(tuple(bev_min), tuple(bev_max), tuple(pillar_size))  # type: ignore[arg-type]
        self.max_points = max_points_per_pillar
        self.pillar_encoder = PillarVFE(pillar_channels)
        self.query_projection = nn.Linear(pillar_channels, embed_dim)
        self.memory_projection = nn.Linear(pillar_channels, embed_dim)
        layer = nn.TransformerDecoderLayer(
            embed_dim, num_heads, ffn_dim or 4 * embed_dim, dropout=dropout, batch_first=True
        )
        self.block = nn.TransformerDecoder(layer, num_layers, norm=nn.LayerNorm(embed_dim))

    def encode(self, sensors: SensorBatch, lane_prior: Tensor) -> LaneLidarFeatures:
        """``lane_prior [B, N_d, N_p, 3]`` (m) -> ``f_lane``, ``q_lidar``, memory, diagnostics."""
        b, n_d, n_p, _ = lane_prior.shape
        lidar = sensors.lidar.to(lane_prior.dtype)
        pillars = pillarize(lidar, sensors.lidar_counts, self.grid, self.max_points)
        kept = sample_lane_pillars(lane_prior, pillars, self.grid)
        f_lane = self.pillar_encoder(kept.points, kept.point_mask, kept.center)  # [B, Q, C]
        diagnostics = LidarDiagnostics(
            empty=pillars.count == 0,
            points_in_range=pillars.points_in_range,
            pillars=pillars.count,
            kept_pillars=kept.found.sum(1),
            unique_pillars=kept.unique_count(),
            roi_distance=torch.where(kept.found, kept.distance, torch.zeros_like(kept.distance)).view(b, n_d, n_p),
        )
        return LaneLidarFeatures(
            lane_features=f_lane.view(b, n_d, n_p, -1),
            query=self.query_projection(f_lane),
            memory=self.memory_projection(f_lane),
            diagnostics=diagnostics,
        )

    def refine(self, query: Tensor, memory: Tensor) -> Tensor:
        """LiDAR transformer block: ``q_integrated [B, Q, E]`` attends to ``memory [B, Q, E]`` -> ``f_lidar``."""
        return self.block(query, memory)
