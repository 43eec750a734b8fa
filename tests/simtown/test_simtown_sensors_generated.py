"""Cross-sensor geometry on a real SimTown route (SUMO town, terrain, traffic, labels from the world half).

The route is driven as ``lfp generate`` drives it (``WorldCache``, ``TrafficSimulation``, ``LabelMaker``).
For each frame the cameras also render a *class image*: the same town with every face coloured by its
``SurfaceClass`` under flat light, so road pixels are known exactly. Checked per frame:

* GT lane edge points and lane centres (stored labels, ego frame) projected with the rig's ``K`` and ``T``
  land on road or marking pixels wherever an independent ray cast (trimesh, static mesh plus actor boxes)
  says they are visible;
* LiDAR returns within 0.3 m (horizontally) of a lane point, away from agents and below overhead structures
  (light arms and heads, tree crowns: returns over 2 m above the lane), agree with its z within 0.2 m;
* the lanes are not flat (the world half's own tests check the terrain's relief in full).
"""

from __future__ import annotations

import dataclasses
import tempfile
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from lfp_lightning.data.rig import SensorRig
from lfp_lightning.simtown.actor_shapes import BOX_FACES, SOLID_PARTS, part_boxes
from lfp_lightning.simtown.camera import CameraRenderer
from lfp_lightning.simtown.generate import WorldCache
from lfp_lightning.simtown.labels import LabelConfig
from lfp_lightning.simtown.scene import StaticMesh, SurfaceClass
from lfp_lightning.simtown.traffic import TrafficConfig, TrafficSimulation
from simtown_sensors_helpers import FLAT_LIGHT, project, road_near_pixel

ROAD_RGB = (230, 20, 230)  # what simtown_sensors_helpers.is_road_pixel accepts
PALETTE = np.full((256, 3), 40, np.uint8)  # everything that is not road: dark grey
PALETTE[SurfaceClass.ROAD] = ROAD_RGB
PALETTE[SurfaceClass.MARKING] = ROAD_RGB  # lane edges lie on markings or on the road's rim


def _class_mesh(static: StaticMesh) -> StaticMesh:
    return StaticMesh(static.vertices, static.faces, PALETTE[static.face_class], static.face_class)


def _occluders(static: StaticMesh, snapshot) -> trimesh.Trimesh:
    """Static mesh plus this frame's actor solids, for the independent visibility ray cast."""
    boxes = [
        part_boxes([a for a in snapshot.actors if a.kind == kind], table)[0] for kind, table in SOLID_PARTS.items()
    ]
    corners = np.concatenate(boxes)
    faces = (BOX_FACES[None] + len(static.vertices) + 8 * np.arange(len(corners))[:, None, None]).reshape(-1, 3)
    return trimesh.Trimesh(
        np.concatenate([np.asarray(static.vertices, np.float64), corners.reshape(-1, 3)]),
        np.concatenate([np.asarray(static.faces), faces]),
        process=False,
    )


def _visible(mesh: trimesh.Trimesh, eye: np.ndarray, points: np.ndarray) -> np.ndarray:
    directions = points - eye
    distance = np.linalg.norm(directions, axis=1)
    locations, rays, _ = mesh.ray.intersects_location(
        np.repeat(eye[None], len(points), 0), directions / distance[:, None], multiple_hits=False
    )
    first = np.full(len(points), np.inf)
    first[rays] = np.linalg.norm(locations - eye, axis=1)
    return first > distance - 0.25


def _near_agents(points_xy: np.ndarray, snapshot, margin: float = 0.5) -> np.ndarray:
    """``[M]`` True where an ego-frame point lies within ``margin`` of an agent footprint."""
    world_to_ego = np.linalg.inv(snapshot.ego_to_world)
    near = np.zeros(len(points_xy), bool)
    for actor in snapshot.actors:
        centre = world_to_ego[:3, :3] @ np.asarray(actor.center) + world_to_ego[:3, 3]
        yaw = actor.yaw - np.arctan2(snapshot.ego_to_world[1, 0], snapshot.ego_to_world[0, 0])
        c, s = np.cos(yaw), np.sin(yaw)
        d = points_xy - centre[:2]
        along, across = c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]
        near |= (np.abs(along) < actor.size[0] / 2 + margin) & (np.abs(across) < actor.size[1] / 2 + margin)
    return near


@pytest.fixture(scope="module")
def route_frames():
    """Ten frames of one expert route in ``town_grid`` (hilly, traffic lights, pedestrians), 2.5 s apart."""
    rig = SensorRig.default()
    cache = WorldCache(rig, LabelConfig())
    world = cache.world("town_grid")
    config = TrafficConfig()
    frames = []
    with (
        tempfile.TemporaryDirectory() as work,
        TrafficSimulation(world["town"], 5, Path(work), config, config.warmup_s + 60.0) as sim,
    ):
        sim.advance(config.warmup_s)
        sim.add_ego()
        sim.advance(0.5)
        for index in range(10):
            ego = sim.ego_state()
            snapshot = sim.snapshot(ego, world["mounts"])
            signal = sim.signal_ahead()[0]
            labels = world["labels"].make(ego, snapshot.ego_to_world, snapshot.actors, ego.speed, signal)
            lidar = world["lidar"].scan(snapshot, np.random.default_rng(index))
            frames.append((snapshot, labels, lidar))
            sim.advance(2.5)
    with CameraRenderer(_class_mesh(world["static"]), rig) as classes:
        rendered = []
        for snapshot, labels, lidar in frames:
            painted = dataclasses.replace(
                snapshot, actors=[dataclasses.replace(a, color=(40, 40, 40)) for a in snapshot.actors], lights=[]
            )
            rendered.append((snapshot, labels, lidar, classes.render(painted, FLAT_LIGHT)))
    static = world["static"]
    cache.close()
    return rig, static, rendered


def test_label_lanes_project_onto_road_pixels(route_frames) -> None:
    rig, static, frames = route_frames
    hits, total = 0, 0
    for snapshot, labels, _, images in frames:
        lanes = labels.points[labels.valid]  # [L, 2, P, 3]
        centres = lanes.mean(axis=1)  # midway between the two edges: the lane centre line
        points = np.concatenate([lanes.reshape(-1, 3), centres.reshape(-1, 3)])
        points = points[np.linalg.norm(points[:, :2], axis=1) < 40.0]
        world = points @ snapshot.ego_to_world[:3, :3].T + snapshot.ego_to_world[:3, 3]
        occluders = _occluders(static, snapshot)
        for camera in rig.cameras:
            uv, depth = project(camera, points)
            inside = (depth > 1.0) & (uv[:, 0] > 1) & (uv[:, 0] < camera.width - 2)
            inside &= (uv[:, 1] > 1) & (uv[:, 1] < camera.height - 2)
            idx = np.nonzero(inside)[0]
            eye = (snapshot.ego_to_world @ camera.extrinsics)[:3, 3]
            idx = idx[_visible(occluders, eye, world[idx])]
            on_road = road_near_pixel(images[camera.name], uv[idx])
            hits, total = hits + int(on_road.sum()), total + len(idx)
    assert total > 500, total
    assert hits / total >= 0.98, f"{hits}/{total} visible label points on road pixels"


def test_lidar_agrees_with_label_z_and_terrain_varies(route_frames) -> None:
    _, _, frames = route_frames
    dz_all, z_world, overhead = [], [], 0
    for snapshot, labels, lidar, _ in frames:
        lanes = labels.points[labels.valid].reshape(-1, 3)
        z_world.extend((lanes @ snapshot.ego_to_world[:3, :3].T + snapshot.ego_to_world[:3, 3])[:, 2])
        lanes = lanes[np.linalg.norm(lanes[:, :2], axis=1) < 40.0]
        ground = lidar[~_near_agents(lidar[:, :2], snapshot)]
        distance, nearest = cKDTree(ground[:, :2]).query(lanes[:, :2])
        close = distance < 0.3
        dz = ground[nearest[close], 2] - lanes[close, 2]
        overhead += int((dz > 2.0).sum())
        dz_all.append(np.abs(dz[dz <= 2.0]))
    dz = np.concatenate(dz_all)
    assert len(dz) > 300 and overhead < 0.02 * len(dz)
    assert np.percentile(dz, 99) < 0.2 and np.median(dz) < 0.05, (np.median(dz), np.percentile(dz, 99), dz.max())
    assert np.ptp(z_world) > 0.3, np.ptp(z_world)
