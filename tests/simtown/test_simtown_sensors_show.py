"""``lfp show``: a frame written with the real sensors renders to a PNG with the paper's lane colours."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from lfp_lightning.core.structures import Agent
from lfp_lightning.data.format import DatasetWriter, FrameRecord
from lfp_lightning.data.rig import SensorRig
from lfp_lightning.simtown.camera import CameraRenderer
from lfp_lightning.simtown.lidar import LidarSimulator
from lfp_lightning.simtown.show import COLORS, main, project_to_image
from lfp_lightning.simtown.weather import WEATHERS
from simtown_sensors_helpers import ego_pose, project, road_world, snapshot, surface_height, to_ego

N_LANES, N_POINTS = 4, 20


def _labels(ego_to_world: np.ndarray) -> dict[str, np.ndarray]:
    """Two lanes of the x road (ego lane: plan; opposite lane: occupied far out) and one junction lane."""
    p = N_POINTS // 2
    points = np.zeros((N_LANES, 2, p, 3), np.float32)
    s = np.linspace(0.0, 45.0, p)
    for lane, (left, right) in enumerate(((0.0, -3.5), (3.5, 0.0))):
        for side, y in enumerate((left, right)):
            world = np.stack([s, np.full(p, y), surface_height(s, np.full(p, y), True) + 0.03], 1)
            points[lane, side] = to_ego(ego_to_world, world)
    cross_s = np.linspace(-3.5, 3.5, p)
    for side, x in enumerate((16.5, 20.0)):
        world = np.stack([np.full(p, x), cross_s, surface_height(np.full(p, x), cross_s, True) + 0.06], 1)
        points[2, side] = to_ego(ego_to_world, world)
    occ = np.zeros((N_LANES, 2, p), bool)
    occ[1, :, 6:] = True
    plan = np.zeros((N_LANES, 2, p), bool)
    plan[0] = True
    return {
        "points": points,
        "occ": occ,
        "plan": plan,
        "occ_agent": (occ * Agent.VEHICLE).astype(np.uint8),
        "intersection": np.array([False, False, True, False]),
        "direction": np.array([True, False, False, False]),
        "valid": np.array([True, True, True, False]),
    }


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("show") / "data"
    rig = SensorRig.default()
    writer = DatasetWriter(root, rig, n_lanes=N_LANES, n_points=N_POINTS, image_format="png")
    static = road_world(hilly=True)
    ego_to_world = ego_pose(0.0, -1.75, 0.0, hilly=True)
    snap = snapshot(ego_to_world)
    with CameraRenderer(static, rig) as renderer:
        images = renderer.render(snap, WEATHERS["ClearNoon"], np.random.default_rng(0))
    lidar = LidarSimulator(static, rig.lidar).scan(snap, np.random.default_rng(1))
    frame = FrameRecord(
        images=images,
        lidar=lidar,
        target_point=np.array([30.0, 0.0], np.float32),
        ego_speed=5.0,
        target_speed=6.0,
        signal=0,
        **_labels(ego_to_world),
    )
    with writer.route("route_0000", {"town": "hand-made", "weather": "ClearNoon", "seed": 0}) as route:
        route.add_frame(frame)
    writer.finalize()
    return root


def _share_of(image: np.ndarray, hex_colour: str, tolerance: int = 40) -> float:
    target = np.array([int(hex_colour[i : i + 2], 16) for i in (1, 3, 5)])
    return float((np.abs(image[..., :3].astype(int) - target).max(axis=-1) < tolerance).mean())


def test_show_writes_a_png_with_lanes_in_the_paper_colours(dataset: Path, tmp_path: Path) -> None:
    out = tmp_path / "frame.png"
    assert main([str(dataset), "--frame", "route_0000/0", "--out", str(out)]) == 0
    image = np.asarray(Image.open(out))
    assert image.shape[0] > 400 and image.shape[1] > 1000
    for key in ("plan", "occ", "intersection", "direction"):
        assert _share_of(image, COLORS[key]) > 1e-4, key
    assert not list(tmp_path.glob(".*.tmp"))  # atomic write leaves no temp file


def test_projection_helper_matches_an_independent_pinhole() -> None:
    rig = SensorRig.default()
    points = np.random.default_rng(0).uniform([-30, -30, -2], [30, 30, 3], (200, 3))
    for camera in rig.cameras:
        uv, front = project_to_image(camera, points)
        reference, depth = project(camera, points)
        np.testing.assert_allclose(uv[front], reference[front], atol=1e-9)
        np.testing.assert_array_equal(front, depth > 0.5)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--frame", "route_0000"], "ROUTE/INDEX"),
        (["--frame", "route_0000/5"], "frames 0..0"),
        (["--frame", "route_0009/0"], "no route"),
        (["--frame", "route_0000/0", "--out-suffix"], None),
    ],
)
def test_show_rejects_bad_arguments(
    dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str], message: str | None
) -> None:
    if message is None:  # argparse error: unknown option
        with pytest.raises(SystemExit):
            main([str(dataset), *args, "--out", str(tmp_path / "x.png")])
        return
    assert main([str(dataset), *args, "--out", str(tmp_path / "x.png")]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()


def test_show_reports_missing_dataset_and_unwritable_output(dataset: Path, tmp_path: Path, capsys) -> None:
    assert main([str(tmp_path / "nope"), "--frame", "route_0000/0", "--out", str(tmp_path / "x.png")]) == 2
    assert "does not exist" in capsys.readouterr().err
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    assert main([str(dataset), "--frame", "route_0000/0", "--out", str(blocker / "x.png")]) == 2
    assert "cannot write" in capsys.readouterr().err
