"""CARLA leaderboard-1.0 scoring of one closed-loop route (paper Sec. IV, Table I/II metrics).

The rules are those of the ``leaderboard-1.0`` branches of ``carla-simulator/leaderboard`` (read at 2165f5e) and
``carla-simulator/scenario_runner`` (read at b9c342e); file:line below refer to those versions. ``route_scenario.py``
is ``leaderboard/scenarios/route_scenario.py``, ``atomic_criteria.py`` is
``srunner/scenariomanager/scenarioatomics/atomic_criteria.py``.

One ``RouteScorer.update`` is one leaderboard tick. The scenario tree ticks the timeout and then every criterion,
in route_scenario.py:553-559's order, each tick, and the route ends after the tick in which one of them stopped
it (``basic_scenario.py``:237-258, a parallel tree that ends on the first success or failure; leaderboard
``scenario_manager.py``:164-173). Each criterion keeps its own route index, as in the source:

* **Route completion** (``RouteCompletionTest``, atomic_criteria.py:1587-1687): the route is dense
  (``ROUTE_POINT_SPACING_M`` apart). Each tick the points from the current one to ``COMPLETION_WINDOW`` (2) ahead
  are examined; a point is passed when the ego is past it along the point's forward direction (the source uses
  the map lane's direction at the point; here the route's). RC = 100 × route length up to the last passed point
  / route length. When RC > 99 and the ego is less than ``COMPLETION_DISTANCE_M`` (10 m, horizontal here) from
  the last point, RC becomes 100 and the route is completed; the criterion reports success on the *next* tick
  (1665-1673), so the route runs one more tick and what happens in it (collisions, red lights, the timeout)
  counts. A completed route is ``Completed`` whatever else fired (statistics_manager.py:183-185, 199-200).
* **Outside route lanes** (``OutsideRouteLanesTest``, 1039-1231): its own index; each tick the next
  ``LANES_WINDOW`` (3) points are examined (1106-1128) and each passed one adds the straight-line distance from
  the previously passed point; that distance is also off-lane when the ego is off the route's lanes (or on a
  wrong-direction lane: ``StepObservation.off_route_lanes``) at this tick. At the end, percentage = 100 × off /
  total and the penalty is multiplied by ``1 − percentage / 100`` (1211-1225; statistics_manager.py:163-165).
* **Collisions** (``CollisionTest``, 285-436), penalties 0.50 pedestrian / 0.60 vehicle / 0.65 layout
  (statistics_manager.py:22-24). Each tick, counted locations farther than ``COLLISION_MAX_AREA_M`` (5 m) are
  forgotten (335-345) and the last actor is forgotten ``COLLISION_ID_MEMORY_S`` (5 s) after the last counted
  collision (347-348). A contact is then ignored when it is with the last actor (376-377) or when the ego is
  within ``COLLISION_MIN_AREA_M`` (3 m) of a counted location (394-400); otherwise it counts, its location is
  remembered and its actor becomes the last one, except ``MAP_OBJECT_ID`` (CARLA's id 0, map objects), which
  never does (434-436). The source counts in the sensor callback, which stamps a contact with the previous tick's
  cached location and time; here a contact is counted at the position and time of the step that reports it.
* **Red lights** (``RunningRedLightTest``, 1690-1827), penalty 0.70: a light is never counted when it is the
  last light counted (1771-1772, 1819); stop signs 0.80 per reported sign (statistics_manager.py:25-26).
* **Route deviation** (``InRouteTest``, 1456-1584, ``offroad_max`` 30 m in route_scenario.py:534-537): its own
  index; the closest point (horizontal distance, the later one on ties) among the current one and
  ``DEVIATION_WINDOW`` (5) ahead becomes the current one. The ego is off route unless that distance is
  < ``DEVIATION_MAX_M`` (30 m); and when the index advances while the distance is ≥ ``DEVIATION_SAFE_M``
  (15 m, half of 30), the route length advanced is added up, and more than ``DEVIATION_MAX_SHARE`` (30 %) of
  the route so driven is a deviation too (1541-1558). A deviation ends the route (``Failed - Agent deviated
  from the route``).
* **Blocked** (``ActorSpeedAboveThresholdTest``, 439-489; 0.1 m/s and 180 s in route_scenario.py:547-551): the
  route ends (``Failed - Agent got blocked``) on a tick below ``BLOCKED_SPEED_MPS`` more than
  ``BLOCKED_TIME_S`` after the last tick at or above it (or after the first tick).
* **Timeout** (route_scenario.py:260-272, ``timer.py``:83-158): ``int(0.8 s/m × L + 5 s)`` with L the dense
  route's length; the clock starts at the first tick and the route ends (``Failed - Agent timed out``) on the
  first tick whose elapsed time is strictly greater.
* When several fire in one tick, the status is the last one statistics_manager.py:143-181 sets: blocked over
  deviated over timed out. DS per route = RC × penalty (RC in percent, so DS in percent); the means over routes
  are in ``results.py``.

Route lengths sum 3-D distances between points when they have a z (as CARLA's ``Location.distance``); the ego's
position, its distance to the route and the passing test are horizontal. The runner feeds one
``StepObservation`` per simulation step into ``RouteScorer.update``; tests feed hand-made trajectories.

The criteria and their constants are in ``criteria``; observations, infractions and scores in ``score_types``
(re-exported here).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lfp_lightning.closed_loop.scoring.criteria import Blocked, Collisions, InRoute, OutsideRouteLanes, RouteCompletion
from lfp_lightning.closed_loop.scoring.score_types import (
    COLLISION_INFRACTION,
    MAP_OBJECT_ID,
    PENALTIES,
    CollisionKind,
    ContactEvent,
    Infraction,
    InfractionKind,
    RouteScore,
    RouteStatus,
    StepObservation,
    route_timeout_s,
)
from lfp_lightning.core.polyline import cumulative_length

__all__ = [
    "MAP_OBJECT_ID",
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


def _as_route(points: ArrayLike, what: str) -> NDArray[np.float64]:
    route = np.asarray(points, dtype=np.float64)
    if route.ndim != 2 or route.shape[1] not in (2, 3) or route.shape[0] < 2:
        raise ValueError(f"RouteScorer: {what} must be [K>=2, 2|3] metres, got shape {list(route.shape)}")
    if not np.isfinite(route).all():
        raise ValueError(f"RouteScorer: {what} contain NaN or inf")
    return route


def _accumulated(points: NDArray[np.float64]) -> NDArray[np.float64]:
    """Length (m) from the first point to each point, summing 3-D distances between neighbours."""
    return cumulative_length(points, planar=False)


class RouteScorer:
    """Apply the leaderboard-1.0 criteria tick by tick (see module docstring).

    Args:
        route_id: name used in the record.
        route_points: ``[K, 2|3]`` world metres, the dense route (≈1 m apart) the criteria follow.
        timeout_s: overrides ``route_timeout_s(dense length)``.
        trajectory: ``[W, 2|3]`` world metres, the route's waypoints as given (a leaderboard XML route's
            ``<waypoint>``s), whose length is the record's ``route_length``; default: ``route_points``.
    """

    def __init__(
        self,
        route_id: str,
        route_points: ArrayLike,
        timeout_s: float | None = None,
        trajectory: ArrayLike | None = None,
    ) -> None:
        self.route_id = route_id
        self.points = _as_route(route_points, "route_points")
        self.accum = _accumulated(self.points)
        self.length = float(self.accum[-1])
        if self.length <= 0:
            raise ValueError(f"RouteScorer: route {route_id!r} has zero length")
        waypoints = self.points if trajectory is None else _as_route(trajectory, "trajectory")
        self.trajectory_length = float(_accumulated(waypoints)[-1])
        forward = np.diff(self.points[:, :2], axis=0)
        forward = np.concatenate([forward, forward[-1:]], axis=0)
        self.forward = forward / np.maximum(np.linalg.norm(forward, axis=1, keepdims=True), 1e-9)
        self.timeout_s = route_timeout_s(self.length) if timeout_s is None else float(timeout_s)
        self.status = RouteStatus.RUNNING
        self.infractions: list[Infraction] = []
        self._completion = RouteCompletion(self.points, self.forward, self.accum)
        self._lanes = OutsideRouteLanes(self.points, self.forward)
        self._in_route = InRoute(self.points, self.accum)
        self._collisions = Collisions()
        self._blocked = Blocked()
        self._last_red_light: str | None = None
        self._start_time: float | None = None
        self._time = 0.0

    # --- public ---------------------------------------------------------------------------------------------
    @property
    def done(self) -> bool:
        return self.status != RouteStatus.RUNNING

    @property
    def completed(self) -> bool:
        """The destination was reached (the route still runs the tick after)."""
        return self._completion.completed

    @property
    def index(self) -> int:
        """Index of the last route point passed (route completion's own index)."""
        return self._completion.index

    @property
    def route_completion(self) -> float:
        return self._completion.percentage

    @property
    def outside_lanes_share(self) -> float:
        """Off-lane distance over distance driven, in [0, 1] (``OutsideRouteLanesTest``'s percentage / 100)."""
        return self._lanes.percentage / 100

    @property
    def penalty(self) -> float:
        """Product of the penalty factors so far, in statistics_manager.py:147-177's order: off-lane share, then
        collisions, red lights and stop signs (the criteria's order, route_scenario.py:553-559)."""
        penalty = 1.0
        if self._lanes.percentage > 0:
            penalty *= 1 - self._lanes.percentage / 100
        for kinds in (set(COLLISION_INFRACTION.values()), {InfractionKind.RED_LIGHT}, {InfractionKind.STOP_SIGN}):
            for infraction in self.infractions:
                if infraction.kind in kinds:
                    penalty *= PENALTIES[infraction.kind]
        return penalty

    def update(self, step: StepObservation) -> bool:
        """Score one tick; returns ``True`` once the route has ended (completed or failed)."""
        if self.done:
            return True
        position = np.array(step.position, dtype=np.float64)
        if position.shape != (2,) or not np.isfinite(position).all():
            raise ValueError(f"StepObservation.position: expected finite (x, y), got {step.position}")
        if self._start_time is None:
            self._start_time = step.time_s
        self._time = step.time_s
        timed_out = step.time_s - self._start_time > self.timeout_s  # timer.py:103, 121-123; greaterThan
        completed_before = self._completion.completed  # its success shows on the tick after (1672-1673)
        if not completed_before:
            self._completion.update(position)
        self._lanes.update(position, step.off_route_lanes)
        for contact in self._collisions.update(step, position):
            kind = COLLISION_INFRACTION[CollisionKind(contact.kind)]
            self._add(kind, f"Agent collided with {contact.kind.value} id={contact.actor_id}", position)
        for light in step.red_lights:
            if light != self._last_red_light:
                self._add(InfractionKind.RED_LIGHT, f"Agent ran a red light {light}", position)
                self._last_red_light = light
        for sign in step.stop_signs:
            self._add(InfractionKind.STOP_SIGN, f"Agent ran a stop sign {sign}", position)
        deviated = self._in_route.update(position)
        blocked = self._blocked.update(step)
        if timed_out:
            self._add(InfractionKind.ROUTE_TIMEOUT, "Route timeout.", position)
        if deviated:
            self._add(InfractionKind.ROUTE_DEVIATION, "Agent deviated from the route", position)
        if blocked:
            self._add(InfractionKind.VEHICLE_BLOCKED, "Agent got blocked", position)
        if not (completed_before or timed_out or deviated or blocked):
            return False
        if self._completion.completed:
            self.status = RouteStatus.COMPLETED
        elif blocked:
            self.status = RouteStatus.BLOCKED
        elif deviated:
            self.status = RouteStatus.DEVIATED
        else:
            self.status = RouteStatus.TIMED_OUT
        return True

    def finish(self, failure: RouteStatus | None = None) -> RouteScore:
        """Close the route (``failure`` marks a route stopped from outside, e.g. a crash) and score it."""
        if self.status == RouteStatus.RUNNING:
            self.status = RouteStatus.COMPLETED if self.completed else failure or RouteStatus.FAILED
        infractions = list(self.infractions)
        percentage = self._lanes.percentage
        if percentage > 0:
            infractions.append(
                Infraction(
                    InfractionKind.OUTSIDE_ROUTE_LANES,
                    self._time,
                    f"Agent went outside its route lanes for about {self._lanes.wrong_m:.3f} meters "
                    f"({percentage:.2f}% of the completed route)",
                    tuple(self.points[self._lanes.index, :2]),  # type: ignore[arg-type]
                )
            )
        return RouteScore(
            route_id=self.route_id,
            status=self.status,
            route_completion=self.route_completion,
            penalty=self.penalty,
            route_length_m=self.trajectory_length,
            duration_s=self._time - (self._start_time or 0.0),
            infractions=infractions,
            outside_lanes_share=self.outside_lanes_share,
            meta={"dense_route_length": self.length, "timeout": self.timeout_s},
        )

    # --- events ---------------------------------------------------------------------------------------------
    def _add(self, kind: InfractionKind, message: str, position: NDArray[np.float64]) -> None:
        text = f"{message} at (x={position[0]:.3f}, y={position[1]:.3f}), time={self._time:.2f}"
        self.infractions.append(Infraction(kind, self._time, text, (float(position[0]), float(position[1]))))
