"""Lane-level perception and planning heads (paper Sec. III-E).

From the enhanced lane tokens ``f_enhanced [B, N_d*N_p, E]``:

* points: an MLP per token regresses an offset (m) from its ``R_lane`` point;
* ``occ`` and ``plan``: one logit each per point token;
* ``intersection``, ``direction`` and ``exist``: an MLP on each lane's
  mean-pooled tokens;

and from the image branch's speed and signal tokens ``[B, E]``: the target
speed (m/s) and four traffic-signal logits (none, green, yellow, red).
"""

from __future__ import annotations

from torch import Tensor, nn

from lfp_lightning.core.structures import DoubleEdgeLogits, Signal
from lfp_lightning.model.recording import RecordsInitArgs

__all__ = ["LFPHeads", "mlp"]


def mlp(in_dim: int, hidden_dim: int, out_dim: int) -> nn.Sequential:
    """Two-layer perceptron with a ReLU."""
    return nn.Sequential(nn.Linear(in_dim, hidden_dim), nn.ReLU(inplace=True), nn.Linear(hidden_dim, out_dim))


class LFPHeads(RecordsInitArgs, nn.Module):
    """Heads for the double-edge, speed and signal."""

    def __init__(self, embed_dim: int = 64, num_lanes: int = 12, points_per_lane: int = 20) -> None:
        super().__init__()
        if points_per_lane % 2:
            raise ValueError(f"points_per_lane: expected an even N_p (two edges), got {points_per_lane}")
        self.embed_dim, self.num_lanes, self.points_per_lane = embed_dim, num_lanes, points_per_lane
        self.point_offset = mlp(embed_dim, embed_dim, 3)
        self.point_flags = nn.Linear(embed_dim, 2)  # occ, plan
        self.lane_flags = mlp(embed_dim, embed_dim, 3)  # intersection, direction, exist
        self.speed = mlp(embed_dim, embed_dim, 1)
        self.signal = mlp(embed_dim, embed_dim, len(Signal))

    def forward(
        self, lane_tokens: Tensor, lane_prior: Tensor, speed_feature: Tensor, signal_feature: Tensor
    ) -> tuple[DoubleEdgeLogits, Tensor, Tensor]:
        """-> ``(DoubleEdgeLogits, speed [B] m/s, signal logits [B, 4])``."""
        b = lane_tokens.shape[0]
        n_d, p = self.num_lanes, self.points_per_lane // 2
        tokens = lane_tokens.view(b, n_d, 2, p, -1)
        points = lane_prior.view(b, n_d, 2, p, 3) + self.point_offset(tokens)
        flags = self.point_flags(tokens)
        lane = self.lane_flags(tokens.mean(dim=(2, 3)))
        lanes = DoubleEdgeLogits(
            points=points,
            occ=flags[..., 0],
            plan=flags[..., 1],
            intersection=lane[..., 0],
            direction=lane[..., 1],
            exist=lane[..., 2],
        )
        return lanes, self.speed(speed_feature).squeeze(-1), self.signal(signal_feature)
