"""CARLA-format conversions: left/right-handed frames, BGRA/RGB, GNSS/metres, compass/yaw, sensor specs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lfp_lightning.agents.carla_io import (
    GeoReference,
    bgra_to_rgb_chw,
    camera_pose_carla,
    carla_lidar_to_ego,
    carla_sensor_specs,
    compass_from_yaw,
    ego_to_carla_lidar,
    flip_y,
    rgb_to_bgra,
    yaw_from_compass,
)
from lfp_lightning.agents.route_planner import RoutePlanner, downsample_route, world_to_ego
from lfp_lightning.data.rig import LidarSpec, SensorRig, camera_to_ego


def test_bgra_rgb_round_trip_and_channel_order():
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (5, 7, 3), dtype=np.uint8)
    bgra = rgb_to_bgra(rgb)
    assert bgra.shape == (5, 7, 4) and (bgra[..., 3] == 255).all()
    assert (bgra[..., 0] == rgb[..., 2]).all() and (bgra[..., 2] == rgb[..., 0]).all()
    chw = bgra_to_rgb_chw(bgra)
    assert chw.shape == (3, 5, 7)
    np.testing.assert_array_equal(chw.transpose(1, 2, 0), rgb)
    with pytest.raises(ValueError, match="BGRA"):
        bgra_to_rgb_chw(np.zeros((5, 7, 4), np.float32))


def test_lidar_left_handed_round_trip_and_axes():
    spec = LidarSpec()  # mounted 2.5 m above the ego origin
    ego = np.array([[10.0, 2.0, 0.5, 0.3], [0.0, -5.0, 2.5, 0.9]], dtype=np.float32)
    carla = ego_to_carla_lidar(ego, spec)
    # left of the car (ego +y) is CARLA -y; heights are relative to the sensor
    np.testing.assert_allclose(carla[0], [10.0, -2.0, -2.0, 0.3], atol=1e-6)
    np.testing.assert_allclose(carla[1], [0.0, 5.0, 0.0, 0.9], atol=1e-6)
    np.testing.assert_allclose(carla_lidar_to_ego(carla, spec), ego, atol=1e-6)


def test_lidar_round_trip_with_a_rotated_mount():
    mount = np.eye(4)
    c, s = math.cos(0.3), math.sin(0.3)
    mount[:2, :2] = [[c, -s], [s, c]]
    mount[:3, 3] = (0.5, -0.2, 1.9)
    spec = LidarSpec(mount=mount)
    ego = np.random.default_rng(1).normal(size=(50, 4)).astype(np.float32)
    np.testing.assert_allclose(carla_lidar_to_ego(ego_to_carla_lidar(ego, spec), spec), ego, atol=1e-5)


@pytest.mark.parametrize("geo", [GeoReference(), GeoReference(lat0=49.0, lon0=8.4)])
def test_gnss_metres_round_trip(geo):
    for x, y in [(0.0, 0.0), (123.4, -56.7), (-2500.0, 1800.0)]:
        lat, lon, _ = geo.to_gnss(x, y)
        back = geo.to_location(lat, lon)
        assert back == pytest.approx((x, y), abs=1e-6)


def test_gnss_matches_the_equatorial_scale_used_by_carla_agents():
    # TransFuser converts CARLA GNSS near (0, 0) with 111324.6 m per degree of latitude and
    # 111319.49 m per degree of longitude; CARLA's y grows southwards (latitude falls).
    geo = GeoReference()
    lat, lon, _ = geo.to_gnss(100.0, 200.0)
    assert lon * 111319.490945 == pytest.approx(100.0, rel=1e-6)
    assert -lat * 111324.60662786 == pytest.approx(200.0, rel=2e-3)


def test_compass_and_yaw():
    assert compass_from_yaw(math.pi / 2) == pytest.approx(0.0)  # heading north
    assert compass_from_yaw(0.0) == pytest.approx(math.pi / 2)  # east
    assert compass_from_yaw(-math.pi / 2) == pytest.approx(math.pi)  # south
    for yaw in np.linspace(-3.1, 3.1, 13):
        assert yaw_from_compass(compass_from_yaw(float(yaw))) == pytest.approx(float(yaw))
    assert yaw_from_compass(float("nan")) == pytest.approx(math.pi / 2)


def test_flip_y_is_an_involution():
    p = np.array([[1.0, 2.0, 3.0], [-4.0, -5.0, 6.0]])
    np.testing.assert_array_equal(flip_y(flip_y(p)), p)
    assert flip_y(p)[0, 1] == -2.0


def test_sensor_specs_match_the_rig():
    rig = SensorRig.default()
    specs = carla_sensor_specs(rig)
    by_id = {s["id"]: s for s in specs}
    assert {"rgb_front", "rgb_left", "rgb_right", "rgb_rear", "lidar", "gps", "imu", "speed"} <= set(by_id)
    assert by_id["rgb_left"]["yaw"] == pytest.approx(-90.0)  # left is negative yaw in CARLA
    assert by_id["rgb_right"]["yaw"] == pytest.approx(90.0)
    assert abs(by_id["rgb_rear"]["yaw"]) == pytest.approx(180.0)
    assert by_id["rgb_left"]["y"] == pytest.approx(-0.5)  # rig y=+0.5 (left) -> CARLA y=-0.5
    assert by_id["rgb_front"]["fov"] == pytest.approx(100.0)
    assert (by_id["rgb_front"]["width"], by_id["rgb_front"]["height"]) == (256, 128)
    assert by_id["lidar"]["z"] == pytest.approx(2.5) and by_id["lidar"]["channels"] == 32


def test_camera_pose_recovers_pitch_and_yaw():
    from lfp_lightning.data.rig import CameraSpec

    cam = CameraSpec("c", 64, 32, np.eye(3) * 30 + np.diag([0, 0, -29]), camera_to_ego((1.0, 0.4, 2.0), 30.0, 10.0))
    pose = camera_pose_carla(cam)
    assert pose["yaw"] == pytest.approx(-30.0) and pose["pitch"] == pytest.approx(-10.0)
    assert pose["roll"] == pytest.approx(0.0, abs=1e-9) and pose["y"] == pytest.approx(-0.4)


def test_world_to_ego():
    # ego at (10, 5) heading north: a point 3 m further north is 3 m ahead; a point to the east is on the right
    assert world_to_ego([10.0, 8.0], [10.0, 5.0], math.pi / 2) == pytest.approx([3.0, 0.0])
    assert world_to_ego([12.0, 5.0], [10.0, 5.0], math.pi / 2) == pytest.approx([0.0, -2.0])


def test_route_planner_pops_reached_points():
    planner = RoutePlanner(min_distance=4.0, max_distance=50.0)
    planner.set_route(np.array([[0.0, 0.0], [10.0, 0.0], [20.0, 0.0], [30.0, 0.0]]))
    assert planner.run_step([0.0, 0.0]) == pytest.approx([10.0, 0.0])
    assert planner.run_step([8.0, 0.0]) == pytest.approx([20.0, 0.0])  # point at 10 m is within 4 m: reached
    assert planner.run_step([29.0, 0.0]) == pytest.approx([30.0, 0.0])  # never pops below two points
    assert planner.run_step([35.0, 0.0]) == pytest.approx([30.0, 0.0])


def test_downsample_route_keeps_turns_spacing_and_ends():
    straight = np.stack([np.arange(0.0, 121.0), np.zeros(121)], axis=1)
    corner = np.stack([np.full(30, 120.0), np.arange(1.0, 31.0)], axis=1)
    route = np.concatenate([straight, corner])
    kept = downsample_route(route, sample_m=50.0)
    assert kept[0] == 0 and kept[-1] == len(route) - 1
    assert 50 in kept and 100 in kept  # every 50 m
    assert 121 in kept  # the turn
    with pytest.raises(ValueError, match="sample_m"):
        downsample_route(route, sample_m=0.0)
