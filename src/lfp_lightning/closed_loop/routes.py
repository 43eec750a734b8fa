"""Closed-loop routes: the public entry point to route geometry, the suites and leaderboard route XML files.

The work is done in modules with one job each; this module re-exports their
public names so ``from lfp_lightning.closed_loop.routes import ...`` keeps
working:

* ``route_types``: ``Route`` (SUMO edges, the lanes driven, the dense centre
  line ``points [K, 3]``, world metres, ≤ 1 m apart), ``RouteSegment``,
  ``StopLine``;
* ``carla_frame``: CARLA world ↔ SUMO frame with the network's ``netOffset``;
* ``lane_path``: the lanes through a sequence of edges (fewest lane changes)
  and ``route_from_edges``;
* ``suites``: the ``long`` / ``short`` suites of the held-out town from a seed
  (``SUITES``, ``generate_suite``);
* ``route_xml`` (with ``waypoint_places``): leaderboard route files rebuilt on
  any SUMO network (``load_route_xml``, ``xml_waypoints``).
"""

from __future__ import annotations

from lfp_lightning.closed_loop.carla_frame import carla_to_sumo, net_offset, sumo_to_carla
from lfp_lightning.closed_loop.lane_path import route_from_edges
from lfp_lightning.closed_loop.route_types import Route, RouteSegment, StopLine
from lfp_lightning.closed_loop.route_xml import load_route_xml, xml_waypoints
from lfp_lightning.closed_loop.suites import SUITES, SuiteSpec, generate_suite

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
