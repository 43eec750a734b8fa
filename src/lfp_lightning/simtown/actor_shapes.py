"""Shapes of moving things, shared by the cameras and the LiDAR so both sensors see the same solid.

An ``ActorBox`` (vehicle or pedestrian) and a ``LightHead`` are drawn as a few
axis-aligned boxes in their own frame (x along ``yaw``, z up, origin at the
box centre). Each part is ``(offset [3], size [3])`` in metres; the union of
the parts fits inside the actor's ``size`` box, so label footprints
(``ActorBox.footprint``) bound what the sensors see.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from lfp_lightning.simtown.scene import ActorBox
from lfp_lightning.structures import Agent

__all__ = ["LIGHT_HEAD_SIZE", "Part", "actor_parts", "light_head_parts", "part_corners", "pose_of"]

Part = tuple[tuple[float, float, float], tuple[float, float, float]]  # (offset, size), metres

LIGHT_HEAD_SIZE = (0.35, 0.35, 1.0)
"""Housing of a traffic-light head (depth along ``yaw``, width, height), metres."""


def actor_parts(actor: ActorBox) -> dict[str, Part]:
    """Solid parts of a vehicle (``body``, ``cabin``) or a pedestrian (``body``, ``head``)."""
    length, width, height = (float(s) for s in actor.size)
    if actor.kind == Agent.VEHICLE:
        return {
            "body": ((0.0, 0.0, -0.5 * height + 0.275 * height), (length, width, 0.55 * height)),
            "cabin": (
                (-0.05 * length, 0.0, 0.5 * height - 0.225 * height),
                (0.55 * length, 0.92 * width, 0.45 * height),
            ),
        }
    if actor.kind == Agent.PEDESTRIAN:
        return {
            "body": ((0.0, 0.0, -0.5 * height + 0.41 * height), (length, width, 0.82 * height)),
            "head": ((0.0, 0.0, 0.5 * height - 0.09 * height), (0.6 * length, 0.6 * width, 0.18 * height)),
        }
    raise ValueError(f"ActorBox.kind: expected Agent.VEHICLE (1) or Agent.PEDESTRIAN (2), got {actor.kind}")


def light_head_parts() -> dict[str, Part]:
    """The housing of a traffic-light head (the lamps are drawn on its face by the camera only)."""
    return {"housing": ((0.0, 0.0, 0.0), LIGHT_HEAD_SIZE)}


def pose_of(center: NDArray[np.floating] | tuple[float, ...], yaw: float) -> NDArray[np.float64]:
    """``[4, 4]`` local-to-world transform: rotation ``yaw`` about z, translation ``center``."""
    c, s = math.cos(yaw), math.sin(yaw)
    pose = np.eye(4)
    pose[:2, :2] = [[c, -s], [s, c]]
    pose[:3, 3] = np.asarray(center, dtype=np.float64)
    return pose


_UNIT_CORNERS = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])
# 12 outward-wound triangles over the corners above (index = 4*ix + 2*iy + iz)
BOX_FACES = np.array(
    [
        [0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
        [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3],
    ],
    dtype=np.int32,
)  # fmt: skip


def part_corners(pose: NDArray[np.float64], part: Part) -> NDArray[np.float64]:
    """World corners ``[8, 3]`` of one part (ordered as ``BOX_FACES`` expects)."""
    offset, size = part
    local = _UNIT_CORNERS * np.asarray(size) + np.asarray(offset)
    return local @ pose[:3, :3].T + pose[:3, 3]
