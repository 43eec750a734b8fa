"""LFPAgent on CARLA-format input: conversion to SensorBatch, planner targets, valid controls."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
import torch

from lfp_lightning.agents.carla_io import GeoReference, compass_from_yaw, ego_to_carla_lidar, flip_y, rgb_to_bgra
from lfp_lightning.agents.lfp_agent import (
    LFPAgent,
    ego_pose_from_carla,
    get_entry_point,
    move_plan,
    sensor_batch_from_carla,
)
from lfp_lightning.core.ego import REAR_AXLE_X_M
from lfp_lightning.core.polyline import project_to_polyline
from lfp_lightning.core.structures import Signal
from lfp_lightning.data.rig import SensorRig
from lfp_lightning.planning import DoubleEdgeInterpreter, PIDController, PlannedPath
from lfp_lightning.variants import build

GEO = GeoReference()


def carla_input(rig, position_rh, yaw, speed, rng, lidar_ego=None):
    """CARLA-format input_data for an ego at ``position_rh`` (right-handed world) heading ``yaw``."""
    h, w = rig.image_size
    data = {}
    for camera in rig.cameras:
        data[f"rgb_{camera.name}"] = (0, rgb_to_bgra(rng.integers(0, 256, (h, w, 3), dtype=np.uint8)))
    if lidar_ego is None:
        lidar_ego = np.concatenate([rng.uniform(-20, 40, (500, 3)), rng.uniform(0, 1, (500, 1))], axis=1)
    data["lidar"] = (0, ego_to_carla_lidar(lidar_ego.astype(np.float32), rig.lidar))
    cx, cy = flip_y(position_rh)
    data["gps"] = (0, np.array(GEO.to_gnss(float(cx), float(cy), 0.0)))
    data["imu"] = (0, np.array([0, 0, 9.81, 0, 0, 0, compass_from_yaw(yaw)]))
    data["speed"] = (0, {"speed": speed})
    return data


def gnss_plan(points_rh):
    plan = []
    for x, y in points_rh:
        cx, cy = flip_y([x, y])
        lat, lon, z = GEO.to_gnss(float(cx), float(cy), 0.0)
        plan.append(({"lat": lat, "lon": lon, "z": z}, 4))
    return plan


def test_pose_from_carla_readings():
    rig = SensorRig.default()
    data = carla_input(rig, [120.0, -40.0], 0.6, 3.0, np.random.default_rng(0))
    position, yaw = ego_pose_from_carla(data, GEO)
    assert position == pytest.approx([120.0, -40.0], abs=1e-6)
    assert yaw == pytest.approx(0.6)


def test_sensor_batch_from_carla_keeps_geometry_and_colours():
    rig = SensorRig.default()
    rng = np.random.default_rng(1)
    lidar = np.array([[10.0, 3.0, 0.2, 0.5], [-5.0, -2.0, 1.0, 0.1]])
    data = carla_input(rig, [0.0, 0.0], 0.0, 2.0, rng, lidar_ego=lidar)
    batch = sensor_batch_from_carla(data, rig, np.array([12.0, -1.0]), 2.0)
    assert batch.images.shape == (1, 4, 3, *rig.image_size) and batch.images.dtype == torch.uint8
    front_bgra = data["rgb_front"][1]
    assert torch.equal(batch.images[0, 0, 0], torch.from_numpy(front_bgra[..., 2].copy()))  # R from BGRA index 2
    np.testing.assert_allclose(batch.lidar[0].numpy(), lidar, atol=1e-5)
    assert batch.lidar_counts.tolist() == [2]
    assert batch.target_point.tolist() == [[12.0, -1.0]] and batch.ego_speed.tolist() == [2.0]
    np.testing.assert_allclose(batch.extrinsics[0].numpy(), rig.extrinsics())
    data["rgb_left"] = (0, data["rgb_left"][1][:, :-1])
    with pytest.raises(ValueError, match="rgb_left"):
        sensor_batch_from_carla(data, rig, np.zeros(2), 0.0)


def test_lfp_agent_run_step_returns_valid_controls_and_targets_ahead():
    torch.manual_seed(0)
    agent = LFPAgent(net=build("D", "tiny"))
    agent.setup(None)
    assert get_entry_point() == "LFPAgent"
    assert {s["id"] for s in agent.sensors()} >= {"rgb_front", "lidar", "gps", "imu", "speed"}
    # ego at (50, 20) heading north (yaw = pi/2); the route runs north
    route = [(50.0, 20.0 + 0.7 * k) for k in range(0, 172)]  # points 0.7 m apart
    agent.set_global_plan(gnss_plan(route), None)
    rng = np.random.default_rng(2)
    # the same steps done by hand with the documented parts: network -> interpreter -> controller (its own state)
    interpreter, controller = DoubleEdgeInterpreter(), PIDController(rear_axle_x=REAR_AXLE_X_M)
    for step in range(2):
        data = carla_input(agent.rig, [50.0, 20.0 + step * 0.3], math.pi / 2, 1.0, rng)
        control = agent.run_step(data, 0.05 * step)
        # waypoints are kept every 40 m of route: the first is the point 58 x 0.7 = 40.6 m on, straight ahead
        assert agent.last_target_ego == pytest.approx([40.6 - 0.3 * step, 0.0], abs=1e-3)
        sensors = sensor_batch_from_carla(data, agent.rig, agent.last_target_ego, 1.0)
        with torch.no_grad():
            output = agent.net(sensors)
        expected = controller.step(interpreter(output, sensors.target_point)[0], 1.0)
        assert (control.steer, control.throttle, control.brake) == (expected.steer, expected.throttle, expected.brake)
        assert torch.equal(agent.last_output.lanes.points, output.lanes.points)
    assert agent.last_plan is not None and agent.last_output.lanes.points.shape[1] == 12
    agent.destroy()
    with pytest.raises(RuntimeError, match="set_global_plan"):
        agent.run_step(carla_input(agent.rig, [50.0, 20.0], math.pi / 2, 1.0, rng), 1.0)


def test_lfp_agent_needs_a_network():
    agent = LFPAgent()
    with pytest.raises(ValueError, match="checkpoint"):
        agent.setup(None)
    with pytest.raises(ValueError, match="does not exist"):
        agent.setup("/nonexistent/model.ckpt")


class _ControlLog(LFPAgent):
    """LFPAgent that keeps the controls it returned."""

    def __init__(self, net):
        super().__init__(net=net)
        self.controls = []

    def run_step(self, input_data, timestamp):
        control = super().run_step(input_data, timestamp)
        self.controls.append(control)
        return control


@pytest.mark.slow
def test_lfp_agent_drives_in_simtown_with_rendered_sensors(eval_town, short_suite):
    from lfp_lightning.closed_loop.runner.runner import ClosedLoopRunner, RunnerConfig
    from lfp_lightning.planning.vehicle import VehicleControl

    route = short_suite[0]
    torch.manual_seed(0)
    agent = _ControlLog(build("D", "tiny"))
    runner = ClosedLoopRunner(eval_town, config=RunnerConfig(seed=0, warmup_s=2.0, max_steps=10))
    started = time.perf_counter()
    score = runner.run_route(route, agent)
    runner.close()
    assert score.meta["steps"] == 10 and len(agent.controls) == 10
    # the ego moved by the agent's controls alone: replay them through the vehicle model from the route's start
    heading = route.points[1, :2] - route.points[0, :2]
    state = runner.vehicle.from_centre(*route.points[0, :2], math.atan2(heading[1], heading[0]))
    for control in agent.controls:
        state = runner.vehicle.step(state, VehicleControl(control.steer, control.throttle, control.brake))
    assert score.meta["final_position"] == pytest.approx(list(runner.vehicle.centre(state)), abs=1e-9)
    assert score.meta["final_speed"] == pytest.approx(state.speed, abs=1e-12)
    # route completion from where the ego ended: its arc length along the dense route (points about 1 m apart)
    _, along = project_to_polyline(np.asarray([score.meta["final_position"]]), route.points[:, :2])
    length = float(np.linalg.norm(np.diff(route.points, axis=0), axis=1).sum())
    assert score.route_completion == pytest.approx(100.0 * float(along[0]) / length, abs=100.0 * 1.5 / length)
    print(
        f"LFPAgent tiny closed loop: {score.meta['steps_per_second']:.2f} steps/s "
        f"({time.perf_counter() - started:.1f} s incl. setup)"
    )


class _ProbeAgent(LFPAgent):
    """Declares LFPAgent's sensors, converts the runner's CARLA-format data, brakes; keeps what it saw."""

    def __init__(self):
        super().__init__(net=torch.nn.Identity())
        self.seen = []

    def run_step(self, input_data, timestamp):
        position, yaw = ego_pose_from_carla(input_data, self.geo)
        batch = sensor_batch_from_carla(input_data, self.rig, np.zeros(2), 0.0)
        self.seen.append((position, yaw, batch, input_data))
        from lfp_lightning.agents.lfp_agent import make_control

        return make_control(0.0, 0.0, 1.0)


def test_runner_feeds_lfp_agent_carla_format_sensors(eval_town, short_suite):
    from lfp_lightning.closed_loop.routes import net_offset
    from lfp_lightning.closed_loop.runner.runner import ClosedLoopRunner, RunnerConfig

    route = short_suite[0]
    agent = _ProbeAgent()
    runner = ClosedLoopRunner(eval_town, config=RunnerConfig(seed=0, warmup_s=1.0, max_steps=2))
    runner.run_route(route, agent)
    runner.close()
    position, yaw, batch, raw = agent.seen[0]
    start = route.points[0, :2] - np.asarray(net_offset(eval_town))  # the agent's world is SUMO minus netOffset
    assert position == pytest.approx(start, abs=1e-3)
    heading = route.points[1, :2] - route.points[0, :2]
    assert yaw == pytest.approx(math.atan2(heading[1], heading[0]), abs=1e-6)
    image = raw["rgb_front"][1]
    assert image.dtype == np.uint8 and image.shape == (128, 256, 4) and (image[..., 3] == 255).all()
    assert raw["lidar"][1].dtype == np.float32 and raw["lidar"][1].shape[1] == 4
    batch.validate()
    points = batch.lidar[0, : int(batch.lidar_counts[0])].numpy()
    near = (np.abs(points[:, 0]) < 8.0) & (np.abs(points[:, 1]) < 4.0)
    assert near.sum() > 20
    assert np.median(np.abs(points[near, 2])) < 0.3  # ground under the car is at ego z = 0 after conversion


def _pose_matrix(position, yaw):
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, position[0]], [s, c, position[1]], [0.0, 0.0, 1.0]])


def test_move_plan_keeps_the_path_where_it_is_in_the_world():
    rng = np.random.default_rng(3)
    path = torch.from_numpy(rng.uniform(-5, 30, (9, 3))).float()
    occupied = torch.from_numpy(rng.uniform(size=9) < 0.3)
    plan = PlannedPath(path, occupied, 6.5, Signal.RED)
    before, after = (np.array([12.0, -4.0]), 0.7), (np.array([13.1, -3.2]), 0.75)
    moved = move_plan(plan, before, after)
    # reference: homogeneous 2-D transforms, ego(after) <- world <- ego(before)
    xy1 = np.concatenate([path[:, :2].double().numpy(), np.ones((9, 1))], axis=1)
    expected = (np.linalg.inv(_pose_matrix(*after)) @ _pose_matrix(*before) @ xy1.T).T[:, :2]
    np.testing.assert_allclose(moved.path[:, :2].double().numpy(), expected, atol=1e-5)
    assert torch.equal(moved.path[:, 2], path[:, 2]) and moved.path.dtype == path.dtype
    assert torch.equal(moved.occupied, occupied) and moved.speed == 6.5 and moved.signal == Signal.RED
    same = move_plan(plan, before, before)
    np.testing.assert_allclose(same.path.numpy(), path.numpy(), atol=1e-5)


class _CountingNet(torch.nn.Module):
    def __init__(self, net):
        super().__init__()
        self.net, self.calls = net, 0

    def forward(self, sensors):
        self.calls += 1
        return self.net(sensors)


def test_lfp_agent_runs_the_network_every_perception_period_steps():
    torch.manual_seed(0)
    net = _CountingNet(build("D", "tiny"))
    agent = LFPAgent(net=net, perception_period=3)
    agent.setup(None)
    agent.set_global_plan(gnss_plan([(50.0, 20.0 + 0.7 * k) for k in range(172)]), None)
    rng = np.random.default_rng(4)
    controller = PIDController(rear_axle_x=REAR_AXLE_X_M)  # the same steps by hand, for the skipped ones
    wanted = []
    for step in range(7):
        wanted.append(agent.wants_perception())
        position, yaw = [50.0 + 0.02 * step, 20.0 + step * 0.4], math.pi / 2 + 0.01 * step
        data = carla_input(agent.rig, position, yaw, 2.0, rng)
        if not wanted[-1]:  # no cameras, no LiDAR on a step without perception
            data = {k: v for k, v in data.items() if k in ("gps", "imu", "speed")}
        if step % 3 == 0:
            made_at = ego_pose_from_carla(data, agent.geo)
        control = agent.run_step(data, 0.05 * step)
        if step % 3 == 0:
            perceived = agent.last_plan
            expected = controller.step(perceived, 2.0)
        else:
            plan = move_plan(perceived, made_at, ego_pose_from_carla(data, agent.geo))
            torch.testing.assert_close(agent.last_plan.path, plan.path)
            expected = controller.step(plan, 2.0)
        assert (control.steer, control.throttle, control.brake) == (expected.steer, expected.throttle, expected.brake)
    assert wanted == [True, False, False, True, False, False, True] and net.calls == 3
    agent.destroy()
    assert agent.wants_perception()
    with pytest.raises(ValueError, match="perception_period"):
        LFPAgent(net=net, perception_period=0)


class _PeriodProbe(_ProbeAgent):
    """LFPAgent's sensors; says it perceives on every other step; records which readings each step got; brakes."""

    def __init__(self):
        super().__init__()
        self.keys = []

    def wants_perception(self):
        return len(self.keys) % 2 == 0

    def run_step(self, input_data, timestamp):
        self.keys.append(set(input_data))
        from lfp_lightning.agents.lfp_agent import make_control

        return make_control(0.0, 0.0, 1.0)


def test_runner_renders_cameras_and_lidar_only_when_the_agent_perceives(eval_town, short_suite):
    from lfp_lightning.closed_loop.runner.runner import ClosedLoopRunner, RunnerConfig

    agent = _PeriodProbe()
    runner = ClosedLoopRunner(eval_town, config=RunnerConfig(seed=0, warmup_s=1.0, max_steps=4))
    runner.run_route(short_suite[0], agent)
    runner.close()
    scene = {"rgb_front", "rgb_left", "rgb_right", "rgb_rear", "lidar"}
    assert [scene <= keys for keys in agent.keys] == [True, False, True, False]
    assert all({"gps", "imu", "speed"} <= keys for keys in agent.keys)
    assert all(not scene & keys for keys in agent.keys[1::2])
