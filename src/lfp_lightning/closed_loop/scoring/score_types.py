"""What the leaderboard-1.0 scorer reads and writes: step observations, infractions, statuses and route scores.

Units: seconds of simulated time, world metres (x/y), m/s. ``PENALTIES`` (from
``lfp_lightning.core.infractions``, shared with the offline driving-score proxy) are
leaderboard-1.0's multiplicative penalty factors; ``route_timeout_s`` its time
budget. The rules themselves are ``scoring``'s docstring.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Any

from lfp_lightning.core.infractions import PENALTIES, InfractionKind

__all__ = [
    "COLLISION_INFRACTION",
    "MAP_OBJECT_ID",
    "PENALTIES",
    "TIMEOUT_DELAY_S",
    "TIMEOUT_S_PER_M",
    "CollisionKind",
    "ContactEvent",
    "Infraction",
    "InfractionKind",
    "RouteScore",
    "RouteStatus",
    "StepObservation",
    "route_timeout_s",
]

TIMEOUT_S_PER_M = 0.8
TIMEOUT_DELAY_S = 5.0
MAP_OBJECT_ID = "0"  # CARLA's actor id of map objects (buildings, poles): never remembered as the last actor


class CollisionKind(str, enum.Enum):
    PEDESTRIAN = "pedestrian"
    VEHICLE = "vehicle"
    STATIC = "static"


COLLISION_INFRACTION = {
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
    """The ego touches actor ``actor_id`` of ``kind`` at this step (``MAP_OBJECT_ID`` for map objects)."""

    actor_id: str
    kind: CollisionKind


@dataclass(frozen=True)
class StepObservation:
    """What the world reports after one simulation step (one leaderboard tick).

    ``time_s`` simulated seconds; ``position`` is the ego's reference point (world metres, x/y); ``speed`` m/s;
    ``contacts`` the actors its footprint overlaps now; ``red_lights`` ids of red lights whose stop line the ego
    crossed during this step (``stop_signs`` likewise for stop signs run without stopping); ``off_route_lanes``
    whether the ego is outside the route's lanes or on a wrong-direction lane.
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
    """Final (or current) score of one route; RC and DS in percent, penalty in [0, 1].

    ``route_length_m`` is the leaderboard's ``meta.route_length``: the length of the route's trajectory (the
    waypoints of its XML file, else its dense points; statistics_manager.py:63-76), which the per-km rates use.
    """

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
    """Leaderboard-1.0 time budget, s: ``int(0.8 s/m × length + 5 s)`` (route_scenario.py:51-52, 272)."""
    return float(int(TIMEOUT_S_PER_M * route_length_m + TIMEOUT_DELAY_S))
