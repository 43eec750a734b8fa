"""CARLA leaderboard-1.0 scoring of one closed-loop route (paper Sec. IV, Table I/II metrics).

The rules follow ``carla-simulator/leaderboard`` 1.0 (``statistics_manager.py``)
and the scenario-runner criteria it uses:

* **Route completion** (``RouteCompletionTest``): the route is a dense polyline
  (``ROUTE_POINT_SPACING_M`` apart). A route point counts as passed when the ego
  is past it along the point's forward direction; only the next
  ``COMPLETION_WINDOW + 1`` points are examined each step. RC = 100 × route
  length up to the last passed point / route length. RC becomes exactly 100
  (route completed) when RC > 99 and the ego is within ``COMPLETION_DISTANCE_M``
  of the last point.
* **Penalties**, multiplied per event: pedestrian collision 0.50, vehicle
  0.60, static (layout) 0.65, red light 0.70, stop sign 0.80.
* **Collision de-duplication** (``CollisionTest``): a contact is ignored when
  it is with the same actor as the last counted collision and that collision
  happened less than ``COLLISION_ID_MEMORY_S`` (5 s) ago, or when the ego is
  within ``COLLISION_MIN_AREA_M`` (3 m) of a counted collision location; a
  location is forgotten once the ego is farther than ``COLLISION_MAX_AREA_M``
  (5 m) from it.
* **Outside route lanes** (``OutsideRouteLanesTest``): route progress made
  while the ego is off the route's lanes (or on a wrong-direction lane) over
  all route progress made; the penalty is multiplied by ``1 − share``.
* **Route deviation** (``InRouteTest``): the route ends (``Failed - Agent
  deviated from the route``) when the ego is more than ``DEVIATION_MAX_M``
  (30 m) from every route point of the window ahead of its progress.
* **Blocked** (``ActorSpeedAboveThresholdTest``): below ``BLOCKED_SPEED_MPS``
  (0.1 m/s) for more than ``BLOCKED_TIME_S`` (180 s) ends the route.
* **Timeout**: ``0.8 s/m × route length + 5 s`` of simulated time.
* DS per route = RC × penalty (RC in percent, so DS in percent); the global
  DS, RC and IS are means over routes (``results.py``).

The runner feeds one ``StepObservation`` per simulation step into
``RouteScorer.update``; tests feed hand-made trajectories.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "PENALTIES",
    "CollisionKind",
    "ContactEvent",
    "Infraction",
    "InfractionKind",
    "RouteScore",
    "RouteScorer",
    "RouteStatus",
    "StepObservation",
    "route_timeout_s",
]

ROUTE_POINT_SPACING_M = 1.0
COMPLETION_WINDOW = 2
COMPLETION_DISTANCE_M = 10.0
DEVIATION_MAX_M = 30.0
DEVIATION_WINDOW = 5
BLOCKED_SPEED_MPS = 0.1
BLOCKED_TIME_S = 180.0
TIMEOUT_S_PER_M = 0.8
TIMEOUT_DELAY_S = 5.0
COLLISION_MIN_AREA_M = 3.0
COLLISION_MAX_AREA_M = 5.0
COLLISION_ID_MEMORY_S = 5.0


class InfractionKind(str, enum.Enum):
    """Infraction keys of a leaderboard-1.0 route record."""

    COLLISION_PEDESTRIAN = "collisions_pedestrian"
    COLLISION_VEHICLE = "collisions_vehicle"
    COLLISION_LAYOUT = "collisions_layout"
    RED_LIGHT = "red_light"
    STOP_SIGN = "stop_infraction"
    OUTSIDE_ROUTE_LANES = "outside_route_lanes"
    ROUTE_DEVIATION = "route_dev"
    ROUTE_TIMEOUT = "route_timeout"
    VEHICLE_BLOCKED = "vehicle_blocked"


PENALTIES: dict[InfractionKind, float] = {
    InfractionKind.COLLISION_PEDESTRIAN: 0.50,
    InfractionKind.COLLISION_VEHICLE: 0.60,
    InfractionKind.COLLISION_LAYOUT: 0.65,
    InfractionKind.RED_LIGHT: 0.70,
    InfractionKind.STOP_SIGN: 0.80,
}


class CollisionKind(str, enum.Enum):
    PEDESTRIAN = "pedestrian"
    VEHICLE = "vehicle"
    STATIC = "static"


_COLLISION_INFRACTION = {
    CollisionKind.PEDESTRIAN: InfractionKind.COLLISION_PEDESTRIAN,
    CollisionKind.VEHICLE: InfractionKind.COLLISION_VEHICLE,
    CollisionKind.STATIC: InfractionKind.COLLISION_LAYOUT,
}


class RouteStatus(str, enum.Enum):
    """Leaderboard status strings."""

    RUNNING = "Started"
    COMPLETED = "Completed"
    FAILED = "Failed"
    DEVIATED = "Failed - Agent deviated from the route"
    BLOCKED = "Failed - Agent got blocked"
    TIMED_OUT = "Failed - Agent timed out"


@dataclass(frozen=True)
class ContactEvent:
    """The ego touches actor ``actor_id`` of ``kind`` at this step."""

    actor_id: str
    kind: CollisionKind


@dataclass(frozen=True)
class StepObservation:
    """What the world reports after one simulation step.

    ``position`` is the ego's reference point (world metres, x/y); ``speed`` m/s;
    ``contacts`` the actors its footprint overlaps now; ``red_lights`` ids of red
    lights whose stop line the ego crossed during this step (``stop_signs``
    likewise for stop signs run without stopping); ``off_route_lanes`` whether the
    ego is outside the route's lanes or on a wrong-direction lane.
    """

    time_s: float
    position: tuple[float, float]
    speed: float
    contacts: tuple[ContactEvent, ...] = ()
    red_lights: tuple[str, ...] = ()
    stop_signs: tuple[str, ...] = ()
    off_route_lanes: bool = False


@dataclass(frozen=True)
class Infraction:
    kind: InfractionKind
    time_s: float
    message: str
    position: tuple[float, float]


@dataclass
class RouteScore:
    """Final (or current) score of one route; RC and DS in percent, penalty in [0, 1]."""

    route_id: str
    status: RouteStatus
    route_completion: float
    penalty: float
    route_length_m: float
    duration_s: float
    infractions: list[Infraction] = field(default_factory=list)
    outside_lanes_share: float = 0.0
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def driving_score(self) -> float:
        return max(self.route_completion * self.penalty, 0.0)

    def count(self, kind: InfractionKind) -> int:
        return sum(1 for i in self.infractions if i.kind == kind)


def route_timeout_s(route_length_m: float) -> float:
    """Leaderboard-1.0 time budget: ``0.8 s/m × length + 5 s``."""
    return TIMEOUT_S_PER_M * route_length_m + TIMEOUT_DELAY_S


def _as_route(points: ArrayLike) -> NDArray[np.float64]:
    route = np.asarray(points, dtype=np.float64)
    if route.ndim != 2 or route.shape[1] < 2 or route.shape[0] < 2:
        raise ValueError(f"RouteScorer: route_points must be [K>=2, 2|3] metres, got shape {list(route.shape)}")
    if not np.isfinite(route).all():
        raise ValueError("RouteScorer: route_points contain NaN or inf")
    return route[:, :2]


class RouteScorer:
    """Apply the leaderboard-1.0 criteria step by step (see module docstring).

    Args:
        route_id: name used in the record.
        route_points: ``[K, 2|3]`` world metres, the dense route (≈1 m apart).
        timeout_s: overrides ``route_timeout_s(length)``.
    """

    def __init__(self, route_id: str, route_points: ArrayLike, timeout_s: float | None = None) -> None:
        self.route_id = route_id
        self.points = _as_route(route_points)
        steps = np.linalg.norm(np.diff(self.points, axis=0), axis=1)
        self.accum = np.concatenate([[0.0], np.cumsum(steps)])
        self.length = float(self.accum[-1])
        if self.length <= 0:
            raise ValueError(f"RouteScorer: route {route_id!r} has zero length")
        forward = np.diff(self.points, axis=0)
        forward = np.concatenate([forward, forward[-1:]], axis=0)
        norms = np.linalg.norm(forward, axis=1, keepdims=True)
        self.forward = forward / np.maximum(norms, 1e-9)
        self.timeout_s = route_timeout_s(self.length) if timeout_s is None else float(timeout_s)
        self.index = 0
        self.completed = False
        self.status = RouteStatus.RUNNING
        self.infractions: list[Infraction] = []
        self.penalty = 1.0
        self._progress_total = 0.0
        self._progress_off = 0.0
        self._collision_places: list[NDArray[np.float64]] = []
        self._last_actor: str | None = None
        self._last_collision_time = -math.inf
        self._slow_since: float | None = None
        self._start_time: float | None = None
        self._time = 0.0

    # --- public ---------------------------------------------------------------------------------------------
    @property
    def done(self) -> bool:
        return self.status != RouteStatus.RUNNING

    @property
    def route_completion(self) -> float:
        if self.completed:
            return 100.0
        return 100.0 * float(self.accum[self.index]) / self.length

    def update(self, step: StepObservation) -> bool:
        """Score one step; returns ``True`` once the route has ended (completed or failed)."""
        if self.done:
            return True
        if self._start_time is None:
            self._start_time = step.time_s
        self._time = step.time_s
        position = np.array(step.position, dtype=np.float64)
        if position.shape != (2,) or not np.isfinite(position).all():
            raise ValueError(f"StepObservation.position: expected finite (x, y), got {step.position}")
        self._collisions(step, position)
        for light in step.red_lights:
            self._add(InfractionKind.RED_LIGHT, f"Agent ran a red light {light}", position)
        for sign in step.stop_signs:
            self._add(InfractionKind.STOP_SIGN, f"Agent ran a stop sign {sign}", position)
        self._advance(position, step.off_route_lanes)
        if self.completed:
            self.status = RouteStatus.COMPLETED
            return True
        if self._deviated(position):
            self._add(InfractionKind.ROUTE_DEVIATION, "Agent deviated from the route", position)
            self.status = RouteStatus.DEVIATED
            return True
        if self._blocked(step):
            self._add(InfractionKind.VEHICLE_BLOCKED, "Agent got blocked", position)
            self.status = RouteStatus.BLOCKED
            return True
        if step.time_s - self._start_time >= self.timeout_s:
            self._add(InfractionKind.ROUTE_TIMEOUT, "Route timeout.", position)
            self.status = RouteStatus.TIMED_OUT
            return True
        return False

    def finish(self, failure: RouteStatus | None = None) -> RouteScore:
        """Close the route (``failure`` marks a route stopped from outside, e.g. a crash) and score it."""
        if self.status == RouteStatus.RUNNING:
            self.status = failure or RouteStatus.FAILED
        penalty = self.penalty
        share = self.outside_lanes_share
        if share > 0:
            penalty *= 1.0 - share
        infractions = list(self.infractions)
        if share > 0:
            infractions.append(
                Infraction(
                    InfractionKind.OUTSIDE_ROUTE_LANES,
                    self._time,
                    f"Agent went outside its route lanes for about {self._progress_off:.3f} meters "
                    f"({100 * share:.2f}% of the completed route)",
                    tuple(self.points[self.index]),  # type: ignore[arg-type]
                )
            )
        return RouteScore(
            route_id=self.route_id,
            status=self.status,
            route_completion=self.route_completion,
            penalty=penalty,
            route_length_m=self.length,
            duration_s=self._time - (self._start_time or 0.0),
            infractions=infractions,
            outside_lanes_share=share,
        )

    @property
    def outside_lanes_share(self) -> float:
        return self._progress_off / self._progress_total if self._progress_total > 0 else 0.0

    # --- criteria -------------------------------------------------------------------------------------------
    def _add(self, kind: InfractionKind, message: str, position: NDArray[np.float64]) -> None:
        text = f"{message} at (x={position[0]:.3f}, y={position[1]:.3f}), time={self._time:.2f}"
        self.infractions.append(Infraction(kind, self._time, text, (float(position[0]), float(position[1]))))
        self.penalty *= PENALTIES.get(kind, 1.0)

    def _collisions(self, step: StepObservation, position: NDArray[np.float64]) -> None:
        self._collision_places = [
            p for p in self._collision_places if np.linalg.norm(position - p) <= COLLISION_MAX_AREA_M
        ]
        if self._last_actor is not None and step.time_s - self._last_collision_time > COLLISION_ID_MEMORY_S:
            self._last_actor = None
        for contact in step.contacts:
            if contact.actor_id == self._last_actor:
                continue
            if any(np.linalg.norm(position - p) <= COLLISION_MIN_AREA_M for p in self._collision_places):
                continue
            kind = _COLLISION_INFRACTION[CollisionKind(contact.kind)]
            self._add(kind, f"Agent collided with {contact.kind.value} id={contact.actor_id}", position)
            self._collision_places.append(position.copy())
            self._last_actor = contact.actor_id
            self._last_collision_time = step.time_s

    def _advance(self, position: NDArray[np.float64], off_lanes: bool) -> None:
        last = self.points.shape[0] - 1
        for index in range(self.index, min(self.index + COMPLETION_WINDOW + 1, last + 1)):
            if float((position - self.points[index]) @ self.forward[index]) > 0:
                gained = float(self.accum[index] - self.accum[self.index])
                self._progress_total += gained
                if off_lanes:
                    self._progress_off += gained
                self.index = index
        near_end = float(np.linalg.norm(position - self.points[last])) < COMPLETION_DISTANCE_M
        if 100.0 * self.accum[self.index] / self.length > 99.0 and near_end:
            self.completed = True

    def _deviated(self, position: NDArray[np.float64]) -> bool:
        window = self.points[self.index : self.index + DEVIATION_WINDOW + 1]
        return bool(np.linalg.norm(window - position, axis=1).min() > DEVIATION_MAX_M)

    def _blocked(self, step: StepObservation) -> bool:
        if step.speed >= BLOCKED_SPEED_MPS:
            self._slow_since = None
            return False
        if self._slow_since is None:
            self._slow_since = step.time_s
        return step.time_s - self._slow_since > BLOCKED_TIME_S
