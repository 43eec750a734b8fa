"""Shapes of moving things, shared by the cameras and the LiDAR so both sensors see the same solids.

An ``ActorBox`` (vehicle or pedestrian) is drawn as a few boxes in its own
frame (x along ``yaw``, z up, origin at the box centre); each part's offset
and size are fixed fractions of the actor's ``size`` (length, width,
height), so the union of the parts fits inside the ``size`` box and the
label footprints (``ActorBox.footprint``) bound what the sensors see. A
``LightHead`` is a housing of ``LIGHT_HEAD_SIZE`` with three lamps on the face
pointing along its ``yaw``. Lamps (vehicle head/tail lamps, signal lamps) are
thin boxes on the solids' faces, drawn by the cameras only.

Everything is vectorised: ``box_corners`` turns ``N`` boxes into world corners
``[N, 8, 3]`` (metres) whose 12 triangles are ``BOX_FACES`` (outward wound).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from lfp_lightning.core.label_classes import Agent, Signal
from lfp_lightning.simtown.scene import ActorBox, LightHead

__all__ = [
    "BOX_FACES",
    "LIGHT_HEAD_SIZE",
    "LIGHT_LAMPS",
    "SOLID_PARTS",
    "VEHICLE_LAMPS",
    "Part",
    "box_corners",
    "light_head_boxes",
    "part_boxes",
]

Part = tuple[tuple[float, float, float], tuple[float, float, float]]  # (offset, size), metres
PartTable = tuple[tuple[str, tuple[float, float, float], tuple[float, float, float]], ...]  # name, fractions

SOLID_PARTS: dict[int, PartTable] = {
    Agent.VEHICLE: (
        ("body", (0.0, 0.0, -0.225), (1.0, 1.0, 0.55)),
        ("cabin", (-0.05, 0.0, 0.275), (0.55, 0.92, 0.45)),
    ),
    Agent.PEDESTRIAN: (
        ("body", (0.0, 0.0, -0.09), (1.0, 1.0, 0.82)),
        ("head", (0.0, 0.0, 0.41), (0.6, 0.6, 0.18)),
    ),
}
"""Solid parts per agent kind: offset and size as fractions of (length, width, height)."""

VEHICLE_LAMPS: PartTable = (
    ("head_l", (0.5, 0.33, -0.12), (0.015, 0.22, 0.1)),
    ("head_r", (0.5, -0.33, -0.12), (0.015, 0.22, 0.1)),
    ("tail_l", (-0.5, 0.33, -0.12), (0.015, 0.22, 0.1)),
    ("tail_r", (-0.5, -0.33, -0.12), (0.015, 0.22, 0.1)),
)
"""Head and tail lamps of a vehicle (camera only), fractions of its size."""

LIGHT_HEAD_SIZE = (0.35, 0.40, 1.15)
"""Housing of a traffic-light head (depth along ``yaw``, width, height), metres: a three-lamp 12-inch head."""

LIGHT_LAMPS: tuple[tuple[Signal, tuple[float, float, float], tuple[float, float, float]], ...] = (
    (Signal.RED, (0.195, 0.0, 0.36), (0.04, 0.30, 0.30)),
    (Signal.YELLOW, (0.195, 0.0, 0.0), (0.04, 0.30, 0.30)),
    (Signal.GREEN, (0.195, 0.0, -0.36), (0.04, 0.30, 0.30)),
)
"""The three lamps of a light head, top to bottom: offset and size in metres."""

# corner index = 4*ix + 2*iy + iz over (-0.5, 0.5)^3; the 12 triangles below are wound outwards
_UNIT_CORNERS = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])
BOX_FACES = np.array(
    [
        [0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
        [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3],
    ],
    dtype=np.int32,
)  # fmt: skip


def box_corners(
    centers: NDArray[np.floating],
    yaws: NDArray[np.floating],
    offsets: NDArray[np.floating],
    sizes: NDArray[np.floating],
) -> NDArray[np.float64]:
    """World corners ``[N, 8, 3]`` of boxes (``offsets``, ``sizes`` ``[N, 3]``, local) in frames
    ``centers [N, 3]``, ``yaws [N]``."""
    local = _UNIT_CORNERS[None] * np.asarray(sizes, np.float64)[:, None] + np.asarray(offsets, np.float64)[:, None]
    c, s = np.cos(yaws)[:, None], np.sin(yaws)[:, None]
    x, y = local[..., 0], local[..., 1]
    rotated = np.stack([c * x - s * y, s * x + c * y, local[..., 2]], axis=-1)
    return rotated + np.asarray(centers, np.float64)[:, None]


def part_boxes(actors: Sequence[ActorBox], table: PartTable) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Corners ``[A * len(table), 8, 3]`` of ``table``'s parts for every actor, and the actor index of each box."""
    if not actors or not table:
        return np.zeros((0, 8, 3)), np.zeros(0, np.int64)
    centers = np.array([a.center for a in actors], np.float64)
    yaws = np.array([a.yaw for a in actors], np.float64)
    sizes = np.array([a.size for a in actors], np.float64)
    offset_fraction = np.array([row[1] for row in table])  # [P, 3]
    size_fraction = np.array([row[2] for row in table])
    count = len(table)
    corners = box_corners(
        np.repeat(centers, count, axis=0),
        np.repeat(yaws, count),
        (sizes[:, None] * offset_fraction[None]).reshape(-1, 3),
        (sizes[:, None] * size_fraction[None]).reshape(-1, 3),
    )
    return corners, np.repeat(np.arange(len(actors)), count)


def light_head_boxes(heads: Sequence[LightHead], lamps: bool = False) -> NDArray[np.float64]:
    """Corners of each head's housing ``[H, 8, 3]``, or with ``lamps`` of its three lamps ``[H * 3, 8, 3]``."""
    if not heads:
        return np.zeros((0, 8, 3))
    parts = [(offset, size) for _, offset, size in LIGHT_LAMPS] if lamps else [((0.0, 0.0, 0.0), LIGHT_HEAD_SIZE)]
    count = len(parts)
    centers = np.repeat(np.array([h.position for h in heads], np.float64), count, axis=0)
    yaws = np.repeat(np.array([h.yaw for h in heads], np.float64), count)
    offsets = np.tile(np.array([p[0] for p in parts], np.float64), (len(heads), 1))
    sizes = np.tile(np.array([p[1] for p in parts], np.float64), (len(heads), 1))
    return box_corners(centers, yaws, offsets, sizes)
