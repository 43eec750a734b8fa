"""PIDController driving the ego's vehicle model (the closed loop's): path tracking, red light, occupied path, sign
convention."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from lfp_lightning.core.ego import REAR_AXLE_X_M
from lfp_lightning.core.polyline import project_to_polyline, sample_by_spacing
from lfp_lightning.core.structures import Signal
from lfp_lightning.planning import PIDController, PlannedPath, VehicleControl, VehicleModel, VehicleParams, VehicleState
from planning_helpers import arc, segment, straight, world_to_ego_frame

DT = 0.05


def _s_curve() -> np.ndarray:
    """World path: 20 m straight, left arc R = 25 m over 90°, right arc R = 30 m over 90°, 100 m straight."""
    first = straight(0, 20, 0.0)
    left = arc((20.0, 25.0), 25.0, -np.pi / 2, 0.0)
    right = arc((75.0, 25.0), 30.0, np.pi, np.pi / 2)
    last = segment((75.0, 55.0), (175.0, 55.0))
    return sample_by_spacing(np.concatenate([first, left[1:], right[1:], last[1:]]), 2.0)


def _drive(
    world_path,
    steps,
    speed_target=8.0,
    signal_at=None,
    occupied_world=None,
    start_speed=0.0,
    origin_x=-REAR_AXLE_X_M,
    red_light_speed=3.0,
):
    """Closed loop; the ego frame's origin is ``origin_x`` m ahead of the rear axle (default: footprint centre).
    ``speed_target`` is a number or a function of the ``VehicleState`` (the speed head)."""
    car = VehicleModel(VehicleParams(dt=DT))
    controller = PIDController(dt=DT, rear_axle_x=-origin_x, red_light_speed=red_light_speed)
    state = VehicleState(0.0, 0.0, 0.0, start_speed)
    states, controls = [], []
    for _ in range(steps):
        ego = world_to_ego_frame(state, world_path, origin_x)
        visible = (ego[:, 0] > -5) & (ego[:, 0] < 60)
        occupied = np.zeros(len(world_path), bool)
        if occupied_world is not None:
            occupied = np.linalg.norm(world_path[:, :2] - occupied_world, axis=1) < 1.0
        signal = signal_at(state) if signal_at else Signal.GREEN
        target = speed_target(state) if callable(speed_target) else speed_target
        plan = PlannedPath(
            torch.as_tensor(ego[visible], dtype=torch.float32), torch.as_tensor(occupied[visible]), target, signal
        )
        control = controller.step(plan, state.speed)
        assert -1 <= control.steer <= 1 and 0 <= control.throttle <= 1 and control.brake in (0.0, 1.0)
        state = car.step(state, control)
        states.append(state)
        controls.append(control)
    return states, controls


@pytest.mark.parametrize("origin_x", [-REAR_AXLE_X_M, 0.0])
def test_tracks_a_curved_path_within_half_a_metre(origin_x):
    path = _s_curve()
    states, _ = _drive(path, steps=int(22 / DT), origin_x=origin_x)
    xy = np.array([[s.x, s.y] for s in states])
    lateral, progress = project_to_polyline(xy, path)
    assert progress[-1] > 140.0, "the car must drive through both curves"
    assert lateral.max() < 0.5, f"max lateral error {lateral.max():.3f} m"
    speeds = np.array([s.speed for s in states])
    assert abs(speeds[len(speeds) // 2 :].mean() - 8.0) < 0.5


STOP_LINE = 60.0


def _red_before_the_line(state: VehicleState) -> Signal:  # the light governs the lane within 25 m of its line
    return Signal.RED if STOP_LINE - 25.0 < state.x < STOP_LINE else Signal.GREEN


def _slowing_speed_head(state: VehicleState) -> float:  # the expert slows to 1.5 m/s in the last 15 m
    return 8.0 if state.x + 3.9 < STOP_LINE - 15.0 else 1.5


@pytest.mark.parametrize(
    ("speed_head", "red_light_speed"), [(8.0, None), (_slowing_speed_head, 3.0)], ids=["brake-on-red", "speed-agrees"]
)
def test_stops_before_a_red_light(speed_head, red_light_speed):
    path = sample_by_spacing(straight(0, 120, 0.0), 2.0)
    states, controls = _drive(
        path, steps=int(25 / DT), signal_at=_red_before_the_line, speed_target=speed_head,
        red_light_speed=red_light_speed,
    )  # fmt: skip
    x = np.array([s.x for s in states])
    v = np.array([s.speed for s in states])
    assert v[np.searchsorted(x, STOP_LINE - 25.0)] > 6.0, "it approached at speed"
    assert x.max() + 3.9 < STOP_LINE  # the front bumper (3.9 m ahead of the rear axle) stays behind the line
    assert v[-1] < 0.05 and controls[-1].brake == 1.0 and controls[-1].throttle == 0.0
    if red_light_speed is not None:  # it stopped where the speed head slowed, not 25 m before the line
        assert x.max() + 3.9 > STOP_LINE - 15.0


def test_a_red_light_the_speed_head_drives_towards_does_not_brake():
    """A red light 25 m ahead with the speed head at cruise: the expert drives on, so does the controller."""
    path = sample_by_spacing(straight(0, 120, 0.0), 2.0)
    states, _ = _drive(path, steps=int(8 / DT), signal_at=_red_before_the_line, start_speed=8.0)
    assert min(s.speed for s in states) > 6.0


def test_stops_before_an_occupied_path_point():
    path = sample_by_spacing(straight(0, 120, 0.0), 2.0)
    obstacle = np.array([70.0, 0.0])
    states, _ = _drive(path, steps=int(25 / DT), occupied_world=obstacle)
    centre = np.array([s.x for s in states]) - REAR_AXLE_X_M  # the ego-frame origin (footprint centre)
    assert centre.max() < obstacle[0] - 3.0 and states[-1].speed < 0.05
    assert centre.max() > obstacle[0] - 15.0  # it drove up to the obstacle


@pytest.mark.parametrize(
    "station_x, speed, blocked",
    [(3.0, 0.0, True), (5.0, 0.0, False), (5.0, 2.0, True), (10.0, 4.0, True), (12.0, 4.0, False), (-2.0, 0.0, False)],
)
def test_blocked_is_the_brake_rule_for_occupancy(station_x, speed, blocked):
    """``blocked``: an occupied path point 0 .. 4 m + 1.5 s * v ahead; ``step`` brakes exactly then (green, v* 8)."""
    points = np.stack([np.arange(-4.0, 40.0, 1.0), np.zeros(44), np.zeros(44)], axis=1)
    occupied = np.isclose(points[:, 0], station_x)
    plan = PlannedPath(torch.as_tensor(points, dtype=torch.float32), torch.as_tensor(occupied), 8.0, Signal.GREEN)
    controller = PIDController(dt=DT)
    assert controller.blocked(plan, speed) is blocked
    assert (controller.step(plan, speed).brake == 1.0) is blocked
    empty = PlannedPath(torch.zeros(0, 3), torch.zeros(0, dtype=torch.bool), 8.0, Signal.GREEN)
    assert controller.blocked(empty, speed) is False


def _one_step(points, speed=5.0, signal=Signal.GREEN, target=8.0) -> VehicleControl:
    plan = PlannedPath(
        torch.as_tensor(points, dtype=torch.float32), torch.zeros(len(points), dtype=torch.bool), target, signal
    )
    return PIDController(dt=DT).step(plan, speed)


def test_carla_sign_convention_left_is_negative():
    left = arc((0.0, 20.0), 20.0, -np.pi / 2, 0.0, n=30)  # bends towards +y (left in the ego frame)
    right = left * np.array([1.0, -1.0, 1.0])
    assert _one_step(left).steer < -0.05
    assert _one_step(right).steer > 0.05
    assert _one_step(straight(0, 30, 0.0)).steer == pytest.approx(0.0)


def test_longitudinal_rules():
    road = straight(0, 30, 0.0)
    go = _one_step(road, speed=2.0)
    assert go.throttle > 0 and go.brake == 0.0
    assert _one_step(road, speed=10.0, target=8.0).brake == 1.0  # too fast
    assert _one_step(road, speed=0.0, target=0.1).brake == 1.0  # told to stop
    assert _one_step(road, signal=Signal.RED, target=2.0).brake == 1.0  # red, and the speed head slows
    assert _one_step(road, signal=Signal.RED, target=8.0).brake == 0.0  # red ahead, the expert would drive on
    assert _one_step(road, signal=Signal.YELLOW).brake == 0.0
    empty = PlannedPath(torch.zeros(0, 3), torch.zeros(0, dtype=torch.bool), 8.0, Signal.GREEN)
    assert PIDController().step(empty, 3.0) == VehicleControl(0.0, 0.0, 1.0)


def test_world_to_ego_frame_helper():
    state = VehicleState(1.0, 1.0, math.pi / 2, 0.0)  # rear axle at (1, 1), heading +y
    assert np.allclose(world_to_ego_frame(state, np.array([[1.0, 3.0]])), [[2.0, 0.0, 0.0]])
    assert np.allclose(world_to_ego_frame(state, np.array([[1.0, 3.0]]), origin_x=1.5), [[0.5, 0.0, 0.0]])


def test_planned_path_rejects_bad_fields():
    with pytest.raises(ValueError, match=r"PlannedPath\.path"):
        PlannedPath(torch.zeros(4, 2), torch.zeros(4, dtype=torch.bool), 1.0, Signal.NONE)
    with pytest.raises(ValueError, match=r"PlannedPath\.occupied"):
        PlannedPath(torch.zeros(4, 3), torch.zeros(3, dtype=torch.bool), 1.0, Signal.NONE)
    with pytest.raises(ValueError, match=r"PlannedPath\.speed"):
        PlannedPath(torch.zeros(4, 3), torch.zeros(4, dtype=torch.bool), float("nan"), Signal.NONE)


def test_creeps_after_standing_when_only_the_predicted_speed_says_stop():
    path = torch.tensor([[float(x), 0.0, 0.0] for x in range(0, 30, 2)])
    plan = PlannedPath(path, torch.zeros(path.shape[0], dtype=torch.bool), 0.1, Signal.GREEN)  # v* = 0.1 m/s
    controller = PIDController(dt=0.05, creep_after_s=1.0, creep_speed=2.0)
    controls = [controller.step(plan, ego_speed=0.0) for _ in range(25)]
    assert all(c.brake == 1.0 for c in controls[:19]) and controls[-1].throttle > 0 and controls[-1].brake == 0.0
    red = PlannedPath(path, torch.zeros(path.shape[0], dtype=torch.bool), 0.1, Signal.RED)
    assert all(controller.step(red, ego_speed=0.0).brake == 1.0 for _ in range(40))  # a red light is never crept
    assert PIDController(creep_after_s=None).step(plan, 0.0).brake == 1.0
    with pytest.raises(ValueError, match="creep"):
        PIDController(creep_after_s=1.0, creep_speed=0.1)
