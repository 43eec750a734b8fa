"""Coarse lane priors ``R_lane`` and lane weights ``W_lane`` (paper Sec. III-B).

A lane prior component maps the per-view image feature maps to

* ``R_lane [B, N_d, N_p, 3]`` — coarse 3-D edge points in metres, ego frame
  (x forward, y left, z up); the ``N_p`` axis is the left edge's ``N_p/2``
  points then the right edge's, like ``LFPOutput.lane_prior``;
* ``W_lane [B, N_d]`` in (0, 1) — how far each prior can be trusted.

``CLMLanePrior`` is the paper's coarse lane detector (linear layers with ReLU
on the image tokens). ``RandomLanePrior`` is ablation A (paper Table V): the
priors are drawn uniformly in the BEV range and do not depend on the images.
Each component says with ``learned`` whether its prior should be supervised
(``L_roi`` and the ``W_lane`` target apply only to learned priors).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from lfp_lightning.core.ego import BEV_MAX, BEV_MIN  # one home; re-exported here
from lfp_lightning.model.recording import RecordsInitArgs

__all__ = ["BEV_MAX", "BEV_MIN", "CLMLanePrior", "RandomLanePrior", "bev_bounds"]


def bev_bounds(bev_min: tuple[float, float, float], bev_max: tuple[float, float, float]) -> tuple[Tensor, Tensor]:
    """Check and return the BEV range as two ``[3]`` tensors (metres)."""
    low = torch.tensor([float(v) for v in bev_min])
    high = torch.tensor([float(v) for v in bev_max])
    if low.shape != (3,) or high.shape != (3,) or not bool((high > low).all()):
        raise ValueError(f"bev_min/bev_max: expected 3 values each with max > min, got {bev_min} and {bev_max}")
    return low, high


class CLMLanePrior(RecordsInitArgs, nn.Module):
    """Coarse lane detector of the CLM: pooled image tokens -> MLP -> ``R_lane``, ``W_lane``.

    The token maps ``[B, V, E, h, w]`` are average-pooled to ``pool_size`` per
    view, flattened and passed through ``Linear+ReLU`` layers. Points are
    squashed into the BEV range with a sigmoid, so a prior never leaves it.
    """

    learned = True
    bev_low: Tensor
    bev_high: Tensor

    def __init__(
        self,
        embed_dim: int = 64,
        num_views: int = 4,
        num_lanes: int = 12,
        points_per_lane: int = 20,
        hidden_dim: int = 256,
        num_hidden_layers: int = 2,
        pool_size: tuple[int, int] = (2, 4),
        bev_min: tuple[float, float, float] = BEV_MIN,
        bev_max: tuple[float, float, float] = BEV_MAX,
    ) -> None:
        super().__init__()
        if points_per_lane % 2:
            raise ValueError(f"points_per_lane: expected an even N_p (two edges), got {points_per_lane}")
        self.embed_dim, self.num_views = embed_dim, num_views
        self.num_lanes, self.points_per_lane = num_lanes, points_per_lane
        self.pool_size = (int(pool_size[0]), int(pool_size[1]))
        self.bev_min, self.bev_max = tuple(float(v) for v in bev_min), tuple(float(v) for v in bev_max)
        low, high = bev_bounds(bev_min, bev_max)
        self.register_buffer("bev_low", low, persistent=False)
        self.register_buffer("bev_high", high, persistent=False)
        layers: list[nn.Module] = []
        width = num_views * embed_dim * self.pool_size[0] * self.pool_size[1]
        for _ in range(num_hidden_layers):
            layers += [nn.Linear(width, hidden_dim), nn.ReLU(inplace=True)]
            width = hidden_dim
        layers.append(nn.Linear(width, num_lanes * (points_per_lane * 3 + 1)))
        self.mlp = nn.Sequential(*layers)

    def forward(self, token_maps: Tensor, num_lanes: int, points_per_lane: int) -> tuple[Tensor, Tensor]:
        """``token_maps [B, V, E, h, w]`` -> ``R_lane [B, N_d, N_p, 3]`` (m), ``W_lane [B, N_d]``."""
        if (num_lanes, points_per_lane) != (self.num_lanes, self.points_per_lane):
            raise ValueError(
                f"CLMLanePrior: built for N_d={self.num_lanes}, N_p={self.points_per_lane}, "
                f"asked for N_d={num_lanes}, N_p={points_per_lane}"
            )
        b, v, e, h, w = token_maps.shape
        ph, pw = self.pool_size
        if h % ph or w % pw:
            raise ValueError(f"CLMLanePrior: token map {h}x{w} is not divisible by pool_size {self.pool_size}")
        pooled = nn.functional.avg_pool2d(token_maps.reshape(b * v, e, h, w), (h // ph, w // pw))
        raw = self.mlp(pooled.reshape(b, -1)).view(b, num_lanes, points_per_lane * 3 + 1)
        unit = torch.sigmoid(raw[..., :-1].reshape(b, num_lanes, points_per_lane, 3))
        points = self.bev_low + (self.bev_high - self.bev_low) * unit
        return points, torch.sigmoid(raw[..., -1])


class RandomLanePrior(RecordsInitArgs, nn.Module):
    """Ablation A: ``R_lane`` uniform in the BEV range, ``W_lane`` uniform in (0, 1).

    Drawn afresh at every call from the module's own generator (seeded with
    ``seed``), so the priors never depend on the images and a model built with
    the same seed draws the same sequence. No trainable parameters.
    """

    learned = False
    bev_low: Tensor
    bev_high: Tensor

    def __init__(
        self,
        seed: int = 0,
        bev_min: tuple[float, float, float] = BEV_MIN,
        bev_max: tuple[float, float, float] = BEV_MAX,
    ) -> None:
        super().__init__()
        self.bev_min, self.bev_max = tuple(float(v) for v in bev_min), tuple(float(v) for v in bev_max)
        low, high = bev_bounds(bev_min, bev_max)
        self.register_buffer("bev_low", low, persistent=False)
        self.register_buffer("bev_high", high, persistent=False)
        self.seed = int(seed)
        self.generator = torch.Generator().manual_seed(self.seed)

    def reset(self) -> None:
        """Restart the random sequence from ``seed``."""
        self.generator.manual_seed(self.seed)

    def forward(self, token_maps: Tensor, num_lanes: int, points_per_lane: int) -> tuple[Tensor, Tensor]:
        """Random ``R_lane [B, N_d, N_p, 3]`` (m) and ``W_lane [B, N_d]``; ``token_maps`` only gives ``B``."""
        b = token_maps.shape[0]
        unit = torch.rand((b, num_lanes, points_per_lane, 3), generator=self.generator)
        weight = torch.rand((b, num_lanes), generator=self.generator).clamp(1e-3, 1 - 1e-3)
        device, dtype = token_maps.device, token_maps.dtype
        points = self.bev_low + (self.bev_high - self.bev_low) * unit.to(device=device, dtype=dtype)
        return points, weight.to(device=device, dtype=dtype)
