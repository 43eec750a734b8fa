"""PointNet pillar encoder (PointPillars; OpenPCDet ``PillarVFE`` / ``PFNLayer``).

Runs on the kept lane-level pillars only (paper Sec. III-C, ``f_lane``).
Each point gets OpenPCDet's 10 features: x, y, z, intensity, its offset from
the mean of its pillar's points, and its offset from the pillar centre
(whose z is the middle of the points' own extent). A ``PFNLayer``
(Linear without bias, BatchNorm over the real points, ReLU) is followed by a
max over the <= ``T`` points. A slot without points gets zeros.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from lfp_lightning.model.recording import RecordsInitArgs

__all__ = ["PFNLayer", "PillarVFE", "pillar_point_features"]

NUM_POINT_FEATURES = 10


def pillar_point_features(points: Tensor, mask: Tensor, center: Tensor) -> Tensor:
    """``points [..., T, 4]``, ``mask [..., T]``, ``center [..., 3]`` -> ``[..., T, 10]`` (zeros where masked)."""
    m = mask[..., None].to(points.dtype)
    count = m.sum(-2).clamp(min=1)
    mean = (points[..., :3] * m).sum(-2) / count  # [..., 3]
    cluster = points[..., :3] - mean[..., None, :]
    offset = points[..., :3] - center[..., None, :]
    return torch.cat([points, cluster, offset], dim=-1) * m


class PFNLayer(nn.Module):
    """Linear(no bias) -> BatchNorm1d -> ReLU per real point, then max over each pillar's points."""

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        self.linear = nn.Linear(in_channels, out_channels, bias=False)
        self.norm = nn.BatchNorm1d(out_channels, eps=1e-3, momentum=0.01)

    def _normalise(self, x: Tensor) -> Tensor:
        if self.training and x.shape[0] < 2:  # batch statistics need two points; use the running ones
            return nn.functional.batch_norm(
                x,
                self.norm.running_mean,
                self.norm.running_var,
                self.norm.weight,
                self.norm.bias,
                False,
                0.0,
                self.norm.eps,
            )
        return self.norm(x)

    def forward(self, features: Tensor, mask: Tensor) -> Tensor:
        """``features [S, T, C_in]``, ``mask [S, T]`` -> ``[S, C_out]``."""
        s, t, _ = features.shape
        flat_mask = mask.reshape(-1)
        real = features.reshape(s * t, -1)[flat_mask]
        out = torch.relu(self._normalise(self.linear(real)))
        full = out.new_full((s * t, out.shape[-1]), float("-inf"))
        full = full.index_put((torch.nonzero(flat_mask, as_tuple=True)[0],), out)
        pooled = full.view(s, t, -1).amax(dim=1)
        return torch.where(mask.any(1, keepdim=True), pooled, torch.zeros_like(pooled))


class PillarVFE(RecordsInitArgs, nn.Module):
    """Pillar feature net: ``points [B, Q, T, 4]`` of the kept pillars -> ``f_lane [B, Q, C]``."""

    def __init__(self, out_channels: int = 64) -> None:
        super().__init__()
        self.out_channels = out_channels
        self.pfn = PFNLayer(NUM_POINT_FEATURES, out_channels)

    def forward(self, points: Tensor, mask: Tensor, center: Tensor) -> Tensor:
        b, q, t, _ = points.shape
        features = pillar_point_features(points, mask, center)
        return self.pfn(features.reshape(b * q, t, -1), mask.reshape(b * q, t)).view(b, q, -1)
