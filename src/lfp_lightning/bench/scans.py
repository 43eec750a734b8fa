"""LiDAR scans and lane ROIs the benchmarks run on.

Three sources, each scan tagged with where it came from (``Scan.source``):

* ``dataset_scans``: frames of an ``lfp generate`` dataset (SimTown with
  traffic), with their ground-truth double-edge points as the lane ROI;
* ``simtown_static_scans``: the real SimTown ``LidarSimulator`` ray-casting a
  generated town's static world (roads, terrain, buildings, trees, poles; no
  traffic) from ego poses on its lanes, with the town's own lane centre
  lines, turned into double edges, as the lane ROI;
* ``ring_scan``: a synthetic 32-beam sweep of a ground plane inside a ring of
  walls, used only where timing needs a scan of an exact size quickly (tests,
  ``--quick``); never used for feature counts.

A lane ROI is ``[N_d, N_p, 3]`` metres in the ego frame, laid out like
``R_lane`` (left edge's ``N_p/2`` points, then the right edge's).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from lfp_lightning.core.lanes import centerline_to_edges, resample_polyline
from lfp_lightning.model.priors import BEV_MAX, BEV_MIN

__all__ = [
    "Scan",
    "dataset_scans",
    "fill_lane_slots",
    "ring_scan",
    "simtown_static_scans",
    "straight_lane_roi",
]


@dataclass
class Scan:
    """One LiDAR sweep ``points [N, 4]`` (ego frame, m, intensity) and an optional lane ROI ``[L, N_p, 3]``."""

    points: NDArray[np.float32]
    roi: NDArray[np.float32] | None
    source: str


def in_bev(points: NDArray[np.floating], bev_min: tuple = BEV_MIN, bev_max: tuple = BEV_MAX) -> NDArray[np.bool_]:
    """``[N]`` True where a point lies in the BEV range ``[bev_min, bev_max)``."""
    xyz = points[:, :3]
    return np.all((xyz >= np.asarray(bev_min)) & (xyz < np.asarray(bev_max)), axis=1)


def ring_scan(num_points: int, seed: int = 0, channels: int = 32, height_m: float = 2.5) -> NDArray[np.float32]:
    """Synthetic sweep of exactly ``num_points`` points ``[N, 4]``: a flat ground inside walls 12-45 m away.

    Beams are spread from -30 to +10 degrees like SimTown's default LiDAR;
    a ray hits the ground (z = 0) or the wall at its azimuth, whichever is
    nearer; the range gets 2 cm noise. Not a SimTown scan: timing input only.
    """
    if num_points < 1:
        raise ValueError(f"ring_scan: num_points must be >= 1, got {num_points}")
    rng = np.random.default_rng(seed)
    steps = math.ceil(num_points / channels)
    azimuth = 2 * np.pi * np.arange(steps) / steps
    elevation = np.radians(np.linspace(-30.0, 10.0, channels))
    az, el = np.meshgrid(azimuth, elevation, indexing="ij")
    az, el = az.reshape(-1)[:num_points], el.reshape(-1)[:num_points]
    wall = 12.0 + 33.0 * (0.5 + 0.5 * np.sin(3 * azimuth + rng.uniform(0, 2 * np.pi)))  # [steps] m
    wall_range = wall[(np.arange(num_points) // channels)] / np.maximum(np.cos(el), 1e-6)
    ground_range = np.where(el < 0, height_m / np.maximum(np.sin(-el), 1e-6), np.inf)
    distance = np.minimum(ground_range, wall_range) + rng.normal(0.0, 0.02, num_points)
    xyz = np.stack(
        [distance * np.cos(el) * np.cos(az), distance * np.cos(el) * np.sin(az), height_m + distance * np.sin(el)],
        axis=1,
    )
    intensity = rng.uniform(0.1, 0.8, (num_points, 1))
    return np.concatenate([xyz, intensity], axis=1).astype(np.float32)


def straight_lane_roi(num_lanes: int, points_per_lane: int, lane_width_m: float = 3.5) -> NDArray[np.float32]:
    """A fixed ROI ``[N_d, N_p, 3]``: parallel straight lanes from x = 0 to 50 m at ground level.

    Stands in for ``R_lane`` where only the sampling cost matters (throughput),
    not where the lanes are.
    """
    p = points_per_lane // 2
    x = np.linspace(0.0, 50.0, p)
    roi = np.zeros((num_lanes, points_per_lane, 3), np.float32)
    for lane in range(num_lanes):
        centre_y = (lane - (num_lanes - 1) / 2) * lane_width_m
        roi[lane, :p, 0], roi[lane, :p, 1] = x, centre_y + lane_width_m / 2
        roi[lane, p:, 0], roi[lane, p:, 1] = x, centre_y - lane_width_m / 2
    return roi


def fill_lane_slots(lanes: NDArray[np.float32], num_lanes: int) -> NDArray[np.float32]:
    """Repeat the real lanes ``[L, N_p, 3]`` cyclically into ``num_lanes`` slots (a prior always fills all ``N_d``)."""
    if len(lanes) == 0:
        raise ValueError("fill_lane_slots: no lanes to fill the slots with")
    return lanes[np.arange(num_lanes) % len(lanes)]


def dataset_scans(root: str | Path, max_frames: int) -> list[Scan]:
    """Up to ``max_frames`` frames of a format-v1 dataset, spread evenly over it, with GT lanes as ROI."""
    from lfp_lightning.data.dataset import LFPDataset

    data = LFPDataset(root)
    if len(data) == 0:
        raise ValueError(f"dataset_scans: {root} holds no frames")
    picks = np.unique(np.linspace(0, len(data) - 1, min(max_frames, len(data))).round().astype(int))
    scans = []
    for item in picks:
        batch = data[int(item)]
        n = int(batch.sensors.lidar_counts[0])
        points = batch.sensors.lidar[0, :n].numpy().astype(np.float32)
        roi = None
        if batch.labels is not None:
            lanes = batch.labels.lanes
            valid = lanes.valid[0].numpy()
            edges = lanes.points[0].numpy()[valid]  # [L, 2, P, 3]
            if len(edges):
                roi = edges.reshape(len(edges), -1, 3).astype(np.float32)
        scans.append(Scan(points, roi, f"dataset:{Path(root).name}"))
    return scans


def _town_lane_roi(
    town: object, ego_to_world: NDArray[np.float64], points_per_lane: int, max_lanes: int
) -> NDArray[np.float32] | None:
    """Double edges ``[L, N_p, 3]`` (ego frame) of the town's vehicle lanes in the BEV range, nearest first."""
    from lfp_lightning.simtown.scene import world_to_ego_points

    found: list[tuple[float, NDArray[np.float32]]] = []
    p = points_per_lane // 2
    for lane in town.vehicle_lanes():  # type: ignore[attr-defined]
        centre = world_to_ego_points(ego_to_world, lane.centre)
        centre = centre[in_bev(centre)]
        if len(centre) < 2 or np.linalg.norm(centre[-1, :2] - centre[0, :2]) < 2.0:
            continue
        try:
            left, right = centerline_to_edges(resample_polyline(centre, max(p, 2)), lane.width, p)
        except ValueError:
            continue
        edges = np.concatenate([left, right]).astype(np.float32)
        found.append((float(np.linalg.norm(centre[:, :2], axis=1).min()), edges))
    if not found:
        return None
    found.sort(key=lambda item: item[0])
    return np.stack([edges for _, edges in found[:max_lanes]])


def simtown_static_scans(
    town_name: str,
    num_scans: int,
    seed: int = 0,
    azimuth_steps: int = 1024,
    points_per_lane: int = 20,
    max_lanes: int = 30,
) -> list[Scan]:
    """``num_scans`` SimTown LiDAR sweeps of ``town_name``'s static world from ego poses on its lanes.

    Uses SimTown's own ``LidarSimulator`` with the default ``LidarSpec``
    except ``azimuth_steps``; poses are drawn with ``seed`` on non-junction
    vehicle lanes, heading along the lane. The ROI is the town's lanes in the
    BEV range (``_town_lane_roi``).
    """
    from lfp_lightning.core.structures import Agent
    from lfp_lightning.data.rig import LidarSpec
    from lfp_lightning.simtown.lidar import LidarSimulator
    from lfp_lightning.simtown.mesh_store import static_mesh
    from lfp_lightning.simtown.scene import ActorBox, SceneSnapshot, pose_matrix
    from lfp_lightning.simtown.towns import load_town

    town = load_town(town_name)
    simulator = LidarSimulator(static_mesh(town, seed=seed), LidarSpec(azimuth_steps=azimuth_steps))
    rng = np.random.default_rng(seed)
    lanes = [lane for lane in town.vehicle_lanes() if not lane.internal and lane.arc[-1] > 20.0]
    if not lanes:
        raise ValueError(f"simtown_static_scans: town {town_name!r} has no vehicle lane longer than 20 m")
    scans = []
    for _ in range(num_scans):
        lane = lanes[int(rng.integers(len(lanes)))]
        s = float(rng.uniform(5.0, lane.arc[-1] - 5.0))
        here = np.array([np.interp(s, lane.arc, lane.centre[:, k]) for k in range(3)])
        ahead = np.array([np.interp(s + 1.0, lane.arc, lane.centre[:, k]) for k in range(3)])
        yaw = math.atan2(ahead[1] - here[1], ahead[0] - here[0])
        ego_to_world = pose_matrix(float(here[0]), float(here[1]), float(here[2]), yaw)
        ego_box = ActorBox(
            int(Agent.VEHICLE), here + np.array([0.0, 0.0, 0.75]), yaw, np.array([4.5, 1.9, 1.5]), (200, 0, 0)
        )
        snapshot = SceneSnapshot(time_s=0.0, ego_to_world=ego_to_world, actors=[], lights=[], ego_box=ego_box)
        points = simulator.scan(snapshot, rng)
        roi = _town_lane_roi(town, ego_to_world, points_per_lane, max_lanes)
        scans.append(Scan(points, roi, f"simtown-static:{town_name}:az{azimuth_steps}"))
    return scans
