"""Polyline geometry used by the interpreter, the controller and the driving proxy.

All functions take numpy arrays in metres (ego or world frame, only the first
two columns — the horizontal x/y plane — are used for distances) and accept
polylines of any length, including a single point and an empty polyline,
which ``core.lanes`` (resampling labels) does not need to handle.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["cumulative_length", "point_at_arc_length", "project_to_polyline", "sample_by_spacing"]

Array = NDArray[np.float64]


def _as_line(line: ArrayLike, name: str) -> Array:
    array = np.asarray(line, dtype=np.float64)
    if array.ndim != 2 or array.shape[1] < 2:
        raise ValueError(f"{name}: expected a polyline of shape [K, 2] or [K, 3], got {list(array.shape)}")
    return array


def cumulative_length(line: ArrayLike, planar: bool = True) -> Array:
    """Arc length ``[K]`` (metres) at every vertex of ``line [K, D]``, from 0 at the first; ``[]`` for an empty
    line. ``planar``: along the horizontal x/y plane; else over all ``D`` columns (3-D length on slopes). The
    package's one arc-length derivation."""
    array = _as_line(line, "cumulative_length")
    if array.shape[0] == 0:
        return np.zeros(0)
    steps = np.linalg.norm(np.diff(array[:, :2] if planar else array, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(steps)])


def project_to_polyline(points: ArrayLike, line: ArrayLike) -> tuple[Array, Array]:
    """Horizontal distance ``[M]`` from each of ``points [M, D]`` to ``line [K, D]`` and the arc length ``[M]``
    of the nearest point on the line.

    The nearest point is searched on every segment (clamped projection); for
    ``K == 1`` it is the single vertex. Raises ``ValueError`` for an empty line.
    """
    query = _as_line(points, "project_to_polyline(points)")[:, :2]
    vertices = _as_line(line, "project_to_polyline(line)")[:, :2]
    if vertices.shape[0] == 0:
        raise ValueError("project_to_polyline: the polyline is empty")
    if vertices.shape[0] == 1:
        return np.linalg.norm(query - vertices[0], axis=1), np.zeros(query.shape[0])
    start, seg = vertices[:-1], np.diff(vertices, axis=0)  # [S, 2]
    seg_len2 = (seg**2).sum(axis=1)
    rel = query[:, None, :] - start[None, :, :]  # [M, S, 2]
    t = np.where(seg_len2 > 0, (rel * seg[None]).sum(-1) / np.maximum(seg_len2, 1e-12), 0.0)
    t = np.clip(t, 0.0, 1.0)
    nearest = start[None] + t[..., None] * seg[None]
    dist = np.linalg.norm(query[:, None, :] - nearest, axis=-1)  # [M, S]
    best = np.argmin(dist, axis=1)
    rows = np.arange(query.shape[0])
    cum = cumulative_length(vertices)
    arc = cum[best] + t[rows, best] * np.sqrt(seg_len2[best])
    return dist[rows, best], arc


def point_at_arc_length(line: ArrayLike, s: float) -> Array:
    """The point ``[D]`` at arc length ``s`` (clamped to ``[0, length]``) along ``line [K, D]`` (K >= 1)."""
    array = _as_line(line, "point_at_arc_length")
    if array.shape[0] == 0:
        raise ValueError("point_at_arc_length: the polyline is empty")
    cum = cumulative_length(array)
    query = float(np.clip(s, 0.0, cum[-1]))
    return np.array([np.interp(query, cum, array[:, k]) for k in range(array.shape[1])])


def sample_by_spacing(line: ArrayLike, spacing: float) -> Array:
    """Points at arc lengths ``0, spacing, 2·spacing, ... < length`` plus the end point.

    A single-point (or zero-length) line gives that one point; an empty line
    gives ``[0, D]``. Used to measure shares of a path by length.
    """
    if spacing <= 0:
        raise ValueError(f"sample_by_spacing: spacing must be > 0 m, got {spacing}")
    array = _as_line(line, "sample_by_spacing")
    if array.shape[0] <= 1:
        return array.copy()
    cum = cumulative_length(array)
    if cum[-1] <= 0:
        return array[:1].copy()
    s = np.concatenate([np.arange(0.0, cum[-1], spacing), [cum[-1]]])
    return np.stack([np.interp(s, cum, array[:, k]) for k in range(array.shape[1])], axis=1)
