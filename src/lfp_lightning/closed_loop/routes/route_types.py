"""A closed-loop route: the lanes driven, the dense centre line through them and its signalised stop lines.

A ``Route`` is a sequence of SUMO edges plus the lanes driven on them (one
lane per edge, the junction's internal lanes between them) and the dense
centre-line polyline through those lanes (``points [K, 3]``, world metres in
the SUMO frame, ≤ ``POINT_SPACING_M`` apart), trimmed to the route's start and
end. ``lane_path`` builds routes from edges, ``suites`` and ``route_xml`` from
a seed or a leaderboard route file.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["POINT_SPACING_M", "Route", "RouteSegment", "StopLine"]

POINT_SPACING_M = 1.0


@dataclass(frozen=True)
class RouteSegment:
    """Lane ``lane_id`` is driven between route arc lengths ``start_m`` and ``end_m``."""

    lane_id: str
    start_m: float
    end_m: float


@dataclass(frozen=True)
class StopLine:
    """A signalised link of the route: its stop line at route arc ``arc_m``, SUMO ``tls_id`` and link index."""

    arc_m: float
    tls_id: str
    link_index: int


@dataclass(frozen=True)
class Route:
    """One route (see module docstring); ``points`` world metres (SUMO frame), ``length_m`` planar."""

    route_id: str
    town: str
    edges: tuple[str, ...]
    points: NDArray[np.float64]
    segments: tuple[RouteSegment, ...]
    stop_lines: tuple[StopLine, ...]
    start_pos_m: float  # SUMO lane position of the start on the first lane

    @property
    def length_m(self) -> float:
        return float(np.linalg.norm(np.diff(self.points[:, :2], axis=0), axis=1).sum())

    def lane_ids(self) -> tuple[str, ...]:
        return tuple(s.lane_id for s in self.segments)
