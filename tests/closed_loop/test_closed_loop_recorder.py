"""Closed-loop recorder: atomic MP4 writing, the bird's-eye view's geometry, and a recorded SUMO run."""

from __future__ import annotations

import math

import av
import numpy as np
import pytest
import torch

from lfp_lightning.agents.carla_io import GeoReference, compass_from_yaw, flip_y
from lfp_lightning.closed_loop.recording import bev
from lfp_lightning.closed_loop.recording.bev import LaneIndex, render_bev
from lfp_lightning.closed_loop.recording.recorder import RecordingAgent, VideoWriter
from lfp_lightning.closed_loop.routes import net_offset
from lfp_lightning.closed_loop.runner.expert import RouteExpertAgent
from lfp_lightning.closed_loop.runner.runner import ClosedLoopRunner, RunnerConfig
from lfp_lightning.core.structures import Agent, Signal
from lfp_lightning.data.rig import CameraSpec, LidarSpec, SensorRig
from lfp_lightning.planning import PlannedPath, VehicleControl
from lfp_lightning.simtown.scene import ActorBox

SIZE, RANGE = 200, 25.0  # 4 px/m
SCALE = SIZE / (2 * RANGE)
C = SIZE // 2


def _decode(path):
    with av.open(str(path)) as container:
        return [f.to_ndarray(format="rgb24") for f in container.decode(video=0)]


def _is(image, row, col, color, tol=0):
    return bool(np.all(np.abs(image[row, col].astype(int) - np.array(color)) <= tol))


# ------------------------------------------------------------------------------------------ VideoWriter
def test_video_writer_round_trip(tmp_path):
    path = tmp_path / "sub" / "route.mp4"
    colors = [(200, 30, 30), (30, 200, 30), (30, 30, 200)] * 4
    with VideoWriter(path, fps=20.0) as writer:
        for color in colors:
            writer.write(np.full((48, 64, 3), color, np.uint8))
        assert writer.temp_path is not None and writer.temp_path.name.startswith(".route.")
        assert writer.temp_path.suffix == ".mp4" and not path.exists()  # nothing under the final name yet
    frames = _decode(path)
    assert len(frames) == len(colors)
    assert all(f.shape == (48, 64, 3) for f in frames)
    for frame, color in zip(frames, colors, strict=True):
        assert np.abs(frame[8:40, 8:56].mean(axis=(0, 1)) - color).max() < 12  # yuv420p round trip
    assert sorted(p.name for p in path.parent.iterdir()) == ["route.mp4"]  # no temp file left
    with av.open(str(path)) as container:
        assert container.streams.video[0].average_rate == 20


def test_video_writer_pads_odd_sizes(tmp_path):
    with VideoWriter(tmp_path / "odd.mp4") as writer:
        for _ in range(3):
            writer.write(np.full((33, 51, 3), 128, np.uint8))
    frames = _decode(tmp_path / "odd.mp4")
    assert len(frames) == 3 and frames[0].shape == (34, 52, 3)


def test_video_writer_abort_and_bad_input(tmp_path):
    writer = VideoWriter(tmp_path / "a.mp4")
    for _ in range(3):
        writer.write(np.zeros((16, 16, 3), np.uint8))
    writer.abort()
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(RuntimeError, match="aborted"):
        writer.write(np.zeros((16, 16, 3), np.uint8))

    with pytest.raises(ZeroDivisionError), VideoWriter(tmp_path / "b.mp4") as failing:
        failing.write(np.zeros((16, 16, 3), np.uint8))
        _ = 1 / 0
    assert list(tmp_path.iterdir()) == []  # an exception in the with-block aborts

    writer = VideoWriter(tmp_path / "c.mp4")
    for bad in (np.zeros((16, 16, 3), np.float32), np.zeros((16, 16), np.uint8), np.zeros((16, 16, 4), np.uint8)):
        with pytest.raises(ValueError, match="uint8 \\[H, W, 3\\]"):
            writer.write(bad)
    writer.write(np.zeros((16, 16, 3), np.uint8))
    with pytest.raises(ValueError, match="size changed"):
        writer.write(np.zeros((16, 18, 3), np.uint8))
    writer.abort()
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(ValueError, match=r"\.mp4"):
        VideoWriter(tmp_path / "x.avi")
    with pytest.raises(RuntimeError, match="no frames"):
        VideoWriter(tmp_path / "empty.mp4").close()
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------------------------------ render_bev
def _plan(points, occupied):
    path = torch.tensor([[x, y, 0.0] for x, y in points], dtype=torch.float32)
    return PlannedPath(path, torch.tensor(occupied, dtype=torch.bool), 5.0, Signal.NONE)


def _mask(image, color):
    return np.all(image == np.array(color, np.uint8), axis=-1)


def test_bev_straight_plan_is_drawn_above_the_ego_and_occupied_points_red():
    points = [(float(x), 0.0) for x in range(0, 21)]
    occupied = [x == 15 for x in range(0, 21)]
    image = render_bev((100.0, -50.0), 0.7, plan=_plan(points, occupied), size_px=SIZE, range_m=RANGE)
    assert image.shape == (SIZE, SIZE, 3) and image.dtype == np.uint8
    green = _mask(image, bev.PLAN_COLOR)
    rows, cols = np.nonzero(green)
    assert rows.size > 0 and rows.max() <= C + 3 and rows.min() >= C - 20 * SCALE - 3  # ahead = up
    assert np.abs(cols - C).max() <= 3
    assert not green[C + 4 :].any()  # nothing behind the ego
    red = _mask(image, bev.OCCUPIED_COLOR)
    assert _is(image, int(C - 15 * SCALE), C, bev.OCCUPIED_COLOR)
    rr, _ = np.nonzero(red)
    assert abs(rr.mean() - (C - 15 * SCALE)) < 1.0
    left = render_bev(
        (0.0, 0.0), 0.0, plan=_plan([(0.0, 0.0), (0.0, 10.0)], [False, True]), size_px=SIZE, range_m=RANGE
    )
    assert _is(left, C, int(C - 10 * SCALE), bev.OCCUPIED_COLOR)  # ego +y (left) is image left


def test_bev_actors_heading_up_rotation():
    ego = np.array([10.0, 20.0])
    offset = (3.0, -4.0)  # actor frame = agent world + offset

    def box(kind, world_xy, yaw=0.0, size=(4.0, 2.0, 1.5)):
        centre = np.array([world_xy[0] + offset[0], world_xy[1] + offset[1], 0.75])
        return ActorBox(int(kind), centre, yaw, np.array(size), (0, 0, 0))

    car_ahead = box(Agent.VEHICLE, ego + np.array([10.0, 0.0]))  # world east of the ego
    walker = box(Agent.PEDESTRIAN, ego + np.array([0.0, 10.0]), size=(0.6, 0.6, 1.8))  # world north
    facing_east = render_bev(ego, 0.0, actors=[car_ahead, walker], actor_offset=offset, size_px=SIZE, range_m=RANGE)
    assert _is(facing_east, int(C - 10 * SCALE), C, bev.VEHICLE_COLOR)  # ahead → above
    assert _is(facing_east, C, int(C - 10 * SCALE), bev.PEDESTRIAN_COLOR)  # north = left of an east-facing ego
    # its 4 m length runs up-down: 16 px tall, 8 px wide
    rows, cols = np.nonzero(_mask(facing_east, bev.VEHICLE_COLOR))
    assert 14 <= np.ptp(rows) <= 17 and 6 <= np.ptp(cols) <= 9

    facing_north = render_bev(
        ego, math.pi / 2, actors=[car_ahead, walker], actor_offset=offset, size_px=SIZE, range_m=RANGE
    )
    assert _is(facing_north, C, int(C + 10 * SCALE), bev.VEHICLE_COLOR)  # east = right of a north-facing ego
    assert _is(facing_north, int(C - 10 * SCALE), C, bev.PEDESTRIAN_COLOR)  # north = up
    rows, cols = np.nonzero(_mask(facing_north, bev.VEHICLE_COLOR))
    assert 6 <= np.ptp(rows) <= 9 and 14 <= np.ptp(cols) <= 17  # the car now lies across the image
    assert _mask(facing_north, bev.EGO_COLOR)[C - 12 : C + 12, C - 6 : C + 6].any()  # the ego box at the centre


def test_bev_draws_route_and_nearby_lanes(eval_town, short_suite):
    lanes = LaneIndex(eval_town)
    route = short_suite[0]
    xy = route.points[:, :2] - np.asarray(net_offset(eval_town))
    yaw = math.atan2(xy[1, 1] - xy[0, 1], xy[1, 0] - xy[0, 0])
    near = lanes.near(xy[0], RANGE * math.sqrt(2))
    assert 0 < near.size < len(lanes) // 4  # only a few lanes are drawn
    image = render_bev(xy[0], yaw, route_xy=xy, lanes=lanes, size_px=SIZE, range_m=RANGE)
    blue = _mask(image, bev.ROUTE_COLOR)
    assert blue[: C - 8, C - 3 : C + 4].any()  # the route runs up from the ego
    assert not blue[C + 8 :].any()  # the route starts at the ego: nothing behind it
    grey = _mask(image, bev.LANE_COLOR)
    assert grey[C + 8 : C + 40, C - 4 : C + 5].mean() > 0.8  # the ego's own lane behind it
    assert _mask(image, bev.BACKGROUND).any()  # not everything is road
    with pytest.raises(ValueError, match="ego pose"):
        render_bev((math.nan, 0.0), 0.0)


# ------------------------------------------------------------------------------------------ RecordingAgent
def _tiny_rig(width=64, height=32):
    front = CameraSpec.pinhole("front", width, height, 100.0, (1.3, 0.0, 2.3), 0.0)
    return SensorRig(cameras=(front,), lidar=LidarSpec())


class _Blind:
    """A non-privileged agent with pose sensors only; remembers what it was given."""

    def __init__(self, fail_at: int | None = None):
        self.seen: list[set[str]] = []
        self.fail_at = fail_at
        self.destroyed = False

    def sensors(self):
        return [{"type": "sensor.other.gnss", "id": "gps"}, {"type": "sensor.speedometer", "id": "speed"}]

    def set_global_plan(self, gps, world):
        self.route = world

    def run_step(self, input_data, timestamp):
        self.seen.append(set(input_data))
        if self.fail_at is not None and len(self.seen) > self.fail_at:
            raise RuntimeError("agent failure")
        return VehicleControl(steer=0.1, throttle=0.5, brake=0.0)

    def destroy(self):
        self.destroyed = True


def _inputs(rig, xy, yaw, speed=3.0, seed=0):
    geo = GeoReference()
    cx, cy = flip_y([xy[0], xy[1]])
    lat, lon, alt = geo.to_gnss(float(cx), float(cy), 0.0)
    h, w = rig.image_size
    image = np.random.default_rng(seed).integers(0, 255, (h, w, 4), dtype=np.uint8)
    return {
        "gps": (0, np.array([lat, lon, alt])),
        "imu": (0, np.array([0, 0, 9.81, 0, 0, 0, compass_from_yaw(yaw)])),
        "speed": (0, {"speed": speed}),
        "rgb_front": (0, image),
    }


def test_recording_agent_adds_and_hides_its_sensors_and_stays_unprivileged(tmp_path):
    rig = _tiny_rig()
    inner = _Blind()
    agent = RecordingAgent(inner, tmp_path / "r.mp4", rig=rig, bev_px=64, range_m=20.0)
    ids = [s["id"] for s in agent.sensors()]
    assert ids == ["gps", "speed", "rgb_front", "imu"]
    agent.attach_world(object())  # type: ignore[arg-type]  # drawing only: never reaches _Blind
    assert not hasattr(inner, "world") and agent.world is not None
    agent.world = None  # no real view: the BEV is drawn without actors
    agent.set_global_plan([], [(flip_y([0.0, 0.0]), 4), (flip_y([30.0, 0.0]), 4)])
    np.testing.assert_allclose(agent.route_xy, [[0.0, 0.0], [30.0, 0.0]])
    for k in range(5):
        agent.run_step(_inputs(rig, (k * 0.5, 0.0), 0.0), 0.05 * k)
    assert inner.seen == [{"gps", "speed"}] * 5
    assert agent.last_frame is not None and agent.last_frame.shape == (64, 128 + 64, 3)
    agent.destroy()
    assert inner.destroyed and agent.path.exists() and len(_decode(agent.path)) == 5
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.mp4"]


def test_recording_agent_aborts_when_the_route_fails(tmp_path):
    rig = _tiny_rig()
    agent = RecordingAgent(_Blind(fail_at=3), tmp_path / "fail.mp4", rig=rig, bev_px=64)
    agent.sensors()
    agent.set_global_plan([], [(np.zeros(3), 4), (np.array([10.0, 0.0, 0.0]), 4)])
    with pytest.raises(RuntimeError, match="agent failure"):
        for k in range(10):
            agent.run_step(_inputs(rig, (0.0, 0.0), 0.0), 0.05 * k)
    assert list(tmp_path.iterdir()) == []
    # a failure outside run_step (e.g. in the runner): the context manager aborts
    with pytest.raises(KeyError), RecordingAgent(_Blind(), tmp_path / "ctx.mp4", rig=rig, bev_px=64) as recorder:
        recorder.sensors()
        recorder.set_global_plan([], [(np.zeros(3), 4), (np.array([10.0, 0.0, 0.0]), 4)])
        recorder.run_step(_inputs(rig, (0.0, 0.0), 0.0), 0.0)
        raise KeyError("runner failure")
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(ValueError, match="front camera"):
        rear_only = SensorRig(cameras=(CameraSpec.pinhole("rear", 32, 16, 90.0, (0, 0, 2), 180.0),), lidar=LidarSpec())
        RecordingAgent(_Blind(), tmp_path / "x.mp4", rig=rear_only)


class _ExpertSeeing(RouteExpertAgent):
    def __init__(self):
        super().__init__()
        self.seen: list[set[str]] = []

    def run_step(self, input_data, timestamp):
        self.seen.append(set(input_data))
        return super().run_step(input_data, timestamp)


def test_recorded_closed_loop_run(eval_town, short_suite, tmp_path):
    rig = _tiny_rig(96, 48)
    route = short_suite[0]
    config = RunnerConfig(seed=0, warmup_s=1.0, vehicles_per_lane_km=0.0, pedestrians_per_km=0.0, max_steps=30)
    runner = ClosedLoopRunner(eval_town, rig=rig, config=config, work_dir=tmp_path / "sumo")
    expert = _ExpertSeeing()
    path = tmp_path / "videos" / f"{route.route_id}.mp4"
    recorder = RecordingAgent(expert, path, rig=rig, town=eval_town, bev_px=96, range_m=30.0)
    try:
        runner.run_route(route, recorder)
    finally:
        runner.close()
    assert recorder.inner is expert and recorder.path == path
    assert len(expert.seen) == 30 and all("rgb_front" not in keys for keys in expert.seen)
    frames = _decode(path)
    assert len(frames) == 30 and frames[0].shape == (96, 192 + 96, 3)
    camera = frames[-1][48:, :192].astype(float)  # below the text overlay
    assert camera.std() > 5.0  # a rendered image, not a constant fill
    assert recorder.last_frame is not None
    np.testing.assert_allclose(frames[-1].astype(float).mean(), recorder.last_frame.astype(float).mean(), atol=3.0)
    assert sorted(p.name for p in path.parent.iterdir()) == [path.name]
