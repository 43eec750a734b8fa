"""From the predicted double-edge to vehicle controls (paper Sec. III-E).

``DoubleEdgeInterpreter`` orders the paper's ``Plan_path`` midpoints into a
path; ``PIDController`` follows it with ``VehicleControl``s; ``VehicleModel``
(a kinematic bicycle with actuator limits) is the ego's one vehicle model, in
the closed loop and in offline checks.
"""

from lfp_lightning.planning.controller import PID, PIDController
from lfp_lightning.planning.interpreter import DoubleEdgeInterpreter, PlannedPath
from lfp_lightning.planning.vehicle import CONTROL_DT_S, VehicleControl, VehicleModel, VehicleParams, VehicleState

__all__ = [
    "CONTROL_DT_S",
    "PID",
    "DoubleEdgeInterpreter",
    "PIDController",
    "PlannedPath",
    "VehicleControl",
    "VehicleModel",
    "VehicleParams",
    "VehicleState",
]
