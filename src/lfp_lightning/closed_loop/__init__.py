"""Closed-loop evaluation in SimTown under CARLA leaderboard-1.0 rules (paper Sec. IV, Tables I–II).

* ``scoring`` — ``RouteScorer``: RC from passed route points, multiplied penalties, off-lane share,
  deviation / blocked / timeout; ``results`` — the leaderboard-shaped results file.
* ``routes`` — ``long`` / ``short`` suites on the held-out town, leaderboard route XML on any SUMO network.
* ``vehicle`` — the ego's kinematic bicycle with actuator limits (20 Hz).
* ``runner`` — ``ClosedLoopRunner``: agent ↔ CARLA-format sensors ↔ SUMO traffic; ``expert`` — reference agents.
* ``cli`` — ``lfp evaluate``.
"""

from lfp_lightning.closed_loop.results import results_document, summary, write_results
from lfp_lightning.closed_loop.routes import SUITES, Route, generate_suite, load_route_xml
from lfp_lightning.closed_loop.scoring import (
    PENALTIES,
    InfractionKind,
    RouteScore,
    RouteScorer,
    RouteStatus,
    StepObservation,
)
from lfp_lightning.closed_loop.vehicle import VehicleCommand, VehicleModel, VehicleParams, VehicleState

__all__ = [
    "PENALTIES",
    "SUITES",
    "InfractionKind",
    "Route",
    "RouteScore",
    "RouteScorer",
    "RouteStatus",
    "StepObservation",
    "VehicleCommand",
    "VehicleModel",
    "VehicleParams",
    "VehicleState",
    "generate_suite",
    "load_route_xml",
    "results_document",
    "summary",
    "write_results",
]
