"""Lane geometry helpers: equal-arc-length resampling and double-edge edges.

A lane is given as a centre line ``[M, 3]`` (metres) and a width (metres);
the double-edge stores its left and right edges as ``N_p/2`` points each,
at equal arc length, ordered along the centre line (docs/dataset_format.md).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lfp_lightning.core.polyline import cumulative_length

__all__ = ["arc_length", "centerline_to_edges", "interpolate_at", "resample_polyline"]


def _as_polyline(points: ArrayLike, name: str) -> NDArray[np.float64]:
    line = np.asarray(points, dtype=np.float64)
    if line.ndim != 2 or line.shape[1] not in (2, 3):
        raise ValueError(f"{name}: expected a polyline of shape [M, 3] (or [M, 2]), got {list(line.shape)}")
    if line.shape[0] < 2:
        raise ValueError(f"{name}: a polyline needs at least 2 points, got {line.shape[0]}")
    if not np.isfinite(line).all():
        raise ValueError(f"{name}: contains NaN or inf")
    return line


def arc_length(points: ArrayLike) -> NDArray[np.float64]:
    """Cumulative arc length ``[M]`` (metres) of a polyline ``[M, D]``, starting at 0."""
    return cumulative_length(_as_polyline(points, "arc_length"), planar=False)


def interpolate_at(points: ArrayLike, s: ArrayLike) -> NDArray[np.float64]:
    """Points ``[K, D]`` at arc lengths ``s [K]`` (clamped to the polyline's length)."""
    line = _as_polyline(points, "interpolate_at")
    return _interpolate(line, arc_length(line), np.asarray(s, dtype=np.float64))


def _interpolate(line: NDArray[np.float64], cum: NDArray[np.float64], s: NDArray[np.float64]) -> NDArray[np.float64]:
    """``interpolate_at`` for a checked polyline with its cumulative arc length ``cum``."""
    query = np.clip(s, 0.0, cum[-1])
    return np.stack([np.interp(query, cum, line[:, k]) for k in range(line.shape[1])], axis=1)


def resample_polyline(points: ArrayLike, num: int) -> NDArray[np.float64]:
    """``num`` points ``[num, D]`` at equal arc length from the first to the last point."""
    if num < 2:
        raise ValueError(f"resample_polyline: num must be >= 2, got {num}")
    line = _as_polyline(points, "resample_polyline")
    total = arc_length(line)[-1]
    if total <= 0:
        raise ValueError("resample_polyline: polyline has zero length")
    return interpolate_at(line, np.linspace(0.0, total, num))


def _tangents(
    line: NDArray[np.float64], cum: NDArray[np.float64], s: NDArray[np.float64], h: float
) -> NDArray[np.float64]:
    """Horizontal tangent directions ``[K, 2]`` (unnormalised) at arc lengths ``s``.

    Central differences inside; second-order one-sided differences within
    ``h`` of either end, so end points get the true end direction.
    """
    total = cum[-1]
    start, end = s - h < 0, s + h > total
    one_sided = bool(start.any() or end.any())
    offsets = np.array([h, -h, 0.0, 2 * h, -2 * h] if one_sided else [h, -h])
    # every offset in one interpolation per axis: points [len(offsets), K, 2]
    at = _interpolate(line[:, :2], cum, (s[None, :] + offsets[:, None]).ravel()).reshape(len(offsets), -1, 2)
    ahead, behind = at[0], at[1]
    tangent = ahead - behind
    if one_sided:
        here, ahead2, behind2 = at[2], at[3], at[4]
        tangent[start] = (-3 * here[start] + 4 * ahead[start] - ahead2[start]) / 2
        tangent[end] = (3 * here[end] - 4 * behind[end] + behind2[end]) / 2
    return tangent


def centerline_to_edges(
    centerline: ArrayLike, width: float | ArrayLike, num: int
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Left and right edges ``([num, 3], [num, 3])`` of a lane.

    The centre line is resampled at ``num`` equal arc-length stations; each
    edge point is offset by ``width / 2`` along the horizontal normal (left =
    +normal, with y to the left of the direction of travel); z follows the
    centre line. ``width`` is a scalar or one value per centre-line vertex
    (interpolated along the arc). For constant curvature the edge points are
    also at equal arc length along each edge.
    """
    if num < 1:
        raise ValueError(f"centerline_to_edges: num must be >= 1, got {num}")
    line = _as_polyline(centerline, "centerline_to_edges")
    if line.shape[1] == 2:
        line = np.concatenate([line, np.zeros((line.shape[0], 1))], axis=1)
    cum = arc_length(line)
    total = cum[-1]
    if total <= 0:
        raise ValueError("centerline_to_edges: centre line has zero length")
    widths = np.broadcast_to(np.asarray(width, dtype=np.float64), (line.shape[0],))
    if not np.isfinite(widths).all() or (widths <= 0).any():
        raise ValueError(f"centerline_to_edges: width must be finite and > 0, got {np.asarray(width)}")
    s = np.linspace(0.0, total, num)
    centre = _interpolate(line, cum, s)
    tangent = _tangents(line, cum, s, h=min(0.25, total / (4 * num)))
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    normal = np.stack([-tangent[:, 1], tangent[:, 0], np.zeros(num)], axis=1)
    half = (np.interp(s, cum, widths) / 2.0)[:, None]
    return centre + half * normal, centre - half * normal
