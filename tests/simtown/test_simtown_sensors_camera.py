"""CameraRenderer: projection equals K/extrinsics, GT lanes land on road pixels, weathers, determinism."""

from __future__ import annotations

import numpy as np
import pytest

from lfp_lightning.core.structures import Agent, Signal
from lfp_lightning.data.rig import CameraSpec, LidarSpec, SensorRig, camera_to_ego
from lfp_lightning.simtown.camera import CameraRenderer
from lfp_lightning.simtown.scene import ActorBox, LightHead, StaticMesh
from lfp_lightning.simtown.weather import WEATHERS, Weather
from simtown_sensors_helpers import (
    FLAT_LIGHT,
    ego_pose,
    is_road_pixel,
    lane_centres_world,
    project,
    road_near_pixel,
    road_world,
    snapshot,
    to_ego,
    visible_from,
)

BLACK = Weather("Black", 90.0, 0.0, (0, 0, 0), (1, 1, 1), (0, 0, 0), (0, 0, 0), sensor_noise=0.0)


def _square_facing(camera_to_world: np.ndarray, centre_cam: np.ndarray, half: float) -> StaticMesh:
    """A white square centred at ``centre_cam`` (camera frame), parallel to the image plane."""
    offsets = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]]) * half
    corners = (centre_cam + offsets) @ camera_to_world[:3, :3].T + camera_to_world[:3, 3]
    return StaticMesh(
        corners.astype(np.float32),
        np.array([[0, 1, 2], [0, 2, 3]], np.int32),
        np.full((2, 3), 255, np.uint8),
        np.zeros(2, np.uint8),
    )


@pytest.mark.parametrize(
    "camera",
    [
        CameraSpec("front", 256, 128, np.array([[100.0, 0, 140.3], [0, 90.0, 50.7], [0, 0, 1]]),
                   camera_to_ego((1.3, 0.2, 2.0), 10.0, 5.0)),
        CameraSpec.pinhole("rear", 256, 128, 100.0, (-1.3, 0.0, 2.3), 180.0),
        CameraSpec.pinhole("left", 96, 64, 70.0, (0.0, 0.5, 2.3), 90.0, -4.0),
    ],
    ids=["offset-principal-point", "rig-rear", "small-left"],
)  # fmt: skip
def test_rendered_square_centre_matches_pinhole_projection(camera: CameraSpec) -> None:
    """Squares at random 3-D points render centred on ``K p / z`` (OpenCV pixel centres) within rasterisation error."""
    rng = np.random.default_rng(3)
    ego_to_world = np.eye(4)
    ego_to_world[:3, :3] = [[np.cos(0.7), -np.sin(0.7), 0], [np.sin(0.7), np.cos(0.7), 0], [0, 0, 1]]
    ego_to_world[:3, 3] = [10.0, -5.0, 3.0]
    camera_to_world = ego_to_world @ camera.extrinsics
    k = camera.intrinsics
    errors = []
    for _ in range(24):
        depth = rng.uniform(5.0, 30.0)
        u, v = rng.uniform(0.25, 0.75) * camera.width, rng.uniform(0.25, 0.75) * camera.height
        centre = np.array([(u - k[0, 2]) / k[0, 0], (v - k[1, 2]) / k[1, 1], 1.0]) * depth
        half = 6.0 * depth / k[0, 0]  # about 6 px
        with CameraRenderer(_square_facing(camera_to_world, centre, half), SensorRig((camera,), LidarSpec())) as r:
            image = r.render(snapshot(ego_to_world), BLACK)[camera.name]
        rows, cols = np.nonzero(image.sum(axis=-1) > 600)
        assert len(rows) > 50, "square not rendered"
        errors.append((cols.mean() - u, rows.mean() - v))
    errors_px = np.array(errors)
    assert np.abs(errors_px).max() < 1.0, errors_px
    assert np.abs(errors_px.mean(axis=0)).max() < 0.2, errors_px.mean(axis=0)  # no systematic shift


@pytest.mark.parametrize("hilly", [False, True], ids=["flat", "hilly"])
def test_gt_lane_points_project_onto_road_pixels(hilly: bool) -> None:
    """Lane centres (labels) projected with K and T land on road pixels; points 2 m off the road do not."""
    static = road_world(hilly)
    rig = SensorRig.default()
    ego_to_world = ego_pose(2.0, -1.75, 0.05, hilly)
    with CameraRenderer(static, rig) as renderer:
        images = renderer.render(snapshot(ego_to_world), FLAT_LIGHT)
    lanes_world = lane_centres_world(hilly)
    control_world = lane_centres_world(hilly, shift=4.0)  # 2.25 m beyond the road edge, on the terrain
    checked = 0
    for camera in rig.cameras:
        eye = (ego_to_world @ camera.extrinsics)[:3, 3]
        for points_world, is_control in ((lanes_world, False), (control_world, True)):
            points = to_ego(ego_to_world, points_world)
            uv, depth = project(camera, points)
            in_view = (depth > 1.0) & (np.linalg.norm(points[:, :2], axis=1) < (20.0 if is_control else 45.0))
            in_view &= (uv[:, 0] > 2) & (uv[:, 0] < camera.width - 3) & (uv[:, 1] > 2) & (uv[:, 1] < camera.height - 3)
            idx = np.nonzero(in_view)[0]
            idx = idx[visible_from(static, eye, points_world[idx])]
            on_road = road_near_pixel(images[camera.name], uv[idx])
            assert len(idx) >= 5, f"{camera.name}: only {len(idx)} visible points (control={is_control})"
            if is_control:
                assert on_road.mean() < 0.05, f"{camera.name}: {on_road.mean():.3f} of off-road points on road pixels"
            else:
                assert on_road.mean() >= 0.99, f"{camera.name}: {on_road.mean():.3f} of lane points on road pixels"
                checked += len(idx)
    assert checked > 200


def _box_ahead(kind: int, x: float, color: tuple[int, int, int]) -> ActorBox:
    size = np.array([4.5, 1.9, 1.6]) if kind == Agent.VEHICLE else np.array([0.6, 0.6, 1.8])
    return ActorBox(kind, np.array([x, 0.0, size[2] / 2]), 0.3, size, color)


def test_actors_and_light_states_are_drawn_where_they_stand() -> None:
    static = road_world(False)
    rig = SensorRig.default()
    front = rig.cameras[0]
    ego_to_world = ego_pose(0.0, 0.0, 0.0, False)
    car = _box_ahead(Agent.VEHICLE, 14.0, (10, 200, 250))
    walker = ActorBox(Agent.PEDESTRIAN, np.array([-8.0, 0.0, 0.9]), 0.0, np.array([0.6, 0.6, 1.8]), (250, 240, 10))
    with CameraRenderer(static, rig) as renderer:
        colours = {}
        for state in (Signal.RED, Signal.GREEN):
            head = LightHead(np.array([25.0, 0.0, 5.0]), np.pi, int(state))  # lamps face the ego
            images = renderer.render(snapshot(ego_to_world, [car, walker], [head]), FLAT_LIGHT)
            lamp = {Signal.RED: 0.3, Signal.GREEN: -0.3}[state]
            uv, _ = project(front, np.array([[25.0 - 0.2, 0.0, 5.0 + lamp]]))
            colours[state] = images["front"][round(uv[0, 1]), round(uv[0, 0])].astype(int)
        rear_face = car.center + np.array([-2.25 * np.cos(car.yaw), -2.25 * np.sin(car.yaw), -0.5])  # no lamp here
        uv, _ = project(front, rear_face[None])
        car_pixel = images["front"][round(uv[0, 1]), round(uv[0, 0])]
        rear = rig.cameras[3]
        uv, _ = project(rear, np.array([[-8.0, 0.0, 0.7]]))
        walker_pixel = images["rear"][round(uv[0, 1]), round(uv[0, 0])]
        renderer.render(snapshot(ego_to_world), FLAT_LIGHT)  # actors leave: pool nodes are hidden again
        empty = renderer.render(snapshot(ego_to_world), FLAT_LIGHT)
    assert colours[Signal.RED][0] > 200 and colours[Signal.RED][1] < 80, colours
    assert colours[Signal.GREEN][1] > 200 and colours[Signal.GREEN][0] < 80, colours
    assert np.abs(car_pixel.astype(int) - [10, 200, 250]).max() < 30, car_pixel
    assert np.abs(walker_pixel.astype(int) - [250, 240, 10]).max() < 30, walker_pixel
    uv, _ = project(front, np.array([[14.0, 0.0, 0.3]]))
    assert is_road_pixel(empty["front"][round(uv[0, 1]), round(uv[0, 0])])


def test_same_inputs_give_same_bytes_and_weathers_differ() -> None:
    static = road_world(True)
    rig = SensorRig.default(width=128, height=64)
    snap = snapshot(ego_pose(0.0, -1.75, 0.0, True), [_box_ahead(Agent.VEHICLE, 12.0, (200, 30, 30))], time_s=3.5)
    with CameraRenderer(static, rig) as first, CameraRenderer(static, rig) as second:
        a = first.render(snap, WEATHERS["HardRainNoon"])
        b = second.render(snap, WEATHERS["HardRainNoon"])
        c = first.render(snap, WEATHERS["HardRainNoon"], rng=np.random.default_rng(1))
        d = first.render(snap, WEATHERS["HardRainNoon"], rng=np.random.default_rng(1))
        means = {name: first.render(snap, w)["front"].mean() for name, w in WEATHERS.items()}
        clear = first.render(snap, WEATHERS["ClearNoon"])
    for name in rig.camera_names:
        assert a[name].shape == (64, 128, 3) and a[name].dtype == np.uint8
        assert a[name].tobytes() == b[name].tobytes()
        assert c[name].tobytes() == d[name].tobytes()
        assert a[name].tobytes() != c[name].tobytes()  # a different rng draws different rain
    assert len(WEATHERS) >= 13
    assert means["ClearNight"] < 0.4 * means["ClearNoon"]
    assert abs(means["HardRainNoon"] - means["ClearNoon"]) > 3
    assert not np.array_equal(clear["front"], a["front"])


def test_closed_renderer_and_unknown_actor_kind_are_errors() -> None:
    renderer = CameraRenderer(road_world(False, extent=10.0), SensorRig.default(width=64, height=32))
    odd = ActorBox(7, np.zeros(3), 0.0, np.ones(3), (1, 2, 3))
    with pytest.raises(ValueError, match="kind"):
        renderer.render(snapshot(np.eye(4), [odd]), FLAT_LIGHT)
    renderer.close()
    with pytest.raises(RuntimeError, match="closed"):
        renderer.render(snapshot(np.eye(4)), FLAT_LIGHT)


def test_bad_intrinsics_are_rejected() -> None:
    skewed = CameraSpec("front", 64, 32, np.array([[50.0, 3.0, 32], [0, 50, 16], [0, 0, 1]]), np.eye(4))
    with pytest.raises(ValueError, match="skew-free"):
        CameraRenderer(road_world(False, extent=10.0), SensorRig((skewed,), LidarSpec()))
