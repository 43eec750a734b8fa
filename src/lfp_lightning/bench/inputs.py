"""Model inputs for the benchmarks: a ``SensorBatch`` of a config's sizes and synthetic labels.

Images are random uint8 (their content does not change the cost of a
forward pass); the LiDAR sweep is a given scan (``scans``) repeated over the
batch; labels are straight double-edge lanes so the loss's matching has work.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from lfp_lightning.core.structures import DoubleEdge, DrivingLabels, LFPBatch, SensorBatch
from lfp_lightning.variants import ModelConfig, resolve_config

__all__ = ["make_batch", "make_labels", "make_sensors", "named_configs"]


def named_configs(configs: Sequence[str] | Mapping[str, Any]) -> list[tuple[str, ModelConfig]]:
    """``(name, ModelConfig)`` pairs from preset names or from a ``{name: config}`` mapping (any ``build`` spec)."""
    if isinstance(configs, Mapping):
        return [(str(name), resolve_config(spec)) for name, spec in configs.items()]
    return [(name, resolve_config(name)) for name in configs]


def make_sensors(
    config: ModelConfig, batch_size: int, scan: NDArray[np.float32], seed: int = 0, device: str = "cpu"
) -> SensorBatch:
    """``SensorBatch`` of ``batch_size`` frames with ``config``'s views and image size and LiDAR ``scan [N, 4]``."""
    if scan.ndim != 2 or scan.shape[1] != 4:
        raise ValueError(f"make_sensors: scan must be [N, 4], got {list(scan.shape)}")
    generator = torch.Generator().manual_seed(seed)
    h, w = config.image_size
    v = config.num_views
    images = torch.randint(0, 256, (batch_size, v, 3, h, w), generator=generator, dtype=torch.uint8)
    intrinsics = torch.tensor([[w / 2, 0.0, w / 2], [0.0, w / 2, h / 2], [0.0, 0.0, 1.0]]).expand(batch_size, v, 3, 3)
    lidar = torch.from_numpy(np.ascontiguousarray(scan, dtype=np.float32))
    n = max(lidar.shape[0], 1)
    padded = torch.zeros(n, 4)
    padded[: lidar.shape[0]] = lidar
    sensors = SensorBatch(
        images=images,
        intrinsics=intrinsics.contiguous(),
        extrinsics=torch.eye(4).expand(batch_size, v, 4, 4).contiguous(),
        lidar=padded.expand(batch_size, n, 4).contiguous(),
        lidar_counts=torch.full((batch_size,), lidar.shape[0], dtype=torch.long),
        target_point=torch.tensor([[30.0, 2.0]]).expand(batch_size, 2).contiguous(),
        ego_speed=torch.full((batch_size,), 5.0),
    )
    return sensors.validate().to(device)


def make_labels(config: ModelConfig, batch_size: int, device: str = "cpu") -> DrivingLabels:
    """Synthetic labels: half of the ``N_d`` slots hold straight 3.5 m lanes ahead; the rest are empty."""
    n_d, p = config.num_lanes, config.points_per_lane // 2
    valid = torch.arange(n_d) < max(1, n_d // 2)
    x = torch.linspace(0.0, 40.0, p)
    points = torch.zeros(n_d, 2, p, 3)
    for lane in range(n_d):
        y = (lane - n_d / 4) * 3.5
        points[lane, 0, :, 0], points[lane, 0, :, 1] = x, y + 1.75
        points[lane, 1, :, 0], points[lane, 1, :, 1] = x, y - 1.75
    points = points * valid[:, None, None, None]
    occ = torch.zeros(n_d, 2, p, dtype=torch.bool)
    plan = torch.zeros(n_d, 2, p, dtype=torch.bool)
    plan[0] = True
    lanes = DoubleEdge(
        points=points.expand(batch_size, *points.shape).contiguous(),
        occ=occ.expand(batch_size, *occ.shape).contiguous(),
        plan=plan.expand(batch_size, *plan.shape).contiguous(),
        intersection=torch.zeros(batch_size, n_d, dtype=torch.bool),
        direction=valid.expand(batch_size, n_d).contiguous(),
        valid=valid.expand(batch_size, n_d).contiguous(),
    )
    labels = DrivingLabels(
        lanes=lanes,
        target_speed=torch.full((batch_size,), 6.0),
        signal=torch.zeros(batch_size, dtype=torch.long),
        occ_agent=torch.zeros(batch_size, n_d, 2, p, dtype=torch.uint8),
    )
    return labels.validate().to(device)


def make_batch(
    config: ModelConfig, batch_size: int, scan: NDArray[np.float32], seed: int = 0, device: str = "cpu"
) -> LFPBatch:
    """``LFPBatch`` with sensors (``make_sensors``) and labels (``make_labels``)."""
    return LFPBatch(make_sensors(config, batch_size, scan, seed, device), make_labels(config, batch_size, device))
