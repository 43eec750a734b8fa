"""From the predicted double-edge to vehicle controls (paper Sec. III-E).

``DoubleEdgeInterpreter`` orders the paper's ``Plan_path`` midpoints into a
path; ``PIDController`` follows it; ``KinematicBicycle`` is a small vehicle
model for tests and offline checks.
"""

from lfp_lightning.planning.bicycle import BicycleState, KinematicBicycle
from lfp_lightning.planning.controller import PID, PIDController, VehicleControl
from lfp_lightning.planning.interpreter import DoubleEdgeInterpreter, PlannedPath

__all__ = [
    "PID",
    "BicycleState",
    "DoubleEdgeInterpreter",
    "KinematicBicycle",
    "PIDController",
    "PlannedPath",
    "VehicleControl",
]
