"""Perturbed-pose frames (``simtown.perturb``): the moved ego frame, and labels exact for it in a generated route."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from lfp_lightning.data.format import read_dataset_info, read_frame
from lfp_lightning.simtown.cli import generate_main
from lfp_lightning.simtown.perturb import PosePerturbation, perturb_snapshot
from lfp_lightning.simtown.scene import ActorBox, SceneSnapshot, pose_matrix, world_to_ego_points

TINY = ["--towns", "town_grid", "--weathers", "ClearNoon", "--frames-per-route", "4", "--routes", "1"]
TINY += ["--width", "64", "--height", "32", "--seed", "5", "--no-progress", "--n-lanes", "6"]


def _snapshot(yaw: float) -> SceneSnapshot:
    box = ActorBox(1, np.array([10.0, 5.0, 0.8]), yaw, np.array([4.5, 1.9, 1.6]), (255, 255, 255))
    return SceneSnapshot(0.0, pose_matrix(10.0, 5.0, 0.0, yaw), [], [], box)


def test_the_moved_frame_is_shifted_left_turned_and_on_the_ground() -> None:
    snapshot = _snapshot(math.radians(30))
    moved = perturb_snapshot(snapshot, 0.8, 5.0, height=lambda x, y: 0.1 * x)
    left = np.array([-math.sin(math.radians(30)), math.cos(math.radians(30))])
    assert np.allclose(moved.ego_to_world[:2, 3], np.array([10.0, 5.0]) + 0.8 * left)
    assert moved.ego_to_world[2, 3] == pytest.approx(0.1 * moved.ego_to_world[0, 3])
    yaw = math.atan2(moved.ego_to_world[1, 0], moved.ego_to_world[0, 0])
    assert math.degrees(yaw) == pytest.approx(35.0)
    assert moved.ego_box.yaw == pytest.approx(yaw) and np.allclose(moved.ego_box.center[:2], moved.ego_to_world[:2, 3])
    # the old origin now lies 0.8 m to the right of the new ego, slightly ahead (5 degrees of turn)
    old = world_to_ego_points(moved.ego_to_world, snapshot.ego_to_world[:3, 3])
    assert old[1] == pytest.approx(-0.8 * math.cos(math.radians(5)), abs=1e-9)
    assert perturb_snapshot(snapshot, 0.0, 0.0, height=lambda x, y: 0.0) is snapshot


def test_draw_respects_probability_and_bounds_and_bad_values_are_refused() -> None:
    rng = np.random.default_rng(0)
    draws = [PosePerturbation(0.5, 1.0, 10.0).draw(rng) for _ in range(2000)]
    moved = [d for d in draws if d != (0.0, 0.0)]
    assert 0.45 < len(moved) / len(draws) < 0.55
    assert max(abs(d[0]) for d in moved) <= 1.0 and max(abs(d[1]) for d in moved) <= 10.0
    assert all(PosePerturbation(0.0).draw(rng) == (0.0, 0.0) for _ in range(10))
    for bad in ({"probability": 1.5}, {"lateral_m": -1.0}, {"yaw_deg": float("nan")}):
        with pytest.raises(ValueError, match="pose perturbation"):
            PosePerturbation(**bad)


@pytest.fixture(scope="module")
def pair(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("perturb")
    plain, moved = root / "plain", root / "moved"
    assert generate_main(["--out", str(plain), *TINY]) == 0
    assert generate_main(["--out", str(moved), *TINY, "--perturb", "1.0", "--perturb-lateral", "0.9"]) == 0
    return plain, moved


def test_labels_follow_the_perturbed_pose(pair: tuple[Path, Path]) -> None:
    """Same route and seed: the lane labels of a perturbed frame are the plain frame's, moved into its pose."""
    plain, moved = pair
    meta = json.loads((moved / "route_0000" / "meta.json").read_text())
    assert meta["pose_perturbation"]["probability"] == 1.0 and meta["label_stations"]["kind"] == "nearest_point"
    offsets = meta["pose_offsets"]
    assert len(offsets) == 4 and all(0 < abs(lat) <= 0.9 and abs(yaw) <= 10 for lat, yaw in offsets)
    info_p, info_m = read_dataset_info(plain), read_dataset_info(moved)
    for index, (lateral, yaw) in enumerate(offsets):
        a, b = read_frame(info_p, "route_0000", index), read_frame(info_m, "route_0000", index)
        assert not np.array_equal(a.images["front"], b.images["front"])  # rendered from elsewhere
        own = 0  # the slot whose first station lies nearest the ego: its own lane, in both frames
        centre_a = a.points[own].mean(axis=0)[0]  # first station, plain ego frame
        c, s = math.cos(math.radians(yaw)), math.sin(math.radians(yaw))
        expected = np.array([[c, s], [-s, c]]) @ (centre_a[:2] - np.array([0.0, lateral]))
        nearest = b.points[b.valid].mean(axis=1)[:, 0, :2]  # first stations in the moved frame
        assert np.min(np.linalg.norm(nearest - expected, axis=1)) < 0.6  # stations restart at the nearest point


def test_resume_with_another_perturbation_is_refused(pair: tuple[Path, Path], capsys) -> None:
    _, moved = pair
    assert generate_main(["--out", str(moved), *TINY, "--perturb", "0.5"]) == 2
    assert "pose_perturbation" in capsys.readouterr().err
    assert generate_main(["--out", str(moved), *TINY, "--perturb", "-0.1"]) == 2
