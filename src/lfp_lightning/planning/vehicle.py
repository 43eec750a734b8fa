"""The ego's one vehicle model and control type: a kinematic bicycle with actuator limits under CARLA controls.

Fixed rate: one ``step`` is ``dt = 0.05 s`` (20 Hz, the CARLA leaderboard's
synchronous rate); the runner calls the agent and renders the sensors every
step. State: the rear-axle position in the world frame (x, y metres, yaw
radians counter-clockwise, SUMO's frame), speed (m/s) and the actual steer,
throttle and brake after their actuators.

Per step, with the command ``(steer_cmd, throttle_cmd, brake_cmd)`` (CARLA
conventions: steer in [-1, 1], positive to the **right**):

* actuators are rate limited: ``|Δsteer| ≤ steer_rate · dt`` (normalised steer
  per second), throttle and brake follow first-order lags with time constants
  ``throttle_tau_s`` / ``brake_tau_s``;
* ``δ = −steer · max_steer_angle``, additionally limited so the lateral
  acceleration ``v² tan δ / L`` stays within ``max_lateral_accel``;
* ``a = throttle · max_accel − brake · max_decel − drag · v − rolling``, and
  the speed is clipped to ``[0, max_speed]`` (no reverse);
* the pose advances by the exact arc of constant curvature over ``dt``.

The footprint centre (the SimTown ego frame's origin) lies
``centre_offset_m`` ahead of the rear axle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lfp_lightning.core.ego import REAR_AXLE_X_M, WHEELBASE_M

__all__ = ["CONTROL_DT_S", "VehicleControl", "VehicleModel", "VehicleParams", "VehicleState"]

CONTROL_DT_S = 0.05


@dataclass(frozen=True)
class VehicleControl:
    """CARLA ``VehicleControl`` values: steer [-1, 1] (positive right), throttle [0, 1], brake [0, 1].

    ``PIDController`` gives brake 0.0 or 1.0; the vehicle model takes any value in range.
    """

    steer: float
    throttle: float
    brake: float

    def clipped(self) -> VehicleControl:
        """The same control clipped to its ranges; ``ValueError`` for a non-finite value."""
        values = (self.steer, self.throttle, self.brake)
        if not all(math.isfinite(v) for v in values):
            raise ValueError(f"VehicleControl: steer/throttle/brake must be finite, got {values}")
        return VehicleControl(
            float(np.clip(self.steer, -1.0, 1.0)),
            float(np.clip(self.throttle, 0.0, 1.0)),
            float(np.clip(self.brake, 0.0, 1.0)),
        )


@dataclass(frozen=True)
class VehicleState:
    """Rear-axle pose (world metres, yaw rad CCW), speed m/s and the actuators' actual values."""

    x: float
    y: float
    yaw: float
    speed: float
    steer: float = 0.0
    throttle: float = 0.0
    brake: float = 0.0


@dataclass(frozen=True)
class VehicleParams:
    """Geometry (SimTown's ego, ``lfp_lightning.core.ego``) and limits of a mid-size car."""

    wheelbase_m: float = WHEELBASE_M
    centre_offset_m: float = -REAR_AXLE_X_M  # footprint centre ahead of the rear axle
    max_steer_angle: float = 0.7  # rad at |steer| = 1
    steer_rate: float = 2.0  # normalised steer per second
    throttle_tau_s: float = 0.2
    brake_tau_s: float = 0.1
    max_accel: float = 3.0  # m/s² at full throttle
    max_decel: float = 8.0  # m/s² at full brake
    drag: float = 0.05  # 1/s
    rolling_decel: float = 0.1  # m/s² while moving
    max_speed: float = 25.0  # m/s
    max_lateral_accel: float = 6.0  # m/s²
    dt: float = CONTROL_DT_S

    def __post_init__(self) -> None:
        for name in ("wheelbase_m", "max_steer_angle", "steer_rate", "max_accel", "max_decel", "max_speed", "dt"):
            if getattr(self, name) <= 0:
                raise ValueError(f"VehicleParams.{name}: must be > 0, got {getattr(self, name)}")


class VehicleModel:
    """Advance a ``VehicleState`` under ``VehicleControl``s (equations in the module docstring)."""

    def __init__(self, params: VehicleParams | None = None) -> None:
        self.params = params or VehicleParams()

    def _lag(self, current: float, target: float, tau: float) -> float:
        if tau <= 0:
            return target
        return current + (target - current) * (1.0 - math.exp(-self.params.dt / tau))

    def step(self, state: VehicleState, command: VehicleControl) -> VehicleState:
        p, c = self.params, command.clipped()
        max_step = p.steer_rate * p.dt
        steer = state.steer + float(np.clip(c.steer - state.steer, -max_step, max_step))
        throttle = self._lag(state.throttle, c.throttle, p.throttle_tau_s)
        brake = self._lag(state.brake, c.brake, p.brake_tau_s)
        delta = -steer * p.max_steer_angle
        v = state.speed
        if v > 1e-3:
            limit = math.atan(p.max_lateral_accel * p.wheelbase_m / (v * v))
            delta = float(np.clip(delta, -limit, limit))
        rolling = p.rolling_decel if v > 0 else 0.0
        accel = throttle * p.max_accel - brake * p.max_decel - p.drag * v - rolling
        v_new = float(np.clip(v + accel * p.dt, 0.0, p.max_speed))
        distance = 0.5 * (v + v_new) * p.dt
        curvature = math.tan(delta) / p.wheelbase_m
        turn = distance * curvature
        if abs(turn) < 1e-9:
            x = state.x + distance * math.cos(state.yaw)
            y = state.y + distance * math.sin(state.yaw)
        else:
            radius = 1.0 / curvature
            x = state.x + radius * (math.sin(state.yaw + turn) - math.sin(state.yaw))
            y = state.y - radius * (math.cos(state.yaw + turn) - math.cos(state.yaw))
        yaw = math.atan2(math.sin(state.yaw + turn), math.cos(state.yaw + turn))
        return VehicleState(x, y, yaw, v_new, steer, throttle, brake)

    def centre(self, state: VehicleState) -> tuple[float, float]:
        """World (x, y) of the footprint centre."""
        d = self.params.centre_offset_m
        return state.x + d * math.cos(state.yaw), state.y + d * math.sin(state.yaw)

    def from_centre(self, x: float, y: float, yaw: float, speed: float = 0.0) -> VehicleState:
        """State whose footprint centre is at ``(x, y)`` with heading ``yaw``."""
        d = self.params.centre_offset_m
        return VehicleState(x - d * math.cos(yaw), y - d * math.sin(yaw), yaw, speed)
