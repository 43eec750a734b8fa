"""Reference agents for the closed-loop runner: a privileged route expert and an always-braking agent.

``RouteExpertAgent`` uses only GNSS, IMU and speedometer for its own pose (as
LFPAgent does) plus privileged world access (``attach_world``): the dense route
(the leaderboard's ``global_plan_world_coord``), the light state of the next
stop line and the footprints of other actors. It builds a ``PlannedPath`` —
the route ahead in the ego frame (``horizon_m``); points flagged occupied
where an actor's footprint, grown by ``occupancy_margin_m`` along the actor
and by the ego's half width across it, covers them (a pedestrian standing on a
sidewalk or walking area only where the ego's body, ``body_half_width_m``, would
touch it: SUMO's walking areas overlap the kerb corners of lanes, and walkers
waiting there would otherwise block the ego forever); the signal RED only when a
red stop line (or a yellow one it can still stop for) is within braking
distance; a target speed limited by ``cruise_speed`` and the path curvature —
and hands it to the same ``PIDController`` LFPAgent uses.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch

from lfp_lightning.agents.carla_io import GeoReference, flip_y
from lfp_lightning.agents.lfp_agent import ego_pose_from_carla, make_control, speed_from_carla
from lfp_lightning.closed_loop.runner.world_view import WorldView
from lfp_lightning.core.ego import REAR_AXLE_X_M
from lfp_lightning.core.label_classes import Agent, Signal
from lfp_lightning.core.polyline import cumulative_length, project_to_polyline
from lfp_lightning.planning import PIDController, PlannedPath

__all__ = ["AlwaysBrakeAgent", "RouteExpertAgent", "SumoPassengerAgent"]

_POSE0 = {"x": 0.0, "y": 0.0, "z": 0.0, "roll": 0.0, "pitch": 0.0, "yaw": 0.0}
_GNSS_IMU_SPEED = [
    {"type": "sensor.other.gnss", **_POSE0, "id": "gps"},
    {"type": "sensor.other.imu", **_POSE0, "id": "imu"},
    {"type": "sensor.speedometer", "reading_frequency": 20, "id": "speed"},
]


class AlwaysBrakeAgent:
    """Never moves (a sanity check: RC ≈ 0, the route ends blocked or timed out)."""

    def sensors(self) -> list[dict[str, Any]]:
        return [dict(s) for s in _GNSS_IMU_SPEED]

    def set_global_plan(self, global_plan_gps: Sequence[Any], global_plan_world_coord: Sequence[Any]) -> None:
        pass

    def run_step(self, input_data: Mapping[str, Any], timestamp: float) -> Any:
        return make_control(0.0, 0.0, 1.0)


class SumoPassengerAgent(AlwaysBrakeAgent):
    """The agent of the SUMO-expert reference: run it with ``ego_motion.SumoDriverMotion``, which ignores its
    (always-braking) controls and lets SUMO's driver move the ego. Reads only GNSS, IMU and speed."""


class RouteExpertAgent:
    """Privileged route follower (see module docstring)."""

    def __init__(
        self,
        controller: PIDController | None = None,
        cruise_speed: float = 8.0,
        max_lateral_accel: float = 2.0,
        horizon_m: float = 40.0,
        occupancy_margin_m: float = 1.0,
        ego_half_width_m: float = 1.05,
        body_half_width_m: float = 0.95,
        comfortable_decel: float = 3.0,
        geo: GeoReference | None = None,
        rear_axle_x: float = REAR_AXLE_X_M,
    ) -> None:
        positive = {
            "cruise_speed": cruise_speed,
            "max_lateral_accel": max_lateral_accel,
            "horizon_m": horizon_m,
            "comfortable_decel": comfortable_decel,
        }
        for name, value in positive.items():
            if not value > 0:
                raise ValueError(f"RouteExpertAgent: {name} must be > 0, got {value}")
        # its signal is privileged and binding (red only within its stopping distance): brake on every red
        self.controller = controller or PIDController(rear_axle_x=rear_axle_x, red_light_speed=None)
        self.cruise_speed, self.max_lateral_accel = cruise_speed, max_lateral_accel
        self.horizon_m, self.margin, self.half_width = horizon_m, occupancy_margin_m, ego_half_width_m
        self.decel = comfortable_decel
        self.body_half_width = body_half_width_m
        self.geo = geo or GeoReference()
        self.world: WorldView | None = None
        self.route = np.zeros((0, 2))
        self.last_plan: PlannedPath | None = None  # the plan of the last step (for recordings)

    def sensors(self) -> list[dict[str, Any]]:
        return [dict(s) for s in _GNSS_IMU_SPEED]

    def attach_world(self, view: WorldView) -> None:
        self.world = view

    def set_global_plan(self, global_plan_gps: Sequence[Any], global_plan_world_coord: Sequence[Any]) -> None:
        """Keeps the dense world route (CARLA world points → right-handed)."""
        if len(global_plan_world_coord) < 2:
            raise ValueError(
                f"RouteExpertAgent.set_global_plan: need >= 2 world route points, got {len(global_plan_world_coord)}"
            )
        points = np.array([np.asarray(p, dtype=np.float64)[:2] for p, _ in global_plan_world_coord])
        self.route = flip_y(points)
        self.controller.reset()

    def run_step(self, input_data: Mapping[str, Any], timestamp: float) -> Any:
        if self.world is None or len(self.route) < 2:
            raise RuntimeError("RouteExpertAgent: needs attach_world() and set_global_plan() first")
        position, yaw = ego_pose_from_carla(input_data, self.geo)
        speed = speed_from_carla(input_data)
        plan = self.plan(position, yaw, speed)
        control = self.controller.step(plan, speed)
        self.last_plan = plan
        return make_control(control.steer, control.throttle, control.brake)

    def plan(self, position: np.ndarray, yaw: float, speed: float) -> PlannedPath:
        """The expert's ``PlannedPath`` for an ego at ``position`` (agent world) with heading ``yaw``."""
        _, s = project_to_polyline(position[None], self.route)
        ego_arc = float(s[0])
        arc = cumulative_length(self.route)
        keep = (arc >= ego_arc - 3.0) & (arc <= ego_arc + self.horizon_m)
        path_world = self.route[keep]
        c, sn = math.cos(yaw), math.sin(yaw)
        d = path_world - position
        path_ego = np.stack([c * d[:, 0] + sn * d[:, 1], -sn * d[:, 0] + c * d[:, 1], np.zeros(len(d))], axis=1)
        return PlannedPath(
            torch.as_tensor(path_ego, dtype=torch.float32),
            torch.as_tensor(self._occupied(path_world)),
            float(self._target_speed(path_world)),
            self._signal(speed),
        )

    def _occupied(self, path_world: np.ndarray) -> np.ndarray:
        occupied = np.zeros(len(path_world), dtype=bool)
        assert self.world is not None
        offset = np.asarray(self.world.offset)
        for actor, actor_id in zip(self.world.actors, self.world.actor_ids, strict=True):
            margin, half_width = self.margin, self.half_width
            if actor.kind == int(Agent.PEDESTRIAN) and not self.world.pedestrian_on_road(actor_id):
                # blocks only where the ego's body would touch it (0.5 m along: the path's point spacing)
                margin, half_width = 0.5, self.body_half_width
            rel = path_world - (actor.center[:2] - offset)
            c, sn = math.cos(actor.yaw), math.sin(actor.yaw)
            along, across = rel[:, 0] * c + rel[:, 1] * sn, -rel[:, 0] * sn + rel[:, 1] * c
            inside = (np.abs(along) <= actor.size[0] / 2 + margin) & (np.abs(across) <= actor.size[1] / 2 + half_width)
            occupied |= inside
        return occupied

    def _signal(self, speed: float) -> Signal:
        assert self.world is not None
        stop_distance = 2.0 + speed * speed / (2.0 * self.decel) + 4.0
        state, distance = self.world.light_ahead(stop_distance + 2.3)
        if state in ("r", "R"):
            return Signal.RED
        if state in ("y", "Y") and distance > speed * speed / (2.0 * 6.0):
            return Signal.RED
        return Signal.NONE

    def _target_speed(self, path_world: np.ndarray) -> float:
        diffs = np.diff(path_world, axis=0)
        span = 5  # points (≈ 5 m): smooths the heading steps where lanes join
        if len(diffs) <= span:
            return self.cruise_speed
        heading = np.unwrap(np.arctan2(diffs[:, 1], diffs[:, 0]))
        arc = cumulative_length(path_world, planar=False)[:-1]
        curvature = np.abs(heading[span:] - heading[:-span]) / np.maximum(arc[span:] - arc[:-span], 1e-3)
        kappa = float(curvature.max())
        if kappa < 1e-4:
            return self.cruise_speed
        return float(min(self.cruise_speed, math.sqrt(self.max_lateral_accel / kappa)))
