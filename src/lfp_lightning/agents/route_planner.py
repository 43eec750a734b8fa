"""Global plan → next target point, as public CARLA agents do (TransFuser's ``RoutePlanner``, LBC).

The leaderboard hands an agent its route as a dense list of GNSS points (and
world transforms) with road options; like ``AutonomousAgent.set_global_plan``
the plan is first downsampled (``downsample_route``: a point every
``sample_m`` metres plus every point where the heading turns by more than
``turn_deg`` since the last kept one, plus the last point). Each step the
planner drops the points the ego has reached — among the points within
``max_distance`` metres of route ahead, the farthest one that lies within
``min_distance`` of the ego and everything before it — and returns the next
one as the target. Points are metres in a right-handed world frame.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["RoutePlanner", "downsample_route", "world_to_ego"]


def downsample_route(points: ArrayLike, sample_m: float = 50.0, turn_deg: float | None = 30.0) -> list[int]:
    """Indices of the kept points of ``points [K, 2|3]`` (first and last always kept; ``turn_deg=None``: no turns)."""
    route = np.asarray(points, dtype=np.float64)
    if route.ndim != 2 or route.shape[0] == 0:
        raise ValueError(f"downsample_route: expected [K, 2|3] points, got {list(route.shape)}")
    if sample_m <= 0:
        raise ValueError(f"downsample_route: sample_m must be > 0 m, got {sample_m}")
    kept = [0]
    travelled = 0.0
    last_heading: float | None = None
    for k in range(1, route.shape[0]):
        step = route[k, :2] - route[k - 1, :2]
        travelled += float(np.linalg.norm(step))
        heading = math.atan2(step[1], step[0]) if np.linalg.norm(step) > 1e-9 else last_heading
        if last_heading is None:
            last_heading = heading
        turned = False
        if turn_deg is not None and heading is not None and last_heading is not None:
            change = math.atan2(math.sin(heading - last_heading), math.cos(heading - last_heading))
            turned = abs(math.degrees(change)) > turn_deg
        if travelled >= sample_m or turned or k == route.shape[0] - 1:
            kept.append(k)
            travelled = 0.0
            last_heading = heading
    return kept


def world_to_ego(point: ArrayLike, position: ArrayLike, yaw: float) -> NDArray[np.float64]:
    """World ``(x, y)`` → ego frame ``(x forward, y left)`` of an ego at ``position`` with heading ``yaw`` (rad)."""
    d = np.asarray(point, dtype=np.float64)[:2] - np.asarray(position, dtype=np.float64)[:2]
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])


class RoutePlanner:
    """Pop reached route points and return the next target (see module docstring)."""

    def __init__(self, min_distance: float = 4.0, max_distance: float = 50.0) -> None:
        if not 0 < min_distance < max_distance:
            raise ValueError(f"RoutePlanner: need 0 < min_distance < max_distance, got {min_distance}, {max_distance}")
        self.min_distance, self.max_distance = min_distance, max_distance
        self.route: deque[NDArray[np.float64]] = deque()

    def set_route(self, points: ArrayLike) -> None:
        """Route points ``[K, 2]`` (metres, right-handed world), already downsampled."""
        array = np.asarray(points, dtype=np.float64)
        if array.ndim != 2 or array.shape[1] < 2 or array.shape[0] == 0 or not np.isfinite(array).all():
            raise ValueError(f"RoutePlanner.set_route: expected finite [K>=1, 2] points, got {list(array.shape)}")
        self.route = deque(p[:2].copy() for p in array)

    def run_step(self, position: ArrayLike) -> NDArray[np.float64]:
        """Next target point (world ``[2]``) for an ego at ``position``."""
        if not self.route:
            raise RuntimeError("RoutePlanner.run_step: no route set (call set_route first)")
        if len(self.route) == 1:
            return self.route[0].copy()
        ego = np.asarray(position, dtype=np.float64)[:2]
        to_pop, farthest, along = 0, -math.inf, 0.0
        for i in range(1, len(self.route)):
            if along > self.max_distance:
                break
            along += float(np.linalg.norm(self.route[i] - self.route[i - 1]))
            distance = float(np.linalg.norm(self.route[i] - ego))
            if distance <= self.min_distance and distance > farthest:
                farthest, to_pop = distance, i
        for _ in range(to_pop):
            if len(self.route) > 2:
                self.route.popleft()
        return self.route[1].copy()
