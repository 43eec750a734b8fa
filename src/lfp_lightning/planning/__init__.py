"""From the predicted double-edge to vehicle controls (paper Sec. III-E).

``DoubleEdgeInterpreter`` orders the paper's ``Plan_path`` midpoints into a
path; ``PIDController`` follows it with ``VehicleControl``s; ``VehicleModel``
(a kinematic bicycle with actuator limits) is the ego's one vehicle model, in
the closed loop and in offline checks.

Names are imported on first use, so that importing the package does not import torch (the interpreter's).
Polyline geometry, which every layer uses, lives in ``core.polyline``.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

# public name -> module that defines it
_EXPORTS = {
    "PID": "lfp_lightning.planning.controller",
    "PIDController": "lfp_lightning.planning.controller",
    "DoubleEdgeInterpreter": "lfp_lightning.planning.interpreter",
    "PlannedPath": "lfp_lightning.planning.interpreter",
    "CONTROL_DT_S": "lfp_lightning.planning.vehicle",
    "VehicleControl": "lfp_lightning.planning.vehicle",
    "VehicleModel": "lfp_lightning.planning.vehicle",
    "VehicleParams": "lfp_lightning.planning.vehicle",
    "VehicleState": "lfp_lightning.planning.vehicle",
}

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

if TYPE_CHECKING:
    from lfp_lightning.planning.controller import PID, PIDController
    from lfp_lightning.planning.interpreter import DoubleEdgeInterpreter, PlannedPath
    from lfp_lightning.planning.vehicle import CONTROL_DT_S, VehicleControl, VehicleModel, VehicleParams, VehicleState


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'lfp_lightning.planning' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *_EXPORTS])
