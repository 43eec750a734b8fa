"""LFE: lane-level LiDAR feature extraction (paper Sec. III-C, Fig. 2b).

``encode``: pillarise the sweep, keep the nearest non-empty pillar of every
ROI point of ``R_lane`` (``N_d * N_p`` pillars), run the pillar encoder on
those only -> ``f_lane [B, N_d, N_p, C]``; ``q_lidar`` is a linear map of
``f_lane`` and the LiDAR block's memory another one (both ``[B, Q, E]``).
``refine``: the LiDAR transformer block (``K`` decoder layers: self-attention
over the integrated queries, cross-attention to ``f_lane``) -> ``f_lidar``.

Outside training both run a leaner but equal computation (same parameters,
same result up to float summation order): two ROI points that keep the same
pillar get the same ``f_lane`` row, so the pillar encoder runs once per
distinct kept pillar, and cross-attention attends to the distinct memory
rows only, each with the log of its multiplicity added to its score
(``softmax`` over repeated keys equals that), through
``transformer_inference.decoder_inference`` (``F.scaled_dot_product_attention``
and ``F.linear``; oneDNN's with ``lfp_lightning.accel`` on). Training keeps ``nn.TransformerDecoder``
(dropout acts per key; BatchNorm statistics count every kept point).

An empty or all-out-of-range sweep is valid input: its lanes get zero
pillar features and ``empty`` is set in the diagnostics (``LidarDiagnostics``).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from lfp_lightning.core.structures import LidarDiagnostics, SensorBatch
from lfp_lightning.model.lane_sampling import LanePillars, sample_lane_pillars
from lfp_lightning.model.pillar_encoder import PillarVFE
from lfp_lightning.model.pillars import PillarGrid, pillarize
from lfp_lightning.model.priors import BEV_MAX, BEV_MIN
from lfp_lightning.model.recording import RecordsInitArgs
from lfp_lightning.model.transformer_inference import decoder_inference, inference_supported

__all__ = ["LaneLidarFeatures", "LidarBranch", "distinct_rows"]


@dataclass
class LaneLidarFeatures:
    """``f_lane [B, N_d, N_p, C]``, ``q_lidar``/``memory`` ``[B, Q, E]`` and the sweep's counts."""

    lane_features: Tensor
    query: Tensor
    memory: Tensor
    diagnostics: LidarDiagnostics


_SAME_SIZE_INT = {2: torch.int16, 4: torch.int32, 8: torch.int64}  # element size in bytes -> integer dtype


def distinct_rows(memory: Tensor) -> tuple[Tensor, Tensor] | None:
    """Bitwise-distinct rows of ``memory [B, M, E]`` (16-, 32- or 64-bit floats): ``[B, U, E]`` and a score bias
    ``[B, 1, 1, U]`` of ``memory``'s dtype.

    The bias is ``log(multiplicity)`` (``-inf`` on the padding of samples with fewer than ``U`` distinct
    rows). Rows are grouped by an exact integer hash of their bits and checked equal to their group's
    first row; None when no row repeats or a hash collides (then attend to every row).
    """
    b, m, e = memory.shape
    if memory.element_size() not in _SAME_SIZE_INT:
        raise TypeError(f"distinct_rows: memory dtype {memory.dtype} is not a 2-, 4- or 8-byte float")
    # the bits of each element as an integer of the same width (bf16/fp16 under autocast, fp32, fp64)
    bits = memory.contiguous().view(_SAME_SIZE_INT[memory.element_size()]).to(torch.int64)
    weights = torch.arange(1, 2 * e, 2, device=memory.device, dtype=torch.int64) * 0x9E3779B1
    key = (bits * weights).sum(-1)  # [B, M], wraps around: only equality matters
    order = key.sort(dim=1, stable=True)
    sorted_key = order.values
    new = torch.ones_like(sorted_key, dtype=torch.bool)
    new[:, 1:] = sorted_key[:, 1:] != sorted_key[:, :-1]
    group = new.cumsum(1) - 1  # [B, M] group of each sorted row
    counts = new.sum(1)  # [B] distinct rows per sample
    u = int(counts.max())
    if u == m:
        return None
    batch = torch.arange(b, device=memory.device)[:, None]
    first = torch.full((b, u), m, dtype=torch.long, device=memory.device)
    first = first.scatter_reduce(1, group, order.indices, reduce="amin")  # lowest original row of each group
    owner = torch.gather(first, 1, group)  # [B, M] representative of each sorted row
    if not bool((memory[batch, order.indices] == memory[batch, owner]).all()):
        return None  # a hash collision: rows with one key differ
    count_dtype = torch.promote_types(memory.dtype, torch.float32)  # counts up to M exact, also under bf16
    multiplicity = torch.zeros((b, u), dtype=count_dtype, device=memory.device)
    multiplicity = multiplicity.scatter_add(1, group, torch.ones_like(sorted_key, dtype=count_dtype))
    rows = memory[batch, first.clamp(max=m - 1)]  # [B, U, E]
    return rows, multiplicity.log().to(memory.dtype)[:, None, None, :]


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
        f_lane = self._encode_pillars(kept)  # [B, Q, C]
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

    def _encode_pillars(self, kept: LanePillars) -> Tensor:
        """``f_lane [B, Q, C]`` of the kept pillars; outside training once per distinct (sample, pillar)."""
        if self.training:
            return self.pillar_encoder(kept.points, kept.point_mask, kept.center)
        b, q = kept.index.shape
        stride = int(kept.index.max()) + 2 if kept.index.numel() else 1  # slots, and -1 (no pillar), per sample
        key = (torch.arange(b, device=kept.index.device)[:, None] * stride + kept.index + 1).view(-1)
        _, inverse = torch.unique(key, return_inverse=True)
        first = torch.full((int(inverse.max()) + 1,), b * q, dtype=torch.long, device=key.device)
        first = first.scatter_reduce(0, inverse, torch.arange(b * q, device=key.device), reduce="amin")
        t = kept.points.shape[2]
        points = kept.points.reshape(b * q, t, 4).index_select(0, first)[None]
        mask = kept.point_mask.reshape(b * q, t).index_select(0, first)[None]
        center = kept.center.reshape(b * q, 3).index_select(0, first)[None]
        return self.pillar_encoder(points, mask, center)[0].index_select(0, inverse).view(b, q, -1)

    def refine(self, query: Tensor, memory: Tensor) -> Tensor:
        """LiDAR transformer block: ``q_integrated [B, Q, E]`` attends to ``memory [B, Q, E]`` -> ``f_lidar``."""
        if self.training or not inference_supported(self.block):
            return self.block(query, memory)
        distinct = distinct_rows(memory)
        rows, bias = distinct if distinct is not None else (memory, None)
        return decoder_inference(self.block, query, rows, bias)
