"""Tiny synthetic frames and datasets made by the tests themselves (no simulator).

Lanes are straight or gently curved centre lines turned into double edges with
``centerline_to_edges``; images are smooth colour gradients (so JPEG stays
close to the source); LiDAR is random points in the BEV range.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lfp_lightning.core.lanes import centerline_to_edges
from lfp_lightning.data import DatasetWriter, FrameRecord, SensorRig

# one route per town: train on town_a, validate on town_b, test on town_c (the layout most end-to-end tests use)
THREE_TOWN_SPLITS: dict[str, list[str]] = {"train": ["town_a"], "val": ["town_b"], "test": ["town_c"]}


def tiny_rig(width: int = 64, height: int = 32) -> SensorRig:
    return SensorRig.default(width=width, height=height)


def make_frame(rng: np.random.Generator, rig: SensorRig, n_lanes: int = 4, n_points: int = 8) -> FrameRecord:
    """One random but well-formed frame."""
    p = n_points // 2
    images = {}
    for camera in rig.all_cameras:  # the view cameras and the signal camera, each at its own size
        yy, xx = np.mgrid[0 : camera.height, 0 : camera.width]
        base = rng.integers(0, 200, size=3)
        image = np.stack([(base[c] + xx * (c + 1) / 4 + yy / 2) % 256 for c in range(3)], axis=-1)
        images[camera.name] = image.astype(np.uint8)
    n_valid = int(rng.integers(1, n_lanes + 1))
    points = np.zeros((n_lanes, 2, p, 3), np.float32)
    for lane in range(n_valid):
        s = np.linspace(0.0, 40.0, 20)
        curvature = rng.uniform(-0.01, 0.01)
        centre = np.stack([s, lane * 3.5 + curvature * s**2, 0.02 * s], axis=1)
        left, right = centerline_to_edges(centre, 3.5, p)
        points[lane, 0], points[lane, 1] = left, right
    valid = np.arange(n_lanes) < n_valid
    occ_agent = rng.integers(0, 3, size=(n_lanes, 2, p)).astype(np.uint8) * valid[:, None, None]
    plan = np.zeros((n_lanes, 2, p), bool)
    plan[0] = True
    n_lidar = int(rng.integers(50, 200))
    lidar = np.concatenate(
        [rng.uniform([-20, -30, -2], [60, 30, 2], size=(n_lidar, 3)), rng.uniform(0, 1, (n_lidar, 1))], axis=1
    ).astype(np.float32)
    return FrameRecord(
        images=images,
        lidar=lidar,
        points=points,
        occ=occ_agent > 0,
        plan=plan,
        occ_agent=occ_agent.astype(np.uint8),
        intersection=(rng.random(n_lanes) < 0.3) & valid,
        direction=(rng.random(n_lanes) < 0.7) & valid,
        valid=valid,
        target_point=np.array([30.0, rng.uniform(-5, 5)], np.float32),
        ego_speed=float(rng.uniform(0, 10)),
        target_speed=float(rng.uniform(0, 10)),
        signal=int(rng.integers(0, 4)),
    )


def write_dataset(
    root: Path,
    towns: tuple[str, ...] = ("town_a", "town_b", "town_c"),
    routes_per_town: int = 1,
    frames: int = 2,
    seed: int = 0,
    image_format: str = "png",
    rig: SensorRig | None = None,
    n_lanes: int = 4,
    n_points: int = 8,
    splits: dict[str, list[str]] | None = None,
) -> dict[str, list[FrameRecord]]:
    """Write a small format-v1 dataset; return the frames written, by route."""
    rig = rig or tiny_rig()
    rng = np.random.default_rng(seed)
    writer = DatasetWriter(root, rig=rig, n_lanes=n_lanes, n_points=n_points, image_format=image_format)
    written: dict[str, list[FrameRecord]] = {}
    index = 0
    for town in towns:
        for _ in range(routes_per_town):
            name = f"route_{index:04d}"
            records = [make_frame(rng, rig, n_lanes, n_points) for _ in range(frames)]
            with writer.route(name, {"town": town, "weather": "ClearNoon", "seed": seed}) as route:
                for record in records:
                    route.add_frame(record)
            written[name] = records
            index += 1
    writer.finalize(splits)
    return written
