"""Kinematic bicycle model driven by CARLA-style controls (tests, offline checks).

State in a world frame (x, y metres, yaw radians counter-clockwise, speed
m/s), the reference point at the rear axle. One step of ``dt`` seconds:

    delta = -steer * max_steer_angle        (CARLA: steer > 0 turns right)
    a     = throttle * max_accel - brake * max_decel - drag * v
    x += v cos(yaw) dt ;  y += v sin(yaw) dt ;  yaw += v / wheelbase * tan(delta) dt
    v = max(0, v + a dt)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lfp_lightning.ego import WHEELBASE_M
from lfp_lightning.planning.controller import VehicleControl

__all__ = ["BicycleState", "KinematicBicycle"]


@dataclass(frozen=True)
class BicycleState:
    """Rear-axle pose in the world frame (metres, radians) and speed (m/s)."""

    x: float
    y: float
    yaw: float
    speed: float


class KinematicBicycle:
    """Rear-axle kinematic bicycle (see module docstring for the equations)."""

    def __init__(
        self,
        wheelbase: float = WHEELBASE_M,
        max_steer_angle: float = 0.7,
        max_accel: float = 3.0,
        max_decel: float = 8.0,
        drag: float = 0.1,
        dt: float = 0.05,
    ) -> None:
        for name, value in (
            ("wheelbase", wheelbase),
            ("max_steer_angle", max_steer_angle),
            ("max_accel", max_accel),
            ("max_decel", max_decel),
            ("dt", dt),
        ):
            if value <= 0:
                raise ValueError(f"KinematicBicycle: {name} must be > 0, got {value}")
        if drag < 0:
            raise ValueError(f"KinematicBicycle: drag must be >= 0 1/s, got {drag}")
        self.wheelbase, self.max_steer_angle = wheelbase, max_steer_angle
        self.max_accel, self.max_decel, self.drag, self.dt = max_accel, max_decel, drag, dt

    def step(self, state: BicycleState, control: VehicleControl) -> BicycleState:
        """Advance ``state`` by one ``dt`` under ``control``."""
        delta = -float(np.clip(control.steer, -1.0, 1.0)) * self.max_steer_angle
        accel = control.throttle * self.max_accel - control.brake * self.max_decel - self.drag * state.speed
        x = state.x + state.speed * math.cos(state.yaw) * self.dt
        y = state.y + state.speed * math.sin(state.yaw) * self.dt
        yaw = state.yaw + state.speed / self.wheelbase * math.tan(delta) * self.dt
        return BicycleState(x, y, yaw, max(0.0, state.speed + accel * self.dt))

    @staticmethod
    def to_ego_frame(state: BicycleState, points: ArrayLike, origin_x: float = 0.0) -> NDArray[np.float64]:
        """World points ``[K, 2|3]`` in the ego frame (x forward, y left) as ``[K, 3]``.

        The ego frame's origin lies ``origin_x`` metres ahead of the rear axle
        (0: the rear axle; half the wheelbase: about the footprint centre that
        SimTown's labels use).
        """
        world = np.asarray(points, dtype=np.float64)
        if world.ndim != 2 or world.shape[1] not in (2, 3):
            raise ValueError(f"to_ego_frame: points must be [K, 2] or [K, 3], got {list(world.shape)}")
        dx, dy = world[:, 0] - state.x, world[:, 1] - state.y
        cos, sin = math.cos(state.yaw), math.sin(state.yaw)
        z = world[:, 2] if world.shape[1] == 3 else np.zeros(world.shape[0])
        return np.stack([cos * dx + sin * dy - origin_x, -sin * dx + cos * dy, z], axis=1)
