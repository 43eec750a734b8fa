"""Panda3D geometry for the camera renderer: triangle meshes, the sky dome and per-frame actor layers.

Vertices are world metres (x east, y north, z up) as float32 with flat
normals and one RGBA8 colour per vertex; triangles are unshared.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
from numpy.typing import NDArray
from panda3d.core import (
    Geom,
    GeomEnums,
    GeomNode,
    GeomTriangles,
    GeomVertexArrayFormat,
    GeomVertexData,
    GeomVertexFormat,
    InternalName,
    NodePath,
)

from lfp_lightning.simtown.actor_shapes import BOX_FACES

__all__ = [
    "VERTEX_RECORD",
    "DynamicLayer",
    "records_geom",
    "sky_dome",
    "triangle_geom",
    "triangle_node",
    "triangle_records",
]


@functools.cache
def _vertex_format() -> GeomVertexFormat:
    """The one vertex layout (position, normal, RGBA8), registered once a process."""
    array = GeomVertexArrayFormat()
    array.add_column(InternalName.get_vertex(), 3, GeomEnums.NT_float32, GeomEnums.C_point)
    array.add_column(InternalName.get_normal(), 3, GeomEnums.NT_float32, GeomEnums.C_normal)
    array.add_column(InternalName.get_color(), 4, GeomEnums.NT_uint8, GeomEnums.C_color)
    return GeomVertexFormat.register_format(GeomVertexFormat(array))


VERTEX_RECORD = np.dtype([("p", "<f4", 3), ("n", "<f4", 3), ("c", "u1", 4)])
"""One vertex in ``_vertex_format``'s byte layout: position, normal (float32), RGBA8."""


def triangle_records(
    corners: NDArray[np.floating[Any]], colors: NDArray[np.uint8], normals_up: bool
) -> NDArray[np.void]:
    """Vertex records ``[3F]`` (``VERTEX_RECORD``) of unshared triangles: ``corners [F,3,3]`` metres, ``colors
    [F,3]`` per face (or ``[F,3,3]`` per corner), flat normals (turned upwards when ``normals_up``: ground is lit
    from above whatever its winding). Row ``3f + k`` is corner ``k`` of face ``f``, so any run of whole faces
    slices out as the records of those faces alone."""
    corners = np.asarray(corners, dtype=np.float32)
    u, v = corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]
    # np.cross's own products and differences, without its per-call axis handling
    normals = np.stack(
        [
            u[:, 1] * v[:, 2] - u[:, 2] * v[:, 1],
            u[:, 2] * v[:, 0] - u[:, 0] * v[:, 2],
            u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0],
        ],
        axis=1,
    )
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    if normals_up:
        normals[normals[:, 2] < 0] *= -1.0
    record = np.zeros(corners.shape[0] * 3, dtype=VERTEX_RECORD)
    record["p"] = corners.reshape(-1, 3)
    record["n"] = np.repeat(normals, 3, axis=0)
    record["c"][:, :3] = colors.reshape(-1, 3) if colors.ndim == 3 else np.repeat(colors, 3, axis=0)
    record["c"][:, 3] = 255
    return record


def records_geom(record: NDArray[np.void]) -> Geom:
    """A Geom of the unshared triangles whose vertices are ``record [3F]`` (``triangle_records``)."""
    count = len(record)
    vdata = GeomVertexData("triangles", _vertex_format(), Geom.UH_static)
    vdata.unclean_set_num_rows(count)
    view = memoryview(vdata.modify_array(0)).cast("B")  # type: ignore[arg-type]
    view[:] = record.tobytes()
    triangles = GeomTriangles(Geom.UH_static)
    triangles.add_consecutive_vertices(0, count)
    geom = Geom(vdata)
    geom.add_primitive(triangles)
    return geom


def triangle_geom(corners: NDArray[np.floating[Any]], colors: NDArray[np.uint8], normals_up: bool) -> Geom:
    """A Geom of unshared triangles (``triangle_records`` of the arguments)."""
    return records_geom(triangle_records(corners, colors, normals_up))


def triangle_node(
    name: str, corners: NDArray[np.floating[Any]], colors: NDArray[np.uint8], *, normals_up: bool = True
) -> GeomNode:
    """A GeomNode named ``name`` holding ``triangle_geom(corners, colors, normals_up)``."""
    node = GeomNode(name)
    node.add_geom(triangle_geom(corners, colors, normals_up))
    return node


def sky_dome(
    radius: float, zenith: tuple[float, ...], horizon: tuple[float, ...], ground: NDArray[np.float64]
) -> GeomNode:
    """Low-poly sphere, colour from horizon (elevation 0) to zenith; below the horizon it fades into
    ``ground`` (hazy distant terrain beyond the far plane)."""
    elevations = np.radians(np.array([-90, -5, 0, 5, 12, 25, 45, 70, 90], dtype=np.float64))
    azimuths = np.radians(np.arange(0, 361, 20, dtype=np.float64))
    el, az = np.meshgrid(elevations, azimuths, indexing="ij")
    points = radius * np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1)
    t = np.clip(np.sin(el), 0.0, 1.0) ** 0.6
    color = (1 - t)[..., None] * np.array(horizon) + t[..., None] * np.array(zenith)
    color[el < 0] = 0.3 * np.array(horizon) + 0.7 * ground
    rows, cols = el.shape
    quads = [
        (r * cols + c, r * cols + c + 1, (r + 1) * cols + c + 1, (r + 1) * cols + c)
        for r in range(rows - 1)
        for c in range(cols - 1)
    ]
    tris = np.array([[a, b, c] for a, b, c, d in quads] + [[a, c, d] for a, b, c, d in quads])
    flat_pts, flat_col = points.reshape(-1, 3), (np.clip(color, 0, 1) * 255).astype(np.uint8).reshape(-1, 3)
    return triangle_node("sky", flat_pts[tris].astype(np.float32), flat_col[tris])


class DynamicLayer:
    """One GeomNode rebuilt every frame from boxes ``[B, 8, 3]`` (world) with a colour ``[B, 3]`` each."""

    def __init__(self, parent: NodePath, name: str, lit: bool, draw_order: int) -> None:
        self._node = GeomNode(name)
        self.path = parent.attach_new_node(self._node)
        self.path.set_bin("fixed", draw_order)
        if not lit:
            self.path.set_light_off(1)  # lamps glow: their colour is their radiance

    def update(self, corners: NDArray[np.float64], colors: NDArray[np.uint8]) -> None:
        self._node.remove_all_geoms()
        if len(corners):
            triangles = corners[:, BOX_FACES].reshape(-1, 3, 3)
            self._node.add_geom(triangle_geom(triangles, np.repeat(colors, len(BOX_FACES), axis=0), False))
