"""LidarSimulator: analytic ranges on flat ground, label z on a hilly road, actors, intensity, noise, determinism."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from lfp_lightning.core.structures import Agent, Signal
from lfp_lightning.data.rig import LidarSpec, translation_matrix
from lfp_lightning.simtown.actor_shapes import LIGHT_HEAD_SIZE
from lfp_lightning.simtown.lidar import REFLECTIVITY, LidarSimulator, beam_directions
from lfp_lightning.simtown.scene import ActorBox, LightHead, StaticMesh, SurfaceClass
from simtown_sensors_helpers import ego_pose, lane_centres_world, road_world, snapshot, to_ego

EXACT = LidarSpec(range_noise_m=0.0, dropout=0.0)


def _plane(z: float = 0.0, half: float = 200.0, cls: int = SurfaceClass.ROAD) -> StaticMesh:
    vertices = np.array([[-half, -half, z], [half, -half, z], [half, half, z], [-half, half, z]], np.float32)
    return StaticMesh(vertices, np.array([[0, 1, 2], [0, 2, 3]], np.int32), np.full((2, 3), 80, np.uint8),
                      np.full(2, cls, np.uint8))  # fmt: skip


def test_beam_pattern_follows_the_spec() -> None:
    spec = LidarSpec()
    directions = beam_directions(spec)
    assert directions.shape == (spec.channels * spec.azimuth_steps, 3)
    np.testing.assert_allclose(np.linalg.norm(directions, axis=1), 1.0, atol=1e-12)
    elevation = np.degrees(np.arcsin(directions[:, 2]))
    assert elevation.min() == pytest.approx(spec.fov_down_deg) and elevation.max() == pytest.approx(spec.fov_up_deg)
    assert len(np.unique(np.round(elevation, 6))) == spec.channels


def test_flat_ground_ranges_match_the_analytic_solution() -> None:
    """Downward beam at elevation e from height h hits z = 0 at horizontal distance h / tan(-e)."""
    spec = EXACT
    yaw = 0.4
    ego_to_world = ego_pose(30.0, -12.0, yaw, hilly=False)
    points = LidarSimulator(_plane(), spec).scan(snapshot(ego_to_world), np.random.default_rng(0))
    height = spec.mount[2, 3]
    elevations = np.radians(np.linspace(spec.fov_down_deg, spec.fov_up_deg, spec.channels))
    expected = {round(float(height / np.tan(-e)), 3) for e in elevations if e < 0 and height / np.tan(-e) <= 85.0}
    radius = np.linalg.norm(points[:, :2], axis=1)
    np.testing.assert_allclose(points[:, 2], 0.0, atol=1e-3)  # the ego frame sits on the ground
    measured = np.unique(np.round(radius, 1))
    assert len(measured) == len(expected)
    np.testing.assert_allclose(np.sort(measured), np.sort(np.round(list(expected), 1)), atol=0.11)
    assert len(points) == len(expected) * spec.azimuth_steps  # every downward beam within range returns


def test_returns_near_gt_lanes_agree_with_label_z_on_a_hilly_road() -> None:
    static = road_world(hilly=True)
    lidar = LidarSimulator(static, LidarSpec())  # default noise and dropout
    checked = 0
    for x, yaw in ((0.0, 0.0), (35.0, 0.3), (-40.0, -0.2)):
        ego_to_world = ego_pose(x, -1.75, yaw, hilly=True)
        points = lidar.scan(snapshot(ego_to_world), np.random.default_rng(7))
        lanes = to_ego(ego_to_world, lane_centres_world(hilly=True, spacing=0.5))  # label points, ego frame
        lanes = lanes[np.linalg.norm(lanes[:, :2], axis=1) < 50.0]
        distance, nearest = cKDTree(points[:, :2]).query(lanes[:, :2])
        near = distance < 0.3
        dz = np.abs(points[nearest[near], 2] - lanes[near, 2])
        assert near.sum() > 50
        assert np.percentile(dz, 99) < 0.2 and np.median(dz) < 0.05, (np.median(dz), dz.max())
        assert np.ptp(lanes[near, 2]) > 1.0  # the road really climbs and falls in the ego frame
        checked += int(near.sum())
    assert checked >= 150


def test_actors_and_light_heads_return_points_on_their_surfaces() -> None:
    car = ActorBox(Agent.VEHICLE, np.array([12.0, 0.0, 0.8]), 0.5, np.array([4.5, 1.9, 1.6]), (1, 2, 3))
    walker = ActorBox(Agent.PEDESTRIAN, np.array([-6.0, 3.0, 0.9]), 0.0, np.array([0.6, 0.6, 1.8]), (1, 2, 3))
    head = LightHead(np.array([0.0, -8.0, 3.0]), np.pi / 2, int(Signal.RED))
    points = LidarSimulator(_plane(), EXACT).scan(snapshot(np.eye(4), [car, walker], [head]), np.random.default_rng(0))
    above = points[points[:, 2] > 0.05]

    def local(box_center: np.ndarray, yaw: float) -> np.ndarray:
        c, s = np.cos(yaw), np.sin(yaw)
        d = above[:, :3] - box_center
        return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]], axis=1)

    in_car = np.all(np.abs(local(car.center, car.yaw)) <= car.size / 2 + 0.01, axis=1)
    in_walker = np.all(np.abs(local(walker.center, walker.yaw)) <= walker.size / 2 + 0.01, axis=1)
    in_head = np.all(np.abs(local(head.position, head.yaw)) <= np.array(LIGHT_HEAD_SIZE) / 2 + 0.01, axis=1)
    assert in_car.sum() > 100 and in_walker.sum() > 10 and in_head.sum() > 3
    assert (in_car | in_walker | in_head).all()  # nothing above the ground but the three solids
    assert above[in_car, 3].mean() > points[points[:, 2] <= 0.05, 3].mean()  # car paint beats asphalt


def test_intensity_by_class_and_incidence() -> None:
    road = LidarSimulator(_plane(cls=SurfaceClass.ROAD), EXACT).scan(snapshot(np.eye(4)), np.random.default_rng(0))
    paint = LidarSimulator(_plane(cls=SurfaceClass.MARKING), EXACT).scan(snapshot(np.eye(4)), np.random.default_rng(0))
    assert road[:, 3].min() >= 0.0 and paint[:, 3].max() <= 1.0
    assert paint[:, 3].mean() > 3 * road[:, 3].mean()
    radius = np.linalg.norm(paint[:, :2], axis=1)
    # steeper incidence (near) returns more than grazing incidence (far)
    assert paint[radius < 6, 3].mean() > paint[radius > 30, 3].mean() + 0.1
    cos_near = np.sin(np.radians(30.0))
    assert paint[radius < 4.5, 3].mean() == pytest.approx(REFLECTIVITY[SurfaceClass.MARKING] * (0.2 + 0.8 * cos_near),
                                                          abs=0.02)  # fmt: skip


def test_noise_dropout_mount_and_determinism() -> None:
    static = road_world(hilly=True, extent=90.0)
    snap = snapshot(ego_pose(5.0, -1.75, 0.2, hilly=True))
    spec = LidarSpec(dropout=0.2, range_noise_m=0.05)
    lidar = LidarSimulator(static, spec)
    a = lidar.scan(snap, np.random.default_rng(11))
    b = LidarSimulator(static, spec).scan(snap, np.random.default_rng(11))
    c = lidar.scan(snap, np.random.default_rng(12))
    assert a.dtype == np.float32 and a.shape[1] == 4
    assert a.tobytes() == b.tobytes()
    assert a.tobytes() != c.tobytes()

    origin = spec.mount[:3, 3]
    exact = LidarSimulator(static, LidarSpec(dropout=0.0, range_noise_m=0.0)).scan(snap, np.random.default_rng(0))
    noisy = LidarSimulator(static, LidarSpec(dropout=0.0, range_noise_m=0.05)).scan(snap, np.random.default_rng(0))
    assert len(a) / len(exact) == pytest.approx(0.8, abs=0.02)  # dropout share
    assert len(noisy) == len(exact)  # same beams, same order
    radial = np.linalg.norm(noisy[:, :3] - origin, axis=1) - np.linalg.norm(exact[:, :3] - origin, axis=1)
    assert radial.std() == pytest.approx(0.05, rel=0.1) and abs(radial.mean()) < 0.005
    direction_change = np.cross(noisy[:, :3] - origin, exact[:, :3] - origin)
    assert np.abs(direction_change).max() < 1e-2  # noise moves points along their beam only

    mount = translation_matrix((1.0, 0.0, 1.8))
    mounted = LidarSimulator(static, LidarSpec(mount=mount, dropout=0.0, range_noise_m=0.0)).scan(
        snap, np.random.default_rng(0)
    )
    offsets = mounted[:, :3] - mount[:3, 3]
    elevation = np.degrees(np.arcsin(offsets[:, 2] / np.linalg.norm(offsets, axis=1)))
    assert elevation.min() == pytest.approx(-30.0, abs=0.01)
    assert np.linalg.norm(offsets, axis=1).max() <= 85.0 + 1e-3


def test_actor_beams_culled_by_azimuth_give_the_scan_of_every_beam(monkeypatch: pytest.MonkeyPatch) -> None:
    """Casting the actors' scene only on the beams inside their azimuth intervals changes no byte of the scan:
    random actors all around (behind the sensor, across the +-180 degree seam, tilted mounts), a light head
    straight over the sensor and a box around it."""
    static = road_world(hilly=True, extent=90.0)
    rng = np.random.default_rng(5)
    cases = []
    for trial in range(6):
        ego = ego_pose(float(rng.uniform(-30, 30)), -1.75, float(rng.uniform(-np.pi, np.pi)), hilly=True)
        actors = [
            ActorBox(int(rng.choice([Agent.VEHICLE, Agent.PEDESTRIAN])),
                     ego[:3, 3] + [*rng.uniform(-40, 40, 2), 0.8], float(rng.uniform(-np.pi, np.pi)),
                     np.array([4.5, 1.9, 1.6]), (1, 2, 3))
            for _ in range(12)
        ]  # fmt: skip
        behind = ego[:3, :3] @ np.array([-9.0, 0.3, 0.0]) + ego[:3, 3] + [0.0, 0.0, 0.8]  # across the seam
        actors.append(ActorBox(Agent.VEHICLE, behind, 0.0, np.array([4.5, 1.9, 1.6]), (1, 2, 3)))
        lights = [LightHead(ego[:3, 3] + [0.2, 0.1, 4.5], 0.3, int(Signal.GREEN))] if trial == 1 else []
        if trial == 2:  # a box around the sensor (the ego's own footprint is not in the scene; this one is)
            actors.append(
                ActorBox(Agent.VEHICLE, ego[:3, 3] + [0.0, 0.0, 3.0], 0.0, np.array([3.0, 3.0, 0.5]), (1,) * 3)
            )
        mount = translation_matrix((0.0, 0.0, 2.5))
        if trial == 3:
            mount[:3, :3] = np.array([[np.cos(0.3), 0, np.sin(0.3)], [0, 1, 0], [-np.sin(0.3), 0, np.cos(0.3)]])
        cases.append((LidarSpec(mount=mount, dropout=0.1, range_noise_m=0.02), snapshot(ego, actors, lights)))
    culled = [LidarSimulator(static, spec).scan(snap, np.random.default_rng(3)) for spec, snap in cases]
    subsets = [
        len(LidarSimulator(static, spec)._rays_toward(*_box_corners(spec, snap, static))) for spec, snap in cases
    ]
    every = lambda self, corners, sensor_to_world: np.arange(self.spec.azimuth_steps * self.spec.channels)  # noqa: E731
    monkeypatch.setattr(LidarSimulator, "_rays_toward", every)
    for (spec, snap), fast in zip(cases, culled, strict=True):
        assert fast.tobytes() == LidarSimulator(static, spec).scan(snap, np.random.default_rng(3)).tobytes()
    total = cases[0][0].azimuth_steps * cases[0][0].channels
    assert subsets[1] == subsets[2] == total  # over and around the sensor: every beam
    assert min(subsets[0], subsets[3], subsets[4], subsets[5]) < total  # elsewhere a share of them


def _box_corners(spec: LidarSpec, snap, static: StaticMesh) -> tuple[np.ndarray, np.ndarray]:
    lidar = LidarSimulator(static, spec)
    sensor_to_world = np.asarray(snap.ego_to_world) @ spec.mount
    vertices, _, _ = lidar._dynamic_mesh(snap, sensor_to_world[:3, 3])
    return vertices.reshape(-1, 8, 3), sensor_to_world


def test_rays_ending_past_the_range_give_the_scan_of_unbounded_rays() -> None:
    """Rays stop one metre past ``max_range_m``: every return is the one an unbounded ray finds (walls just inside
    and just outside the range, actors near it)."""
    spec = LidarSpec(dropout=0.1, range_noise_m=0.02, max_range_m=40.0)
    road = road_world(hilly=True, extent=90.0)
    walls = []
    for x in (39.4, 40.6, -39.8):  # vertical walls across the road, inside / outside the 40 m range
        walls.append(np.array([[x, -30, -10], [x, 30, -10], [x, 30, 20], [x, -30, 20]], np.float32))
    vertices = np.concatenate([road.vertices, *walls]).astype(np.float32)
    base = len(road.vertices)
    wall_faces = [[base + 4 * k, base + 4 * k + 1, base + 4 * k + 2] for k in range(3)]
    wall_faces += [[base + 4 * k, base + 4 * k + 2, base + 4 * k + 3] for k in range(3)]
    static = StaticMesh(vertices, np.concatenate([road.faces, np.array(wall_faces, np.int32)]),
                        np.concatenate([road.face_colors, np.full((6, 3), 90, np.uint8)]),
                        np.concatenate([road.face_class, np.full(6, SurfaceClass.BUILDING, np.uint8)]))  # fmt: skip
    ego = ego_pose(0.0, -1.75, 0.05, hilly=True)
    actors = [ActorBox(Agent.VEHICLE, ego[:3, 3] + [dx, 2.0, 0.8], 0.2, np.array([4.5, 1.9, 1.6]), (1, 2, 3))
              for dx in (38.5, -39.0, 12.0)]  # fmt: skip
    bounded = LidarSimulator(static, spec)
    unbounded = LidarSimulator(static, spec)
    unbounded._ray_length = 1e30
    for snap in (snapshot(ego), snapshot(ego, actors)):
        fast = bounded.scan(snap, np.random.default_rng(4))
        assert fast.tobytes() == unbounded.scan(snap, np.random.default_rng(4)).tobytes()
        assert (np.linalg.norm(fast[:, :3] - spec.mount[:3, 3], axis=1) > 38.0).sum() > 100  # returns near the range
