"""Spinning LiDAR of SimTown, ray-cast with Embree (``embreex``, the backend of trimesh's fast ray queries).

``LidarSimulator.scan`` fires ``channels × azimuth_steps`` rays (32 × 1024 by
default, beams evenly spaced from ``fov_down_deg`` to ``fov_up_deg``, azimuth
from the sensor's +x counter-clockwise) from the sensor origin
(``LidarSpec.mount``, sensor-to-ego) against two Embree scenes: the static town,
built once, and a small scene of this frame's actors and traffic-light heads
(the same solids the cameras draw, ``actor_shapes``), rebuilt per scan. The
nearer hit wins. Returns within ``max_range_m`` get Gaussian range noise
(``range_noise_m``), a random ``dropout`` share is lost, and intensity is the
surface class's reflectivity times an incidence term,
``r_class * (0.2 + 0.8 |cos θ|)``, clipped to [0, 1].

Output: ``[N, 4]`` float32, x, y, z in the ego frame (metres) and intensity,
ordered by azimuth step then beam (the firing order of a spinning sensor).
The ego itself is not in the scene (a roof LiDAR's self-returns are usually
cropped).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from embreex import rtcore_scene
from embreex.mesh_construction import TriangleMesh
from numpy.typing import NDArray

from lfp_lightning.data.rig import LidarSpec
from lfp_lightning.simtown.actor_shapes import BOX_FACES, actor_parts, light_head_parts, part_corners, pose_of
from lfp_lightning.simtown.scene import SceneSnapshot, StaticMesh, SurfaceClass
from lfp_lightning.structures import Agent

__all__ = ["REFLECTIVITY", "LidarSimulator", "beam_directions"]

REFLECTIVITY: dict[int, float] = {
    SurfaceClass.TERRAIN: 0.25,
    SurfaceClass.ROAD: 0.18,
    SurfaceClass.MARKING: 0.75,
    SurfaceClass.SIDEWALK: 0.30,
    SurfaceClass.BUILDING: 0.40,
    SurfaceClass.TREE: 0.22,
    SurfaceClass.POLE: 0.55,
    SurfaceClass.VEHICLE: 0.60,
    SurfaceClass.PEDESTRIAN: 0.35,
    SurfaceClass.LIGHT: 0.50,
}
"""Diffuse reflectivity per surface class (markings are retro-reflective paint, asphalt is dark)."""

_NO_HIT = np.float32(1e30)


def beam_directions(spec: LidarSpec) -> NDArray[np.float64]:
    """Unit ray directions ``[azimuth_steps * channels, 3]`` in the sensor frame (x fwd, y left, z up)."""
    elevation = np.radians(np.linspace(spec.fov_down_deg, spec.fov_up_deg, spec.channels))
    azimuth = 2.0 * np.pi * np.arange(spec.azimuth_steps) / spec.azimuth_steps
    az, el = np.meshgrid(azimuth, elevation, indexing="ij")  # [A, C]: azimuth-major firing order
    return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1).reshape(-1, 3)


def _embree_scene(vertices: NDArray[np.float32], faces: NDArray[np.int32]) -> rtcore_scene.EmbreeScene:
    scene = rtcore_scene.EmbreeScene()
    TriangleMesh(
        scene=scene, vertices=np.ascontiguousarray(vertices, np.float32), indices=np.ascontiguousarray(faces, np.int32)
    )
    return scene


class LidarSimulator:
    """Ray-cast LiDAR of one town; ``scan(snapshot, rng) -> [N, 4]`` float32 (ego frame, intensity).

    ``reflectivity`` maps ``SurfaceClass`` to a diffuse reflectivity in [0, 1]
    (defaults: ``REFLECTIVITY``).
    """

    def __init__(self, static: StaticMesh, spec: LidarSpec, reflectivity: Mapping[int, float] | None = None) -> None:
        self.spec = spec
        self._reflectivity = np.array([(reflectivity or REFLECTIVITY).get(c, 0.3) for c in range(256)], np.float32)
        vertices = np.asarray(static.vertices, dtype=np.float64)
        # Embree works in float32: cast relative to the town's centre to keep millimetre precision.
        self._origin = (vertices.min(axis=0) + vertices.max(axis=0)) / 2.0 if len(vertices) else np.zeros(3)
        self._static_class = np.asarray(static.face_class, dtype=np.uint8)
        self._static = (
            _embree_scene((vertices - self._origin).astype(np.float32), np.asarray(static.faces, np.int32))
            if static.num_faces
            else None
        )
        self._directions = beam_directions(spec)

    def _dynamic_mesh(
        self, snapshot: SceneSnapshot, sensor_position: NDArray[np.float64]
    ) -> tuple[NDArray[np.float32], NDArray[np.int32], NDArray[np.uint8]]:
        """Boxes of the actors and light heads that a beam can reach (within range plus 10 m)."""
        reach = self.spec.max_range_m + 10.0
        corners, classes = [], []
        for actor in snapshot.actors:
            if np.linalg.norm(np.asarray(actor.center)[:2] - sensor_position[:2]) > reach:
                continue
            pose = pose_of(actor.center, actor.yaw)
            cls = SurfaceClass.VEHICLE if actor.kind == Agent.VEHICLE else SurfaceClass.PEDESTRIAN
            for part in actor_parts(actor).values():
                corners.append(part_corners(pose, part))
                classes.append(cls)
        for head in snapshot.lights:
            if np.linalg.norm(np.asarray(head.position)[:2] - sensor_position[:2]) > reach:
                continue
            pose = pose_of(head.position, head.yaw)
            for part in light_head_parts().values():
                corners.append(part_corners(pose, part))
                classes.append(SurfaceClass.LIGHT)
        if not corners:
            return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int32), np.zeros(0, np.uint8)
        vertices = (np.concatenate(corners) - self._origin).astype(np.float32)
        faces = (BOX_FACES[None] + 8 * np.arange(len(corners))[:, None, None]).reshape(-1, 3).astype(np.int32)
        return vertices, faces, np.repeat(np.array(classes, np.uint8), len(BOX_FACES))

    def _cast(
        self, scene: rtcore_scene.EmbreeScene | None, origins: NDArray[np.float32], directions: NDArray[np.float32]
    ) -> tuple[NDArray[np.float32], NDArray[np.int32], NDArray[np.float32]]:
        n = len(directions)
        if scene is None:
            return np.full(n, _NO_HIT, np.float32), np.full(n, -1, np.int32), np.zeros((n, 3), np.float32)
        hit = scene.run(origins, directions, output=1)
        distance = np.where(hit["primID"] >= 0, hit["tfar"], _NO_HIT).astype(np.float32)
        return distance, hit["primID"], hit["Ng"]

    def scan(self, snapshot: SceneSnapshot, rng: np.random.Generator) -> NDArray[np.float32]:
        """Point cloud ``[N, 4]`` float32 of ``snapshot``: x, y, z in the ego frame (metres), intensity in [0, 1]."""
        ego_to_world = np.asarray(snapshot.ego_to_world, dtype=np.float64)
        if ego_to_world.shape != (4, 4) or not np.isfinite(ego_to_world).all():
            raise ValueError(f"SceneSnapshot.ego_to_world: expected a finite 4x4 matrix, got {ego_to_world.shape}")
        sensor_to_world = ego_to_world @ self.spec.mount
        directions = (self._directions @ sensor_to_world[:3, :3].T).astype(np.float32)
        origins = np.broadcast_to((sensor_to_world[:3, 3] - self._origin).astype(np.float32), directions.shape)
        origins = np.ascontiguousarray(origins)

        distance, prim, normal = self._cast(self._static, origins, directions)
        face_class = np.where(prim >= 0, self._static_class[np.maximum(prim, 0)], 0).astype(np.uint8)
        dyn_vertices, dyn_faces, dyn_class = self._dynamic_mesh(snapshot, sensor_to_world[:3, 3])
        if len(dyn_faces):
            d_distance, d_prim, d_normal = self._cast(_embree_scene(dyn_vertices, dyn_faces), origins, directions)
            nearer = d_distance < distance
            distance = np.where(nearer, d_distance, distance)
            normal = np.where(nearer[:, None], d_normal, normal)
            face_class = np.where(nearer, dyn_class[np.maximum(d_prim, 0)], face_class)

        keep = distance <= self.spec.max_range_m
        keep &= rng.random(len(distance)) >= self.spec.dropout
        distance, normal, face_class = distance[keep], normal[keep], face_class[keep]
        sensor_dirs = self._directions[keep]
        cos_incidence = np.abs(np.einsum("ij,ij->i", normal, directions[keep])) / np.maximum(
            np.linalg.norm(normal, axis=1), 1e-12
        )
        noisy = distance + rng.normal(0.0, self.spec.range_noise_m, len(distance))
        points_sensor = sensor_dirs * noisy[:, None]
        points_ego = points_sensor @ self.spec.mount[:3, :3].T + self.spec.mount[:3, 3]
        intensity = self._reflectivity[face_class] * (0.2 + 0.8 * cos_incidence)
        intensity = np.clip(intensity + rng.normal(0.0, 0.02, len(intensity)), 0.0, 1.0)
        return np.concatenate([points_ego, intensity[:, None]], axis=1).astype(np.float32)
