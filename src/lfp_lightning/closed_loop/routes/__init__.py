"""Closed-loop routes: what an agent drives. The modules here have one job each; this package re-exports their
public names (``from lfp_lightning.closed_loop.routes import ...``):

* ``route_types``: ``Route`` (SUMO edges, the lanes driven, the dense centre
  line ``points [K, 3]``, world metres, ≤ 1 m apart), ``RouteSegment``,
  ``StopLine``;
* ``lane_path``: the lanes through a sequence of edges (fewest lane changes)
  and ``route_from_edges``;
* ``suites``: the ``long`` / ``short`` suites of the held-out town from a seed
  (``SUITES``, ``generate_suite``);
* ``route_xml`` (with ``waypoint_places``): leaderboard route files rebuilt on
  any SUMO network (``load_route_xml``, ``xml_waypoints``);
* re-exported from ``closed_loop.carla.carla_frame``: CARLA world ↔ SUMO frame with the network's ``netOffset``.
"""

from __future__ import annotations

from lfp_lightning.closed_loop.carla.carla_frame import carla_to_sumo, net_offset, sumo_to_carla
from lfp_lightning.closed_loop.routes.lane_path import route_from_edges
from lfp_lightning.closed_loop.routes.route_types import Route, RouteSegment, StopLine
from lfp_lightning.closed_loop.routes.route_xml import load_route_xml, xml_waypoints
from lfp_lightning.closed_loop.routes.suites import SUITES, SuiteSpec, generate_suite

__all__ = [
    "SUITES",
    "Route",
    "RouteSegment",
    "StopLine",
    "SuiteSpec",
    "carla_to_sumo",
    "generate_suite",
    "load_route_xml",
    "net_offset",
    "route_from_edges",
    "sumo_to_carla",
    "xml_waypoints",
]
