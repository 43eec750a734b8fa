"""``scripts/dataset_digest.py``: one digest per kind of file, moved only by a change to a file of that kind."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest

from paths import load_script

FILES = {
    "dataset.json": b"{}",
    "route_0000/meta.json": b'{"town": "t"}',
    "route_0000/rgb_front/000000.jpg": b"front0",
    "route_0000/rgb_left/000000.jpg": b"left0",
    "route_0000/lidar/000000.npy": b"points0",
    "route_0000/labels/000000.npz": b"labels0",
    "route_0001/meta.json": b'{"town": "u"}',
    "route_0001/lidar/000000.npy": b"points1",
}


def _dataset(root: Path) -> Path:
    for name, content in FILES.items():
        (root / name).parent.mkdir(parents=True, exist_ok=True)
        (root / name).write_bytes(content)
    return root


def test_digest_per_kind_against_hashlib(tmp_path: Path) -> None:
    digest = load_script("dataset_digest").dataset_digest(_dataset(tmp_path / "data"))
    assert digest["files"] == {"labels": 1, "lidar": 2, "meta": 3, "rgb": 2}
    lidar = "".join(
        f"{name}\0{hashlib.sha256(FILES[name]).hexdigest()}\n"
        for name in ("route_0000/lidar/000000.npy", "route_0001/lidar/000000.npy")
    )
    assert digest["sha256"]["lidar"] == hashlib.sha256(lidar.encode()).hexdigest()


def test_a_change_moves_only_its_kind(tmp_path: Path) -> None:
    script = load_script("dataset_digest")
    root = _dataset(tmp_path / "data")
    before = script.dataset_digest(root)["sha256"]
    (root / "route_0000/rgb_left/000000.jpg").write_bytes(b"left0!")
    changed = script.dataset_digest(root)["sha256"]
    assert [kind for kind in before if before[kind] != changed[kind]] == ["rgb"]
    (root / "route_0001/lidar/000000.npy").rename(root / "route_0001/lidar/000001.npy")
    renamed = script.dataset_digest(root)["sha256"]
    assert [kind for kind in changed if changed[kind] != renamed[kind]] == ["lidar"]


def test_cli_writes_json_and_refuses_a_folder_without_dataset_json(tmp_path: Path, capsys) -> None:
    script = load_script("dataset_digest")
    out = tmp_path / "digest.json"
    assert script.main([str(_dataset(tmp_path / "data")), "--out", str(out)]) == 0
    assert json.loads(out.read_text())["sha256"] == script.dataset_digest(tmp_path / "data")["sha256"]
    (tmp_path / "empty").mkdir()
    assert script.main([str(tmp_path / "empty")]) == 2
    assert "no dataset.json" in capsys.readouterr().err
    with pytest.raises(ValueError, match="not a dataset folder"):
        script.dataset_digest(tmp_path / "missing")
