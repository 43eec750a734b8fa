"""Scene snapshot types shared by the SimTown world and its sensors.

World frame: SUMO's network frame (x east, y north, metres) with z up, z being
the terrain height plus any SUMO z (``towns.Town.lift``). The static world is a
coloured triangle mesh (``StaticMesh``) built once per town; everything that
moves is a ``SceneSnapshot`` taken at one instant.

Ego frame (labels, LiDAR, camera extrinsics; docs/dataset_format.md): origin on the terrain
directly below the centre of the ego vehicle's footprint, x forward, y left,
z up, rotated by the ego's yaw only (gravity-aligned), so a label's z is the
true height relative to the ground under the ego.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "ActorBox",
    "LightHead",
    "SceneSnapshot",
    "StaticMesh",
    "SurfaceClass",
    "planar_within",
    "pose_matrix",
    "world_to_ego_points",
]


class SurfaceClass(enum.IntEnum):
    """Semantic class of a mesh face (cameras colour it, LiDAR sets intensity by it)."""

    TERRAIN = 0
    ROAD = 1
    MARKING = 2
    SIDEWALK = 3
    BUILDING = 4
    TREE = 5
    POLE = 6
    VEHICLE = 7
    PEDESTRIAN = 8
    LIGHT = 9


@dataclass
class StaticMesh:
    """Static triangle mesh of a town in the world frame (metres)."""

    vertices: NDArray[np.float32]  # [V, 3]
    faces: NDArray[np.int32]  # [F, 3] vertex indices
    face_colors: NDArray[np.uint8]  # [F, 3] albedo RGB
    face_class: NDArray[np.uint8]  # [F] SurfaceClass

    def __post_init__(self) -> None:
        v, f = self.vertices.shape[0], self.faces.shape[0]
        if self.vertices.ndim != 2 or self.vertices.shape[1] != 3:
            raise ValueError(f"StaticMesh.vertices: expected [V, 3], got {list(self.vertices.shape)}")
        if self.faces.ndim != 2 or self.faces.shape[1] != 3:
            raise ValueError(f"StaticMesh.faces: expected [F, 3], got {list(self.faces.shape)}")
        if self.face_colors.shape != (f, 3) or self.face_class.shape != (f,):
            raise ValueError(
                f"StaticMesh: face_colors {list(self.face_colors.shape)} / face_class {list(self.face_class.shape)}"
                f" must be [{f}, 3] / [{f}]"
            )
        if f and (self.faces.min() < 0 or self.faces.max() >= v):
            raise ValueError(
                f"StaticMesh.faces: indices must lie in [0, {v}), got [{self.faces.min()}, {self.faces.max()}]"
            )

    @property
    def num_faces(self) -> int:
        return int(self.faces.shape[0])


@dataclass
class ActorBox:
    """One vehicle or pedestrian as an oriented box in the world frame."""

    kind: int  # structures.Agent.VEHICLE or Agent.PEDESTRIAN
    center: NDArray[np.float64]  # [3] box centre, metres (z = centre height)
    yaw: float  # radians, CCW from +x
    size: NDArray[np.float64]  # [3] length, width, height, metres
    color: tuple[int, int, int]

    def footprint(self) -> NDArray[np.float64]:
        """Corners ``[4, 2]`` (world x, y) of the box's ground rectangle, counter-clockwise."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        half_l, half_w = self.size[0] / 2.0, self.size[1] / 2.0
        local = np.array([[half_l, half_w], [-half_l, half_w], [-half_l, -half_w], [half_l, -half_w]])
        rot = np.array([[c, -s], [s, c]])
        return local @ rot.T + self.center[:2]


@dataclass
class LightHead:
    """One traffic-light head in the world frame."""

    position: NDArray[np.float64]  # [3] centre of the head, metres
    yaw: float  # direction the lamps face, radians CCW from +x
    state: int  # structures.Signal.RED / YELLOW / GREEN (NONE when switched off)


@dataclass
class SceneSnapshot:
    """Everything dynamic at one instant (see module docstring for the ego frame)."""

    time_s: float
    ego_to_world: NDArray[np.float64]  # [4, 4] yaw-only rotation + translation
    actors: list[ActorBox]  # excluding the ego
    lights: list[LightHead]
    ego_box: ActorBox


def pose_matrix(x: float, y: float, z: float, yaw: float) -> NDArray[np.float64]:
    """``[4, 4]`` transform with a rotation of ``yaw`` (radians) about z and a translation."""
    c, s = math.cos(yaw), math.sin(yaw)
    matrix = np.eye(4)
    matrix[:2, :2] = [[c, -s], [s, c]]
    matrix[:3, 3] = (x, y, z)
    return matrix


def world_to_ego_points(ego_to_world: NDArray[np.float64], points: NDArray[np.float64]) -> NDArray[np.float64]:
    """Map world points ``[..., 3]`` into the ego frame (metres)."""
    rot, trans = ego_to_world[:3, :3], ego_to_world[:3, 3]
    return (np.asarray(points, dtype=np.float64) - trans) @ rot


def planar_within(
    positions: list[NDArray[np.float64]], centre: NDArray[np.float64], radius: float
) -> NDArray[np.bool_]:
    """Mask ``[N]``: which of the world ``positions`` (each ``[>=2]``, metres) lie within ``radius`` metres of
    ``centre`` (``[>=2]``) in the ground plane (boundary included)."""
    if not positions:
        return np.zeros(0, dtype=bool)
    xy = np.array([position[:2] for position in positions], dtype=np.float64)
    return np.asarray(np.hypot(xy[:, 0] - centre[0], xy[:, 1] - centre[1]) <= radius)
