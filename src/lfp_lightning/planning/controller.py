"""PID controller: ``PlannedPath`` + ego speed → CARLA steer / throttle / brake (paper Sec. III-E).

Lateral: the look-ahead point lies ``clip(lookahead_time · v, lookahead_min,
lookahead_max)`` metres along the path past the ego's projection on it. Its
position ``(x, y)`` in the ego frame (x forward, **y left**) gives the
pure-pursuit curvature ``κ = 2 y / (x² + y²)`` and wheel angle
``δ = atan(wheelbase · κ)`` (positive = left). The lateral PID acts on the
normalised angle ``δ / max_steer_angle``; with the default gains (P = 1) it is
pure pursuit, which tracks a circle exactly with a rear-axle reference. An
integral term would drive the look-ahead angle to zero and cut corners, so it
defaults to 0. **CARLA's steer is positive to the right**, so
``steer = -PID(δ / max_steer_angle)``, clipped to [-1, 1].

Longitudinal: throttle = ``clip(PID(v* − v), 0, max_throttle)`` on the
predicted target speed ``v*``. Brake = 1 (throttle 0) when the predicted
signal is red and ``v* < red_light_speed``, when an occupied path point lies
ahead of the ego-frame origin within ``stop_min_distance + stop_time_gap · v``
metres of path, when the path is empty, when ``v* < brake_speed`` or when
``v > brake_ratio · v*`` (the last two as in TransFuser's controller). Yellow
is not treated as red.

Why a red light needs the speed head's agreement: the signal label (and so
the signal head) names the state of the next light on the route within 45 m
(``simtown.traffic``), while the expert keeps driving towards a red light and
stops only at its line. Braking on the signal alone stops the car up to 45 m
early, where a light a few pixels high must then be read as green again. The
speed head learned where the expert slows; the signal keeps a car that slowed
at a red light from creeping (below). ``red_light_speed=None`` brakes on every
predicted red.

Creeping (``creep_after_s``, TransFuser's stuck detector in spirit): a
model that reads the ego's own speed learns that a standing car keeps
standing (the expert's next speed is mostly its current one), so at a
standstill its target speed stays near 0 with nothing in the way. When the
ego has stood (``v < 0.1`` m/s) for ``creep_after_s`` seconds and only the
predicted speed says stop — no red signal, no occupied point ahead, a
non-empty path, no predicted red light — the target speed becomes
``creep_speed`` until the ego moves.
``creep_after_s=None`` turns this off.

Pure pursuit steers the rear axle. ``rear_axle_x`` is the rear axle's x in
the ego frame: the default ``lfp_lightning.core.ego.REAR_AXLE_X_M`` fits an
origin at the footprint centre (SimTown's labels, the usual CARLA agent frame)
of SimTown's ego (wheelbase ``ego.WHEELBASE_M``); use 0 for an ego frame at the
rear axle.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from lfp_lightning.core.ego import REAR_AXLE_X_M, WHEELBASE_M
from lfp_lightning.core.polyline import cumulative_length, point_at_arc_length, project_to_polyline
from lfp_lightning.core.structures import Signal
from lfp_lightning.planning.interpreter import PlannedPath
from lfp_lightning.planning.vehicle import VehicleControl

__all__ = ["PID", "PIDController"]


class PID:
    """Discrete PID; the integral is the sum of the last ``window`` errors times ``dt`` (windowed, as in TransFuser)."""

    def __init__(self, kp: float, ki: float = 0.0, kd: float = 0.0, dt: float = 0.05, window: int = 40) -> None:
        if dt <= 0 or window < 1:
            raise ValueError(f"PID: dt must be > 0 s and window >= 1, got dt={dt}, window={window}")
        self.kp, self.ki, self.kd, self.dt = kp, ki, kd, dt
        self._errors: deque[float] = deque(maxlen=window)

    def reset(self) -> None:
        self._errors.clear()

    def step(self, error: float) -> float:
        self._errors.append(float(error))
        integral = float(sum(self._errors)) * self.dt
        derivative = (self._errors[-1] - self._errors[-2]) / self.dt if len(self._errors) >= 2 else 0.0
        return self.kp * error + self.ki * integral + self.kd * derivative


class PIDController:
    """Follow a ``PlannedPath`` (see the module docstring for the control law and sign convention).

    Args:
        dt: control period (s); CARLA leaderboard agents run at 20 Hz.
        lateral / longitudinal: PIDs (injected); defaults as described above.
        wheelbase, max_steer_angle: vehicle geometry (m, rad) mapping curvature to steer.
    """

    def __init__(
        self,
        dt: float = 0.05,
        lateral: PID | None = None,
        longitudinal: PID | None = None,
        wheelbase: float = WHEELBASE_M,
        max_steer_angle: float = 0.7,
        lookahead_time: float = 0.8,
        lookahead_min: float = 4.0,
        lookahead_max: float = 12.0,
        max_throttle: float = 0.75,
        brake_speed: float = 0.4,
        brake_ratio: float = 1.1,
        stop_min_distance: float = 4.0,
        stop_time_gap: float = 1.5,
        rear_axle_x: float = REAR_AXLE_X_M,
        creep_after_s: float | None = 4.0,
        creep_speed: float = 2.0,
        red_light_speed: float | None = 3.0,
    ) -> None:
        if not 0 < lookahead_min <= lookahead_max:
            raise ValueError(
                f"PIDController: need 0 < lookahead_min <= lookahead_max, got {lookahead_min}, {lookahead_max}"
            )
        if wheelbase <= 0 or max_steer_angle <= 0:
            raise ValueError(
                f"PIDController: wheelbase and max_steer_angle must be > 0, got {wheelbase}, {max_steer_angle}"
            )
        if not 0 < max_throttle <= 1:
            raise ValueError(f"PIDController: max_throttle must lie in (0, 1], got {max_throttle}")
        self.lateral = lateral or PID(kp=1.0, ki=0.0, kd=0.0, dt=dt)
        self.longitudinal = longitudinal or PID(kp=0.5, ki=0.5, kd=0.0, dt=dt)
        self.wheelbase, self.max_steer_angle = wheelbase, max_steer_angle
        self.lookahead_time, self.lookahead_min, self.lookahead_max = lookahead_time, lookahead_min, lookahead_max
        self.max_throttle, self.brake_speed, self.brake_ratio = max_throttle, brake_speed, brake_ratio
        self.stop_min_distance, self.stop_time_gap = stop_min_distance, stop_time_gap
        self.rear_axle_x = rear_axle_x
        if creep_after_s is not None and (creep_after_s <= 0 or creep_speed <= brake_speed):
            raise ValueError(
                f"PIDController: need creep_after_s > 0 s and creep_speed > brake_speed, got {creep_after_s}, "
                f"{creep_speed}"
            )
        self.creep_after_s, self.creep_speed, self.dt = creep_after_s, creep_speed, dt
        if red_light_speed is not None and red_light_speed < 0:
            raise ValueError(f"PIDController: red_light_speed must be >= 0 m/s or None, got {red_light_speed}")
        self.red_light_speed = red_light_speed
        self._standing_steps = 0  # control steps the ego has stood still

    def reset(self) -> None:
        self.lateral.reset()
        self.longitudinal.reset()
        self._standing_steps = 0

    def step(self, plan: PlannedPath, ego_speed: float) -> VehicleControl:
        """One control step for the current plan and measured ego speed (m/s)."""
        if plan.num_points == 0:
            return VehicleControl(steer=0.0, throttle=0.0, brake=1.0)
        path = plan.path.double().cpu().numpy()[:, :2]
        speed = max(float(ego_speed), 0.0)
        rear_axle = np.array([[self.rear_axle_x, 0.0]])
        steer = self._steer(path - rear_axle, float(project_to_polyline(rear_axle, path)[1][0]), speed)
        ego_s = float(project_to_polyline(np.zeros((1, 2)), path)[1][0])
        self._standing_steps = self._standing_steps + 1 if speed < 0.1 else 0
        if self._must_stop(plan, path, ego_s, speed):
            return VehicleControl(steer=steer, throttle=0.0, brake=1.0)
        target = max(plan.speed, 0.0)
        creeping = self.creep_after_s is not None and self._standing_steps * self.dt >= self.creep_after_s
        if creeping and plan.signal != Signal.RED:
            target = max(target, self.creep_speed)
        if target < self.brake_speed or speed > self.brake_ratio * target:
            return VehicleControl(steer=steer, throttle=0.0, brake=1.0)
        throttle = float(np.clip(self.longitudinal.step(target - speed), 0.0, self.max_throttle))
        return VehicleControl(steer=steer, throttle=throttle, brake=0.0)

    def _steer(self, path: np.ndarray, axle_s: float, speed: float) -> float:
        """Steer from the look-ahead point; ``path [K, 2]`` relative to the rear axle, ``axle_s`` its arc length."""
        lookahead = float(np.clip(self.lookahead_time * speed, self.lookahead_min, self.lookahead_max))
        x, y = point_at_arc_length(path, axle_s + lookahead)
        dist2 = x * x + y * y
        if dist2 < 1e-2:
            return 0.0
        curvature = 2.0 * y / dist2
        wheel_angle = math.atan(self.wheelbase * curvature)
        left = self.lateral.step(wheel_angle / self.max_steer_angle)
        return float(np.clip(-left, -1.0, 1.0))

    def blocked(self, plan: PlannedPath, ego_speed: float) -> bool:
        """Whether an occupied point of ``plan`` lies ahead of the ego within its stopping reach
        (``stop_min_distance + stop_time_gap · v`` metres of path), the occupancy part of the brake rule."""
        if plan.num_points == 0:
            return False
        path = plan.path.double().cpu().numpy()[:, :2]
        ego_s = float(project_to_polyline(np.zeros((1, 2)), path)[1][0])
        return self._blocked(plan, path, ego_s, max(float(ego_speed), 0.0))

    def _must_stop(self, plan: PlannedPath, path: np.ndarray, ego_s: float, speed: float) -> bool:
        if plan.signal == Signal.RED and (self.red_light_speed is None or plan.speed < self.red_light_speed):
            return True
        return self._blocked(plan, path, ego_s, speed)

    def _blocked(self, plan: PlannedPath, path: np.ndarray, ego_s: float, speed: float) -> bool:
        occupied = plan.occupied.cpu().numpy()
        if not occupied.any():
            return False
        ahead = cumulative_length(path)[occupied] - ego_s
        reach = self.stop_min_distance + self.stop_time_gap * speed
        return bool(((ahead >= 0) & (ahead <= reach)).any())
