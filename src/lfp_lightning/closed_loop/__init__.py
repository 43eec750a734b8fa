"""Closed-loop evaluation in SimTown under CARLA leaderboard-1.0 rules (paper Sec. IV, Tables I–II).

* ``scoring`` — ``RouteScorer``: RC from passed route points, multiplied penalties, off-lane share,
  deviation / blocked / timeout (``criteria``, ``score_types``); ``results`` — the leaderboard-shaped results file.
* ``routes`` — the public entry to routes: ``route_types`` (``Route``), ``lane_path``, ``suites`` (``long`` /
  ``short`` on the held-out town), ``route_xml`` (leaderboard route XML on any SUMO network), ``carla_frame``.
* the ego's vehicle model (``planning.vehicle``: kinematic bicycle with actuator limits, 20 Hz).
* ``runner`` — ``ClosedLoopRunner``: agent ↔ CARLA-format sensors ↔ SUMO traffic; ``expert`` — reference agents.
* ``cli`` — ``lfp evaluate``.
"""

from lfp_lightning.closed_loop.results import results_document, summary, write_results
from lfp_lightning.closed_loop.route_types import Route
from lfp_lightning.closed_loop.route_xml import load_route_xml
from lfp_lightning.closed_loop.score_types import PENALTIES, InfractionKind, RouteScore, RouteStatus, StepObservation
from lfp_lightning.closed_loop.scoring import RouteScorer
from lfp_lightning.closed_loop.suites import SUITES, generate_suite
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
