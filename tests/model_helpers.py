"""Synthetic sensor batches and a micro model size for the model, loss and module tests."""

from __future__ import annotations

import torch

from lfp_lightning.core.structures import DoubleEdge, DrivingLabels, LFPBatch, SensorBatch
from lfp_lightning.variants import ModelConfig

# Small enough for many forward/backward passes on two CPU cores.
MICRO = ModelConfig(
    backbone="resnet18",
    num_views=2,
    image_size=(32, 64),
    prior_pool_size=(1, 2),
    embed_dim=32,
    num_lanes=4,
    points_per_lane=8,
    num_layers=1,
    num_heads=2,
    pillar_channels=16,
)


def random_lidar(generator: torch.Generator, batch: int, points: int) -> torch.Tensor:
    """``[B, N, 4]`` points spread over (and a little beyond) the BEV range."""
    scale = torch.tensor([90.0, 70.0, 9.0, 1.0])
    low = torch.tensor([-25.0, -35.0, -4.5, 0.0])
    return torch.rand(batch, points, 4, generator=generator) * scale + low


def sensor_batch(config: ModelConfig, batch: int = 2, points: int = 2000, seed: int = 0) -> SensorBatch:
    g = torch.Generator().manual_seed(seed)
    h, w = config.image_size
    v = config.num_views
    counts = torch.tensor([points - 37 * i for i in range(batch)], dtype=torch.long)
    lidar = random_lidar(g, batch, points)
    lidar[torch.arange(points)[None, :] >= counts[:, None]] = 0.0
    return SensorBatch(
        images=torch.randint(0, 256, (batch, v, 3, h, w), dtype=torch.uint8, generator=g),
        intrinsics=torch.eye(3).expand(batch, v, 3, 3).clone(),
        extrinsics=torch.eye(4).expand(batch, v, 4, 4).clone(),
        lidar=lidar,
        lidar_counts=counts,
        target_point=torch.rand(batch, 2, generator=g) * torch.tensor([40.0, 10.0]) + torch.tensor([5.0, -5.0]),
        ego_speed=torch.rand(batch, generator=g) * 8,
    ).validate()


def driving_labels(config: ModelConfig, batch: int = 2, seed: int = 1, lanes: int | None = None) -> DrivingLabels:
    """Straight-ish random lanes (the first ``lanes`` slots valid), random flags, speed and signal."""
    g = torch.Generator().manual_seed(seed)
    n_d, p = config.num_lanes, config.points_per_lane // 2
    n_valid = max(1, n_d // 2) if lanes is None else lanes
    s = torch.linspace(0.0, 30.0, p)
    offsets = torch.rand(batch, n_d, generator=g) * 16 - 8
    centre_y = offsets[:, :, None] + 0.01 * s**2 * (torch.rand(batch, n_d, 1, generator=g) - 0.5)
    points = torch.zeros(batch, n_d, 2, p, 3)
    points[..., 0] = s
    points[:, :, 0, :, 1] = centre_y + 1.75
    points[:, :, 1, :, 1] = centre_y - 1.75
    points[..., 2] = 0.03 * s
    valid = torch.arange(n_d)[None, :].expand(batch, n_d) < n_valid
    occ = (torch.rand(batch, n_d, 2, p, generator=g) < 0.25) & valid[:, :, None, None]
    lanes_ = DoubleEdge(
        points=points,
        occ=occ,
        plan=(torch.rand(batch, n_d, 2, p, generator=g) < 0.4) & valid[:, :, None, None],
        intersection=(torch.rand(batch, n_d, generator=g) < 0.4) & valid,
        direction=(torch.rand(batch, n_d, generator=g) < 0.6) & valid,
        valid=valid,
    )
    return DrivingLabels(
        lanes=lanes_,
        target_speed=torch.rand(batch, generator=g) * 8,
        signal=torch.randint(0, 4, (batch,), generator=g),
        occ_agent=occ.to(torch.uint8),
    )


def labelled_batch(config: ModelConfig, batch: int = 2, seed: int = 0) -> LFPBatch:
    return LFPBatch(sensor_batch(config, batch, seed=seed), driving_labels(config, batch, seed=seed + 1)).validate()


def blank_sensors() -> SensorBatch:
    """One frame of one 2×2 black camera, no LiDAR, target point 20 m ahead, ego at 2 m/s: for loss and matching
    tests that read only the labels and the predictions."""
    return SensorBatch(
        images=torch.zeros(1, 1, 3, 2, 2, dtype=torch.uint8),
        intrinsics=torch.eye(3)[None, None],
        extrinsics=torch.eye(4)[None, None],
        lidar=torch.zeros(1, 1, 4),
        lidar_counts=torch.tensor([0]),
        target_point=torch.tensor([[20.0, 0.0]]),
        ego_speed=torch.tensor([2.0]),
    )
