"""The leaderboard-1.0 criteria a ``RouteScorer`` ticks, each with its own route index (metres, seconds).

Route completion, outside route lanes, in route (deviation), collisions and
blocked, as ``atomic_criteria.py`` of ``scenario_runner`` (leaderboard-1.0
branch; file:line in the class docstrings and ``scoring``'s docstring).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from lfp_lightning.closed_loop.scoring.score_types import MAP_OBJECT_ID, ContactEvent, StepObservation

__all__ = ["Blocked", "Collisions", "InRoute", "OutsideRouteLanes", "RouteCompletion"]

COMPLETION_WINDOW = 2
COMPLETION_SHARE = 99.0  # percent
COMPLETION_DISTANCE_M = 10.0
LANES_WINDOW = 3
DEVIATION_MAX_M = 30.0
DEVIATION_SAFE_M = DEVIATION_MAX_M / 2
DEVIATION_MAX_SHARE = 30.0  # percent
DEVIATION_WINDOW = 5
BLOCKED_SPEED_MPS = 0.1
BLOCKED_TIME_S = 180.0
COLLISION_MIN_AREA_M = 3.0
COLLISION_MAX_AREA_M = 5.0
COLLISION_ID_MEMORY_S = 5.0


class RouteCompletion:
    """``RouteCompletionTest``: passed points (dot product), RC, completion (atomic_criteria.py:1631-1677)."""

    def __init__(self, points: NDArray[np.float64], forward: NDArray[np.float64], accum: NDArray[np.float64]):
        self.points, self.forward, self.accum = points, forward, accum
        self.index = 0
        self.percentage = 0.0
        self.completed = False

    def update(self, position: NDArray[np.float64]) -> None:
        last = self.points.shape[0] - 1
        for index in range(self.index, min(self.index + COMPLETION_WINDOW + 1, last + 1)):
            if float((position - self.points[index, :2]) @ self.forward[index]) > 0:
                self.index = index
                self.percentage = 100.0 * float(self.accum[index]) / float(self.accum[-1])
        near_end = float(np.linalg.norm(position - self.points[last, :2])) < COMPLETION_DISTANCE_M
        if self.percentage > COMPLETION_SHARE and near_end:
            self.completed = True
            self.percentage = 100.0


class OutsideRouteLanes:
    """``OutsideRouteLanesTest``: distance driven, and driven off the route's lanes (atomic_criteria.py:1079-1132)."""

    def __init__(self, points: NDArray[np.float64], forward: NDArray[np.float64]) -> None:
        self.points, self.forward = points, forward
        self.index = 0
        self.total_m = 0.0
        self.wrong_m = 0.0

    def update(self, position: NDArray[np.float64], off_lanes: bool) -> None:
        count = self.points.shape[0]
        for index in range(self.index + 1, min(self.index + LANES_WINDOW + 1, count)):
            if float((position - self.points[index, :2]) @ self.forward[index]) > 0:
                gained = float(np.linalg.norm(self.points[index] - self.points[self.index]))
                self.index = index
                self.total_m += gained
                if off_lanes:
                    self.wrong_m += gained

    @property
    def percentage(self) -> float:
        """Off-lane distance in percent of the distance driven (atomic_criteria.py:1213)."""
        return self.wrong_m / self.total_m * 100 if self.wrong_m > 0 else 0.0


class InRoute:
    """``InRouteTest``: closest point ahead, the 30 m and the 15 m / 30 % rules (atomic_criteria.py:1509-1584)."""

    def __init__(self, points: NDArray[np.float64], accum: NDArray[np.float64]) -> None:
        self.points, self.accum = points[:, :2], accum
        self.index = 0
        self.out_route_m = 0.0
        self.in_safe_route = True

    def update(self, position: NDArray[np.float64]) -> bool:
        """``True`` when this tick is a deviation."""
        stop = min(self.index + DEVIATION_WINDOW + 1, self.points.shape[0])
        shortest, closest = math.inf, -1
        for index in range(self.index, stop):
            distance = math.hypot(*(position - self.points[index]))
            if distance <= shortest:
                shortest, closest = distance, index
        off_route = True
        if shortest < DEVIATION_MAX_M:
            off_route = False
            self.in_safe_route = shortest < DEVIATION_SAFE_M
        if closest != self.index:
            if not self.in_safe_route:
                self.out_route_m += float(self.accum[closest] - self.accum[self.index])
                if 100 * self.out_route_m / float(self.accum[-1]) > DEVIATION_MAX_SHARE:
                    off_route = True
            self.index = closest
        return off_route


class Collisions:
    """``CollisionTest``: de-duplicated contacts (atomic_criteria.py:322-436)."""

    def __init__(self) -> None:
        self.places: list[NDArray[np.float64]] = []
        self.last_actor: str | None = None
        self.last_time = -math.inf

    def update(self, step: StepObservation, position: NDArray[np.float64]) -> list[ContactEvent]:
        """Forget far places and an old last actor, then return the contacts of this step that count."""
        self.places = [p for p in self.places if math.hypot(*(position - p)) <= COLLISION_MAX_AREA_M]
        if self.last_actor is not None and step.time_s - self.last_time > COLLISION_ID_MEMORY_S:
            self.last_actor = None
        counted = []
        for contact in step.contacts:
            if contact.actor_id == self.last_actor:
                continue
            if any(math.hypot(*(position - p)) <= COLLISION_MIN_AREA_M for p in self.places):
                continue
            counted.append(contact)
            self.last_time = step.time_s
            self.places.append(position.copy())
            if contact.actor_id != MAP_OBJECT_ID:
                self.last_actor = contact.actor_id
        return counted


class Blocked:
    """``ActorSpeedAboveThresholdTest`` (atomic_criteria.py:463-489)."""

    def __init__(self) -> None:
        self.last_valid_s: float | None = None

    def update(self, step: StepObservation) -> bool:
        """``True`` when the ego is blocked at this tick."""
        if step.speed < BLOCKED_SPEED_MPS and self.last_valid_s is not None:
            return step.time_s - self.last_valid_s > BLOCKED_TIME_S
        self.last_valid_s = step.time_s
        return False
