"""A dataset cannot point outside itself, and out-of-range values are refused naming the file."""

from __future__ import annotations

import json
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from lfp_lightning.data import DatasetFormatError, LFPDataModule, LFPDataset, read_dataset_info, read_frame
from lfp_lightning.data.datamodule import resolve_splits
from synthetic import write_dataset


def _edit_json(path: Path, edit) -> None:  # type: ignore[no-untyped-def]
    data = json.loads(path.read_text())
    path.write_text(json.dumps(edit(data)))


@pytest.mark.parametrize("name", ["/etc", "../../..", "..", ".hidden", "a/b", "", "route_0000.partial", 7])
def test_route_names_must_be_plain_folder_names(tmp_path: Path, name: object) -> None:
    write_dataset(tmp_path, towns=("t",), frames=1)
    _edit_json(tmp_path / "dataset.json", lambda d: {**d, "routes": [{**d["routes"][0], "name": name}]})
    with pytest.raises(DatasetFormatError, match="is not a plain folder name inside the dataset"):
        read_dataset_info(tmp_path)
    write_dataset(tmp_path / "ok", towns=("t",), frames=1)
    with pytest.raises(DatasetFormatError, match="not a plain folder name"):
        read_frame(read_dataset_info(tmp_path / "ok"), name, 0)  # type: ignore[arg-type]  # a caller's name too


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ([1, 2], "expected a JSON object, got a JSON list"),
        ("routes-not-a-list", "'routes' must be a list of objects"),
        ("n_lanes-zero", "n_lanes must be a positive integer"),
        ("splits-bad", "'splits' must map split names to lists"),
    ],
)
def test_malformed_dataset_json_names_the_file(tmp_path: Path, content: object, message: str) -> None:
    write_dataset(tmp_path, towns=("t",), frames=1)
    path = tmp_path / "dataset.json"
    data = json.loads(path.read_text())
    edits = {
        "routes-not-a-list": {**data, "routes": {"name": "route_0000"}},
        "n_lanes-zero": {**data, "n_lanes": 0},
        "splits-bad": {**data, "splits": {"val": "route_0000"}},
    }
    path.write_text(json.dumps(edits.get(content, content) if isinstance(content, str) else content))
    with pytest.raises(DatasetFormatError, match=message) as err:
        read_dataset_info(tmp_path)
    assert str(path) in str(err.value)


def test_negative_frame_count_is_refused_not_dropped(tmp_path: Path) -> None:
    write_dataset(tmp_path, towns=("t",), frames=1)
    meta = tmp_path / "route_0000" / "meta.json"
    _edit_json(meta, lambda d: {**d, "num_frames": -1})
    with pytest.raises(DatasetFormatError, match=r"meta.json: num_frames must be an integer >= 0, got -1"):
        LFPDataset(tmp_path)


def _png_header(width: int, height: int) -> bytes:
    """A PNG whose header claims ``width x height`` pixels (no real pixel data)."""

    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0" * 64)) + chunk(b"IEND", b"")


@pytest.mark.parametrize(
    ("size", "message"), [((15000, 15000), "corrupt image|not decoded"), ((128, 64), "not decoded")]
)
def test_oversized_or_wrong_size_images_are_refused_before_decoding(
    tmp_path: Path, size: tuple[int, int], message: str
) -> None:
    write_dataset(tmp_path, towns=("t",), frames=1)
    path = tmp_path / "route_0000" / "rgb_front" / "0000.png"
    if size[0] > 10000:
        path.write_bytes(_png_header(*size))  # a decompression bomb: PIL refuses it on open
    else:
        Image.new("RGB", size).save(path)
    with pytest.raises(DatasetFormatError, match=message) as err:
        read_frame(read_dataset_info(tmp_path), "route_0000", 0)
    assert str(path) in str(err.value)


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("points", 1e4, "lane points span x"),
        ("target_point", 1e4, "target_point is 14142 m away"),
        ("ego_speed", -3.0, "ego_speed -3.0 m/s is outside"),
        ("target_speed", 500.0, "target_speed 500.0 m/s is outside"),
        ("signal", 9, "signal 9 is not 0"),
    ],
)
def test_out_of_range_labels_are_refused(tmp_path: Path, field: str, value: float, message: str) -> None:
    write_dataset(tmp_path, towns=("t",), frames=1)
    path = tmp_path / "route_0000" / "labels" / "0000.npz"
    with np.load(path) as archive:
        labels = {k: archive[k] for k in archive.files}
    if field == "points":
        labels["valid"][0] = True
        labels["points"][0, 0, 0, 0] = value
    else:
        labels[field] = np.full_like(labels[field], value)
    np.savez(path, **labels)
    with pytest.raises(DatasetFormatError, match=message) as err:
        read_frame(read_dataset_info(tmp_path), "route_0000", 0)
    assert str(path) in str(err.value)


def test_lidar_beyond_the_rig_range_is_refused(tmp_path: Path) -> None:
    write_dataset(tmp_path, towns=("t",), frames=1)
    path = tmp_path / "route_0000" / "lidar" / "0000.npy"
    scan = np.load(path)
    scan[0, :3] = (5000.0, 0.0, 0.0)
    np.save(path, scan)
    with pytest.raises(DatasetFormatError, match=r"lies 5000.0 m from the ego, beyond the rig's range"):
        read_frame(read_dataset_info(tmp_path), "route_0000", 0)


@pytest.mark.parametrize("routes", [2, 3, 5, 9])
def test_a_random_split_of_a_few_routes_still_validates(tmp_path: Path, routes: int) -> None:
    """``lfp generate``'s default writes 10 routes, of which its test town takes some; a split of fewer than 10
    routes used to round the val share to 0 and leave ``lfp fit`` without validation data."""
    write_dataset(tmp_path, towns=("t",), routes_per_town=routes, frames=1)
    splits = resolve_splits(read_dataset_info(tmp_path))
    assert len(splits["val"]) == 1 and len(splits["train"]) >= 1
    assert len(splits["test"]) == (1 if routes >= 3 else 0)
    assert sorted(name for names in splits.values() for name in names) == sorted(
        r["name"] for r in read_dataset_info(tmp_path).routes
    )
    module = LFPDataModule(tmp_path, batch_size=1)
    module.setup("fit")
    assert len(module.val_dataloader().dataset) == 1  # type: ignore[arg-type]
