"""Dataset format v1: round trip, atomic/resumable writing, and clear errors on corruption."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from lfp_lightning.data import DatasetFormatError, DatasetWriter, LFPDataset, read_dataset_info, read_frame
from lfp_lightning.data.format import LABEL_FIELDS
from synthetic import make_frame, tiny_rig, write_dataset


def test_round_trip_is_bit_exact_with_png(tmp_path: Path) -> None:
    written = write_dataset(tmp_path, frames=3, image_format="png")
    info = read_dataset_info(tmp_path)
    assert [r["name"] for r in info.routes] == sorted(written)
    for route, records in written.items():
        for index, record in enumerate(records):
            back = read_frame(info, route, index)
            for name in info.rig.camera_names:
                np.testing.assert_array_equal(back.images[name], record.images[name])
            np.testing.assert_array_equal(back.lidar, record.lidar)
            stored = record.label_arrays()  # the writer's dtypes (scalars as float32/int64)
            for name, (dtype, _) in LABEL_FIELDS.items():
                back_value = np.asarray(getattr(back, name), dtype=dtype)
                assert back_value.tobytes() == stored[name].tobytes(), name


def test_round_trip_jpeg_is_close_and_labels_exact(tmp_path: Path) -> None:
    written = write_dataset(tmp_path, towns=("t",), frames=1, image_format="jpg")
    info = read_dataset_info(tmp_path)
    back = read_frame(info, "route_0000", 0)
    record = written["route_0000"][0]
    for name in info.rig.camera_names:
        error = np.abs(back.images[name].astype(int) - record.images[name].astype(int)).mean()
        assert error < 4.0, f"JPEG error {error} too large for camera {name}"
    np.testing.assert_array_equal(back.lidar, record.lidar)
    np.testing.assert_array_equal(back.points, record.points)


def test_dataset_json_carries_version_and_rig(tmp_path: Path) -> None:
    write_dataset(tmp_path, towns=("t",), frames=1)
    data = json.loads((tmp_path / "dataset.json").read_text())
    assert data["format"] == "lfp-dataset" and data["version"] == 1
    assert [c["name"] for c in data["rig"]["cameras"]] == ["front", "left", "right", "rear"]
    assert data["rig"]["lidar"]["channels"] == 32
    assert not list(tmp_path.rglob("*.tmp")), "temp files left behind"


def _corrupt_cases(root: Path) -> dict[str, tuple[Path, str]]:
    return {
        "missing camera": (root / "route_0000" / "rgb_left" / "0001.png", "missing image of camera 'left'"),
        "truncated npy": (root / "route_0000" / "lidar" / "0000.npy", "corrupt or truncated .npy"),
        "corrupt image": (root / "route_0000" / "rgb_front" / "0000.png", "corrupt image"),
        "truncated labels": (root / "route_0000" / "labels" / "0001.npz", "corrupt or truncated .npz"),
    }


@pytest.mark.parametrize("case", ["missing camera", "truncated npy", "corrupt image", "truncated labels"])
def test_corruptions_name_the_file(tmp_path: Path, case: str) -> None:
    write_dataset(tmp_path, towns=("t",), frames=2)
    path, message = _corrupt_cases(tmp_path)[case]
    if case == "missing camera":
        path.unlink()
    else:
        data = path.read_bytes()
        path.write_bytes(data[: len(data) // 2] if "truncated" in case else b"\x89PNG garbage" + data[40:80])
    info = read_dataset_info(tmp_path)
    frame = int(path.stem)
    with pytest.raises(DatasetFormatError, match=message) as err:
        read_frame(info, "route_0000", frame)
    assert str(path) in str(err.value)
    if case == "missing camera":
        with pytest.raises(DatasetFormatError, match="file is missing"):
            LFPDataset(tmp_path)


def test_wrong_version_and_format_rejected(tmp_path: Path) -> None:
    write_dataset(tmp_path, towns=("t",), frames=1)
    path = tmp_path / "dataset.json"
    data = json.loads(path.read_text())
    path.write_text(json.dumps({**data, "version": 2}))
    with pytest.raises(DatasetFormatError, match=r"format version 2 is not supported"):
        read_dataset_info(tmp_path)
    path.write_text(json.dumps({**data, "format": "other"}))
    with pytest.raises(DatasetFormatError, match=r"'format' must be 'lfp-dataset'"):
        read_dataset_info(tmp_path)
    path.write_text("{not json")
    with pytest.raises(DatasetFormatError, match=r"dataset.json: not valid JSON"):
        read_dataset_info(tmp_path)


def test_wrong_label_shape_rejected(tmp_path: Path) -> None:
    write_dataset(tmp_path, towns=("t",), frames=1)
    path = tmp_path / "route_0000" / "labels" / "0000.npz"
    with np.load(path) as archive:
        labels = {k: archive[k] for k in archive.files}
    labels["points"] = labels["points"][:2]
    np.savez(path, **labels)
    with pytest.raises(DatasetFormatError, match=r"field 'points' has shape \[2, 2, 4, 3\], expected \[4, 2, 4, 3\]"):
        read_frame(read_dataset_info(tmp_path), "route_0000", 0)


def test_writer_rejects_bad_frames(tmp_path: Path) -> None:
    rig = tiny_rig()
    writer = DatasetWriter(tmp_path, rig, n_lanes=4, n_points=8)
    frame = make_frame(np.random.default_rng(0), rig)
    del frame.images["rear"]
    with writer.route("route_0000", {"town": "t"}) as route, pytest.raises(ValueError, match="do not match the rig"):
        route.add_frame(frame)
    frame = make_frame(np.random.default_rng(0), rig)
    frame.lidar = frame.lidar.astype(np.float64)
    with pytest.raises(ValueError, match="field 'lidar' has dtype float64"):
        writer.route_writer("route_0001", {}).add_frame(frame)


def test_interrupted_route_is_redone_and_finished_routes_kept(tmp_path: Path) -> None:
    rig = tiny_rig()
    rng = np.random.default_rng(0)
    writer = DatasetWriter(tmp_path, rig, n_lanes=4, n_points=8)
    with writer.route("route_0000", {"town": "t"}) as route:
        route.add_frame(make_frame(rng, rig))
    half = writer.route_writer("route_0001", {"town": "t"})
    half.add_frame(make_frame(rng, rig))  # never closed: an interrupted run
    assert writer.completed_routes() == {"route_0000"}
    again = DatasetWriter(tmp_path, rig, n_lanes=4, n_points=8)  # resume
    assert again.completed_routes() == {"route_0000"}
    redo = again.route_writer("route_0001", {"town": "t"})
    assert redo.num_frames == 0 and not list(redo.partial_dir.iterdir())
    redo.add_frame(make_frame(rng, rig))
    redo.close()
    info = again.finalize()
    assert [(r["name"], r["num_frames"]) for r in info.routes] == [("route_0000", 1), ("route_0001", 1)]
    with pytest.raises(ValueError, match="different 'n_lanes'"):
        DatasetWriter(tmp_path, rig, n_lanes=5, n_points=8)


def test_unwritable_folder_is_a_clear_error(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(ValueError, match="cannot create the dataset folder"):
        DatasetWriter(blocker / "sub", tiny_rig())


def test_the_signal_camera_is_written_read_and_batched(tmp_path: Path) -> None:
    from lfp_lightning.data.rig import SIGNAL_CAMERA_NAME, SensorRig, signal_camera

    rig = tiny_rig().with_signal(signal_camera(48, 40))
    assert SensorRig.from_json(rig.to_json()).to_json() == rig.to_json()
    assert "signal_camera" not in tiny_rig().to_json()
    written = write_dataset(tmp_path / "png", towns=("t",), frames=2, rig=rig, image_format="png")
    info = read_dataset_info(tmp_path / "png")
    assert info.rig.to_json() == rig.to_json()
    back = read_frame(info, "route_0000", 1)
    np.testing.assert_array_equal(back.images[SIGNAL_CAMERA_NAME], written["route_0000"][1].images[SIGNAL_CAMERA_NAME])
    item = LFPDataset(tmp_path / "png")[1].sensors
    assert item.signal_image is not None and item.signal_image.shape == (1, 3, 40, 48)
    assert item.images.shape[1] == 4  # the signal camera is not a view
    # JPEG: a 2x2 red lamp on a dark housing keeps its colour (the signal camera is stored without 4:2:0)
    frame = make_frame(np.random.default_rng(0), rig)
    lamp = np.full((40, 48, 3), 20, np.uint8)
    lamp[10:12, 21:23] = (250, 30, 30)
    frame.images[SIGNAL_CAMERA_NAME] = lamp
    writer = DatasetWriter(tmp_path / "jpg", rig=rig, n_lanes=4, n_points=8, image_format="jpg")
    with writer.route("route_0000", {"town": "t"}) as route:
        route.add_frame(frame)
    writer.finalize({"train": [], "val": [], "test": ["route_0000"]})
    red = read_frame(read_dataset_info(tmp_path / "jpg"), "route_0000", 0).images[SIGNAL_CAMERA_NAME][10:12, 21:23]
    assert (red[..., 0].astype(int) - red[..., 1] > 120).all(), red
    with pytest.raises(ValueError, match="do not match the rig"):
        writer2 = DatasetWriter(tmp_path / "bad", rig=rig, n_lanes=4, n_points=8)
        with writer2.route("route_0000", {"town": "t"}) as route:
            frame.images.pop(SIGNAL_CAMERA_NAME)
            route.add_frame(frame)
    with pytest.raises(ValueError, match="unknown keys"):
        SensorRig.from_json({**rig.to_json(), "signal": {}})
