"""Spinning LiDAR of SimTown, ray-cast with Embree (``embreex``, the backend of trimesh's fast ray queries).

``LidarSimulator.scan`` fires ``channels × azimuth_steps`` rays (32 × 1024 by
default, beams evenly spaced from ``fov_down_deg`` to ``fov_up_deg``, azimuth
from the sensor's +x counter-clockwise) from the sensor origin
(``LidarSpec.mount``, sensor-to-ego) against two Embree scenes: the static town,
built once, and a small scene of this frame's actors and traffic-light heads
(the same solids the cameras draw, ``actor_shapes``), rebuilt per scan. The
nearer hit wins; rays end one metre past ``max_range_m``, so that Embree does
not search beyond what the sensor can return. Returns within ``max_range_m`` get Gaussian range noise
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
from numpy.typing import NDArray

from lfp_lightning.core.extras import missing_extra
from lfp_lightning.core.label_classes import Agent
from lfp_lightning.data.rig import LidarSpec
from lfp_lightning.simtown.actor_shapes import BOX_FACES, SOLID_PARTS, light_head_boxes, part_boxes
from lfp_lightning.simtown.scene import SceneSnapshot, StaticMesh, SurfaceClass, planar_within

try:
    from embreex import rtcore, rtcore_scene
    from embreex.mesh_construction import TriangleMesh
except ImportError as err:  # a core install: lfp_lightning without the simtown extra
    raise missing_extra("simtown", err) from err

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


def _embree_scene(
    vertices: NDArray[np.float32], faces: NDArray[np.int32], device: rtcore.EmbreeDevice
) -> rtcore_scene.EmbreeScene:
    scene = rtcore_scene.EmbreeScene(device)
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
        self._device = rtcore.EmbreeDevice()  # one device for the static and every per-scan scene
        self._static = (
            _embree_scene(
                (vertices - self._origin).astype(np.float32), np.asarray(static.faces, np.int32), self._device
            )
            if static.num_faces
            else None
        )
        # Rays end a metre past the range: Embree then skips what lies beyond, and every return within range
        # is the same nearest hit as with unbounded rays (what lies further is dropped as out of range anyway).
        self._ray_length = float(spec.max_range_m) + 1.0
        directions = beam_directions(spec)  # sensor frame
        self._directions32 = directions.astype(np.float32)
        self._ego_directions = (directions @ spec.mount[:3, :3].T).astype(np.float32)
        self._mount_origin = spec.mount[:3, 3].astype(np.float32)

    def _dynamic_mesh(
        self, snapshot: SceneSnapshot, sensor_position: NDArray[np.float64]
    ) -> tuple[NDArray[np.float32], NDArray[np.int32], NDArray[np.uint8]]:
        """Boxes of the actors and light heads that a beam can reach (within range plus 10 m)."""
        reach = self.spec.max_range_m + 10.0
        actor_near = planar_within([a.center for a in snapshot.actors], sensor_position, reach)
        head_near = planar_within([h.position for h in snapshot.lights], sensor_position, reach)
        corners, classes = [], []
        for kind, surface in ((Agent.VEHICLE, SurfaceClass.VEHICLE), (Agent.PEDESTRIAN, SurfaceClass.PEDESTRIAN)):
            actors = [a for a, near in zip(snapshot.actors, actor_near, strict=True) if near and a.kind == kind]
            boxes, _ = part_boxes(actors, SOLID_PARTS[kind])
            corners.append(boxes)
            classes.append(np.full(len(boxes), surface, np.uint8))
        housings = light_head_boxes([h for h, near in zip(snapshot.lights, head_near, strict=True) if near])
        corners.append(housings)
        classes.append(np.full(len(housings), SurfaceClass.LIGHT, np.uint8))
        all_corners = np.concatenate(corners)
        if not len(all_corners):
            return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int32), np.zeros(0, np.uint8)
        vertices = (all_corners.reshape(-1, 3) - self._origin).astype(np.float32)
        faces = (BOX_FACES[None] + 8 * np.arange(len(all_corners))[:, None, None]).reshape(-1, 3).astype(np.int32)
        return vertices, faces, np.repeat(np.concatenate(classes), len(BOX_FACES))

    def _cast(
        self, scene: rtcore_scene.EmbreeScene | None, origins: NDArray[np.float32], directions: NDArray[np.float32]
    ) -> tuple[NDArray[np.float32], NDArray[np.int32], NDArray[np.float32]]:
        n = len(directions)
        if scene is None:
            return np.full(n, _NO_HIT, np.float32), np.full(n, -1, np.int32), np.zeros((n, 3), np.float32)
        hit = scene.run(origins, directions, dists=self._ray_length, output=1)
        distance = np.where(hit["primID"] >= 0, hit["tfar"], _NO_HIT).astype(np.float32)
        return distance, hit["primID"], np.array(hit["Ng"], dtype=np.float32)

    def _rays_toward(self, corners: NDArray[np.float32], sensor_to_world: NDArray[np.float64]) -> NDArray[np.int64]:
        """Indices of the beams whose azimuth can meet one of the boxes ``corners [M, 8, 3]`` (world minus
        the town origin): all channels of the azimuth steps inside each box's azimuth interval seen from the
        sensor, one step of margin either side. A convex box seen from outside its footprint spans less than
        half a turn, bounded by its corners' azimuths; a box around or over the sensor (a corner 90 degrees
        or more from the box centre's azimuth, or within 0.5 m of the sensor's vertical axis) takes every
        beam. The other beams cannot hit a box, so casting only these gives the same scan."""
        spec = self.spec
        world_to_sensor = np.linalg.inv(sensor_to_world)
        local = corners.astype(np.float64) + self._origin - sensor_to_world[:3, 3]
        local = local @ world_to_sensor[:3, :3].T  # [M, 8, 3] in the sensor frame
        azimuth = np.arctan2(local[..., 1], local[..., 0])
        centre = np.arctan2(local[..., 1].mean(axis=1), local[..., 0].mean(axis=1))
        deviation = (azimuth - centre[:, None] + np.pi) % (2.0 * np.pi) - np.pi  # [M, 8] in [-pi, pi)
        around = (np.abs(deviation).max(axis=1) >= np.pi / 2) | (
            np.hypot(local[..., 0], local[..., 1]).min(axis=1) < 0.5
        )
        if around.any():
            return np.arange(spec.azimuth_steps * spec.channels)
        step = 2.0 * np.pi / spec.azimuth_steps
        first = np.floor((centre + deviation.min(axis=1)) / step).astype(np.int64) - 1
        last = np.ceil((centre + deviation.max(axis=1)) / step).astype(np.int64) + 1
        hit = np.zeros(spec.azimuth_steps, bool)
        for lo, hi in zip(first.tolist(), last.tolist(), strict=True):
            hit[np.arange(lo, hi + 1) % spec.azimuth_steps] = True
        steps = np.flatnonzero(hit)
        return (steps[:, None] * spec.channels + np.arange(spec.channels)).ravel()

    def scan(self, snapshot: SceneSnapshot, rng: np.random.Generator) -> NDArray[np.float32]:
        """Point cloud ``[N, 4]`` float32 of ``snapshot``: x, y, z in the ego frame (metres), intensity in [0, 1]."""
        ego_to_world = np.asarray(snapshot.ego_to_world, dtype=np.float64)
        if ego_to_world.shape != (4, 4) or not np.isfinite(ego_to_world).all():
            raise ValueError(f"SceneSnapshot.ego_to_world: expected a finite 4x4 matrix, got {ego_to_world.shape}")
        unknown = sorted({int(a.kind) for a in snapshot.actors} - set(SOLID_PARTS))
        if unknown:
            raise ValueError(f"SceneSnapshot.actors: kind must be Agent.VEHICLE or PEDESTRIAN, got {unknown}")
        sensor_to_world = ego_to_world @ self.spec.mount
        directions = self._directions32 @ sensor_to_world[:3, :3].T.astype(np.float32)  # world frame
        origins = np.ascontiguousarray(
            np.broadcast_to((sensor_to_world[:3, 3] - self._origin).astype(np.float32), directions.shape)
        )
        distance, prim, normal = self._cast(self._static, origins, directions)
        face_class = self._static_class[np.maximum(prim, 0)]
        dyn_vertices, dyn_faces, dyn_class = self._dynamic_mesh(snapshot, sensor_to_world[:3, 3])
        rays = self._rays_toward(dyn_vertices.reshape(-1, 8, 3), sensor_to_world) if len(dyn_faces) else None
        if rays is not None and len(rays):
            scene = _embree_scene(dyn_vertices, dyn_faces, self._device)
            d_distance, d_prim, d_normal = self._cast(scene, origins[rays], directions[rays])
            nearer = np.flatnonzero(d_distance < distance[rays])
            d_distance, d_prim, d_normal, nearer = d_distance[nearer], d_prim[nearer], d_normal[nearer], rays[nearer]
            distance[nearer] = d_distance
            normal[nearer] = d_normal
            face_class[nearer] = dyn_class[d_prim]

        in_range = distance <= self.spec.max_range_m
        kept = np.flatnonzero(in_range & (rng.random(len(distance), dtype=np.float32) >= self.spec.dropout))
        normal, face_class = normal[kept], face_class[kept]
        cos_incidence = np.abs(np.einsum("ij,ij->i", normal, directions[kept])) / np.maximum(
            np.sqrt(np.einsum("ij,ij->i", normal, normal)), np.float32(1e-12)
        )
        noise = rng.standard_normal((2, len(kept)), dtype=np.float32)
        out = np.empty((len(kept), 4), np.float32)
        out[:, :3] = self._ego_directions[kept] * (distance[kept] + self.spec.range_noise_m * noise[0])[:, None]
        out[:, :3] += self._mount_origin
        intensity = self._reflectivity[face_class] * (0.2 + 0.8 * cos_incidence) + 0.02 * noise[1]
        out[:, 3] = np.clip(intensity, 0.0, 1.0)
        return out
