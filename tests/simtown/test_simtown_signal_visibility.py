"""Far-side signal heads: every signalised lane's head is in view of a car waiting at (or approaching) its line.

The geometry is checked by pinhole projection (``simtown.signal_visibility``) on every signalised SimTown town,
and confirmed on rendered frames of one town.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from lfp_lightning.core.label_classes import Signal
from lfp_lightning.data.rig import SIGNAL_CAMERA_NAME, CameraSpec, SensorRig, signal_camera
from lfp_lightning.simtown.actor_shapes import LIGHT_LAMPS
from lfp_lightning.simtown.signal_visibility import ego_pose_before_stop_line, lamp_views
from lfp_lightning.simtown.towns import TOWN_PRESETS, load_town
from lfp_lightning.simtown.world_mesh import FAR_SIDE_MIN_M, traffic_light_mounts

DISTANCES_M = (0.0, 1.0, 2.0, 5.0, 10.0, 20.0, 30.0)  # bumper to stop line
SIGNALISED = tuple(name for name, preset in TOWN_PRESETS.items() if preset.junction_type == "traffic_light")
# the shipped model's front camera: 128 x 64, HFOV 100 degrees, 1.0 m behind the bumper, 2.3 m up
FRONT = SensorRig.default(128, 64).cameras[0]
RED_LAMP_OFFSET = next(offset for state, offset, _ in LIGHT_LAMPS if state == Signal.RED)  # head frame
MIN_LAMP_PX = 1.9  # in the signal camera at its training resolution, from the stop line to 10 m before it


@pytest.fixture(scope="module")
def views() -> dict[str, list]:
    out: dict[str, list] = {"front": [], "signal": []}
    for name in SIGNALISED:
        town = load_town(name)
        mounts = traffic_light_mounts(town)
        assert mounts, name
        out["front"] += lamp_views(town, mounts, FRONT, DISTANCES_M)
        out["signal"] += lamp_views(town, mounts, signal_camera(), DISTANCES_M)
    return out


def _share(views: list, distance: float, min_px: float = 0.0) -> tuple[float, int]:
    at = [v for v in views if v.distance_m == distance and v.in_view is not None]
    good = [v for v in at if v.in_view and v.min_size_px >= min_px]
    return len(good) / max(len(at), 1), len(at)


def test_six_towns_are_signalised() -> None:
    assert len(SIGNALISED) == 6


@pytest.mark.parametrize("distance", DISTANCES_M)
def test_each_lanes_head_is_in_the_front_camera(views: dict[str, list], distance: float) -> None:
    share, lanes = _share(views["front"], distance)
    assert lanes >= 600  # about 670 signalised lanes; a few are shorter than 30 m + half a car
    assert share >= 0.95, f"{distance} m before the line: its head in the front image on {share:.1%} of lanes"


@pytest.mark.parametrize("distance", [d for d in DISTANCES_M if d <= 10.0])
def test_each_lanes_lamp_is_readable_in_the_signal_camera(views: dict[str, list], distance: float) -> None:
    share, _ = _share(views["signal"], distance, MIN_LAMP_PX)
    assert share >= 0.95, f"{distance} m: lamp >= {MIN_LAMP_PX} px and in view on only {share:.1%} of lanes"


def test_farther_away_the_head_stays_in_the_signal_camera(views: dict[str, list]) -> None:
    for distance in (20.0, 30.0):
        share, _ = _share(views["signal"], distance)
        assert share >= 0.95, (distance, share)


def test_the_old_overhead_layout_would_fail_this_test() -> None:
    """The check can fail: a head over the stop line (the previous layout) is above the front image at the line."""
    town = load_town("town_grid")
    mount = traffic_light_mounts(town)[0]
    lane = town.lanes[mount.lane_id]
    overhead = type(mount)(mount.tls_id, mount.link_index, mount.lane_id, lane.centre[-1] + [0, 0, 5.0], mount.yaw)
    (at_line,) = lamp_views(town, [overhead], FRONT, [1.0])
    assert at_line.in_view is False


def test_heads_hang_across_the_junction_on_their_lanes_line() -> None:
    for name in SIGNALISED:
        town = load_town(name)
        for mount in traffic_light_mounts(town):
            lane = town.lanes[mount.lane_id]
            end, before = lane.centre[-1], lane.centre[-2]
            travel = (end[:2] - before[:2]) / np.linalg.norm(end[:2] - before[:2])
            offset = mount.position[:2] - end[:2]
            assert float(np.dot(offset, travel)) >= FAR_SIDE_MIN_M - 1e-6
            assert abs(float(travel[0] * offset[1] - travel[1] * offset[0])) < 1e-6  # on the extended centre line
            facing = np.array([math.cos(mount.yaw), math.sin(mount.yaw)])
            assert float(np.dot(facing, travel)) == pytest.approx(-1.0)  # lamps face the approaching traffic
            ground = float(town.lift(*mount.position[:2]))
            assert mount.position[2] - ground == pytest.approx(5.0 + end[2] - float(town.lift(*end[:2])))


def test_rendered_red_lamps_show_in_the_signal_camera_at_the_line() -> None:
    from lfp_lightning.simtown.camera import CameraRenderer
    from lfp_lightning.simtown.mesh_store import static_mesh
    from lfp_lightning.simtown.scene import LightHead, SceneSnapshot
    from lfp_lightning.simtown.weather import WEATHERS

    town = load_town("town_grid")
    mounts = traffic_light_mounts(town)
    camera = signal_camera()
    rig = SensorRig((camera,), SensorRig.default().lidar)
    heads = [LightHead(m.position.copy(), m.yaw, int(Signal.RED)) for m in mounts]
    checked = 0
    with CameraRenderer(static_mesh(town), rig) as renderer:
        for mount in mounts[::12]:
            pose = ego_pose_before_stop_line(town, mount.lane_id, 1.0)
            assert pose is not None
            snap = SceneSnapshot(0.0, pose, [], heads, _ego_box(pose))
            image = renderer.render(snap, WEATHERS["ClearNoon"])[SIGNAL_CAMERA_NAME].astype(int)
            u, v = _pixel(camera, pose, mount.position + np.array([0.0, 0.0, RED_LAMP_OFFSET[2]]))
            patch = image[max(v - 3, 0) : v + 4, max(u - 3, 0) : u + 4]
            red = (patch[..., 0] > 150) & (patch[..., 0] > patch[..., 1] + 60) & (patch[..., 0] > patch[..., 2] + 60)
            assert red.any(), (mount.lane_id, patch[..., :].reshape(-1, 3).max(axis=0))
            checked += 1
    assert checked >= 4


def _ego_box(pose: np.ndarray):
    from lfp_lightning.core.ego import EGO_SIZE
    from lfp_lightning.simtown.scene import ActorBox

    centre = pose[:3, 3] + [0.0, 0.0, EGO_SIZE[2] / 2]
    return ActorBox(0, centre, math.atan2(pose[1, 0], pose[0, 0]), np.array(EGO_SIZE), (255, 255, 255))


def _pixel(camera: CameraSpec, pose: np.ndarray, world: np.ndarray) -> tuple[int, int]:
    local = np.linalg.inv(pose @ camera.extrinsics) @ np.append(world, 1.0)
    uvw = camera.intrinsics @ local[:3]
    return int(uvw[0] / uvw[2]), int(uvw[1] / uvw[2])
