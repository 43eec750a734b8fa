"""Leaderboard-1.0's infraction kinds and penalty factors: one home for the closed-loop scorer and the offline
driving-score proxy (``metrics.driving_proxy``).

A route's infraction score is the product of ``PENALTIES[kind]`` over its infractions (CARLA leaderboard-1.0,
``leaderboard/utils/statistics_manager.py``); off-lane driving multiplies by ``1 - share`` instead. Imports
nothing heavy, so the metrics need no simulator.
"""

from __future__ import annotations

import enum

__all__ = ["PENALTIES", "InfractionKind"]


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
