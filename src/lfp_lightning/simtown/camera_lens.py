"""Panda3D lenses and matrices for SimTown's pinhole cameras (OpenCV conventions, ``lfp_lightning.data.rig``).

A point ``p_cam`` (OpenCV camera axes: x right, y down, z forward, metres) is
drawn at the pixel whose centre is ``K p_cam / z``, pixel ``(u, v)`` having
its centre at integer ``(u, v)``; ``CV_FROM_PANDA`` maps Panda3D camera axes
(x right, y forward, z up) to OpenCV's. ``decal_depth_offset`` sizes the depth
offset that keeps road decals above the ground in tinydisplay's depth buffer.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray
from panda3d.core import LMatrix4f, PerspectiveLens

from lfp_lightning.data.rig import CameraSpec, SensorRig

__all__ = ["CV_FROM_PANDA", "DEPTH_UNITS", "decal_depth_offset", "panda_lens_for", "panda_mat"]

# OpenCV camera axes (x right, y down, z fwd) from Panda3D camera axes (x right, y fwd, z up): p_cv = M p_panda.
CV_FROM_PANDA = np.array([[1, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, 0], [0, 0, 0, 1]], dtype=np.float64)
DEPTH_UNITS = 65536  # tinydisplay's depth offset unit: 1/65536 of the depth range


def panda_mat(matrix: NDArray[np.float64]) -> LMatrix4f:
    """Panda3D stores row-vector matrices: the transpose of our column-vector 4×4."""
    return LMatrix4f(*np.asarray(matrix, dtype=np.float64).T.reshape(-1).tolist())


# tinydisplay's coverage rule fills about one extra pixel row and column on the top-left of each polygon, so
# rendered shapes sit ~0.25 px up-left of the exact projection (measured on squares of 4-32 px, both axes).
_RASTER_SHIFT_PX = 0.25


def panda_lens_for(camera: CameraSpec, near_m: float, far_m: float) -> PerspectiveLens:
    """A Panda3D lens whose projection equals the pinhole ``K`` of ``camera`` (OpenCV pixel centres).

    Film units are "metres at unit depth": film size ``(W/fx, H/fy)``, focal
    length 1, and a film offset that moves the image centre onto
    ``(cx + 0.5, cy + 0.5)`` in Panda's continuous pixel coordinates (plus
    ``_RASTER_SHIFT_PX``, which cancels the rasteriser's fill bias).
    """
    k = camera.intrinsics
    if abs(k[0, 1]) > 1e-9 or abs(k[1, 0]) > 1e-9 or abs(k[2, 0]) > 1e-9 or abs(k[2, 1]) > 1e-9 or k[2, 2] != 1.0:
        raise ValueError(f"camera {camera.name!r} intrinsics: expected a skew-free pinhole K, got {k.tolist()}")
    fx, fy, cx, cy = float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2])
    if fx <= 0 or fy <= 0:
        raise ValueError(f"camera {camera.name!r} intrinsics: focal lengths must be positive, got fx={fx} fy={fy}")
    u0, v0 = cx + 0.5 + _RASTER_SHIFT_PX, cy + 0.5 + _RASTER_SHIFT_PX  # continuous pixel coords of the axis
    lens = PerspectiveLens()
    lens.set_film_size(camera.width / fx, camera.height / fy)
    lens.set_focal_length(1.0)
    lens.set_film_offset((camera.width / 2.0 - u0) / fx, (v0 - camera.height / 2.0) / fy)
    lens.set_near_far(near_m, far_m)
    return lens


def decal_depth_offset(rig: SensorRig, near_m: float) -> int:
    """Depth-buffer units worth one pixel of vertex snapping on the ground, for the lowest, widest camera."""
    height = min(max(float(c.extrinsics[2, 3]), 0.3) for c in rig.cameras)
    focal = min(float(c.intrinsics[1, 1]) for c in rig.cameras)
    return max(1, math.ceil(DEPTH_UNITS * near_m / (focal * height)))
