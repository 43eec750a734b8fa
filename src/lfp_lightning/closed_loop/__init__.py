"""Closed-loop evaluation in SimTown under CARLA leaderboard-1.0 rules (paper Sec. IV, Tables I–II).

One subpackage per job:

* ``routes`` — what is driven: ``Route`` (``route_types``), ``lane_path``, ``suites`` (``long`` / ``short`` on the
  held-out town), ``route_xml`` (leaderboard route XML on any SUMO network) with ``waypoint_places``;
* ``carla`` — CARLA's side: ``carla_frame`` (CARLA world ↔ SUMO frame), ``carla_sensors`` (sensors in CARLA formats);
* ``runner`` — driving: ``ClosedLoopRunner`` (agent ↔ CARLA-format sensors ↔ SUMO traffic), ``ego_motion``,
  ``world_checks``, ``world_view``, ``sumo_upkeep``, ``expert`` (reference agents), ``evaluation`` (rows × routes
  over workers) and ``report`` (what ``lfp evaluate`` writes);
* ``scoring`` — ``RouteScorer``: RC from passed route points, multiplied penalties, off-lane share,
  deviation / blocked / timeout (``criteria``, ``score_types``); ``results`` — the leaderboard-shaped results file;
  ``table`` — the comparison table;
* ``recording`` — one MP4 per route (``recorder``) with a bird's-eye view (``bev``);
* ``cli`` — ``lfp evaluate``.

The ego's vehicle model is ``planning.vehicle`` (kinematic bicycle with actuator limits, 20 Hz).
"""

from lfp_lightning.closed_loop.routes.route_types import Route
from lfp_lightning.closed_loop.routes.route_xml import load_route_xml
from lfp_lightning.closed_loop.routes.suites import SUITES, generate_suite
from lfp_lightning.closed_loop.scoring.results import results_document, summary, write_results
from lfp_lightning.closed_loop.scoring.score_types import (
    PENALTIES,
    InfractionKind,
    RouteScore,
    RouteStatus,
    StepObservation,
)
from lfp_lightning.closed_loop.scoring.scoring import RouteScorer
from lfp_lightning.planning.vehicle import VehicleControl, VehicleModel, VehicleParams, VehicleState

__all__ = [
    "PENALTIES",
    "SUITES",
    "InfractionKind",
    "Route",
    "RouteScore",
    "RouteScorer",
    "RouteStatus",
    "StepObservation",
    "VehicleControl",
    "VehicleModel",
    "VehicleParams",
    "VehicleState",
    "generate_suite",
    "load_route_xml",
    "results_document",
    "summary",
    "write_results",
]
