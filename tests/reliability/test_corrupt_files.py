"""Every refusal of a damaged dataset names the file (for labels: route and frame through its path): truncated
images, LiDAR scans, labels, ``meta.json`` and ``dataset.json``, labels whose ``occ_agent`` disagrees with
``occ``, and a dataset whose generation never finished, which also names the command that resumes it."""

from __future__ import annotations

import json
import shutil
import sys
from collections.abc import Callable
from pathlib import Path

import lightning.pytorch  # noqa: F401  # its log handler binds to pytest's stream, not to one capsys
import numpy as np
import pytest

from lfp_lightning.cli import main
from lfp_lightning.data.format import DatasetWriter
from paths import CONFIGS
from synthetic import tiny_rig, write_dataset

ROUTE_FILE = "route_0000/{}"


def _truncate(path: Path) -> Path:
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    return path


def _occ_agent_off(path: Path) -> Path:
    with np.load(path) as archive:
        arrays = {k: archive[k] for k in archive.files}
    arrays["occ"] = np.ones_like(arrays["occ"])
    arrays["occ_agent"] = np.zeros_like(arrays["occ_agent"])
    np.savez(path, **arrays)  # type: ignore[arg-type]
    return path


@pytest.fixture(scope="module")
def clean(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("corrupt") / "clean"
    rig = tiny_rig(width=256, height=128)  # configs/tiny.yaml's sizes
    write_dataset(root, towns=("t",), routes_per_town=4, frames=1, rig=rig, n_lanes=12, n_points=20,
                  image_format="jpg")  # fmt: skip
    return root


def _damaged(clean: Path, tmp_path: Path, relative: str, damage: Callable[[Path], Path]) -> tuple[Path, list[Path]]:
    """A copy of ``clean`` with ``relative`` damaged in every route (or once, outside the routes)."""
    root = shutil.copytree(clean, tmp_path / "data")
    names = [r["name"] for r in json.loads((root / "dataset.json").read_text())["routes"]]
    paths = [root / relative.replace("route_0000", name) for name in names] if "route_0000" in relative else []
    paths = paths or [root / relative]
    for path in paths:
        damage(path)
    return root, paths


LABEL_CASES = {
    "truncated labels": ("route_0000/labels/0000.npz", _truncate, "corrupt or truncated .npz"),
    "truncated meta.json": ("route_0000/meta.json", _truncate, "not valid JSON"),
    "truncated dataset.json": ("dataset.json", _truncate, "not valid JSON"),
    "occ_agent against occ": ("route_0000/labels/0000.npz", _occ_agent_off, "occ_agent is non-zero where"),
}
SENSOR_CASES = {
    "truncated image": ("route_0000/rgb_front/0000.jpg", _truncate, "corrupt image"),
    "truncated LiDAR": ("route_0000/lidar/0000.npy", _truncate, "corrupt or truncated .npy"),
}


def _one_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


@pytest.mark.parametrize("case", list(LABEL_CASES))
def test_damaged_labels_are_refused_naming_the_file(
    case: str, clean: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    relative, damage, fragment = LABEL_CASES[case]
    root, damaged = _damaged(clean, tmp_path, relative, damage)
    assert main(["baseline", "--train", str(root), "--test", str(root), "--train-split", "train"]) == 2
    line = _one_line(capsys)
    assert any(f"{path}:" in line for path in damaged) and fragment in line, line


@pytest.mark.parametrize("case", list(SENSOR_CASES))
def test_damaged_sensor_files_are_refused_naming_the_file(
    case: str, clean: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(sys, "argv", ["lfp"])
    relative, damage, fragment = SENSOR_CASES[case]
    root, damaged = _damaged(clean, tmp_path, relative, damage)
    args = ["validate", "--config", str(CONFIGS / "tiny.yaml"), f"--data.data_dir={root}", "--trainer.logger=false"]
    args += ["--trainer.enable_progress_bar=false", f"--trainer.default_root_dir={tmp_path / 'run'}"]
    assert main(args) == 2
    line = _one_line(capsys)
    assert any(str(path) in line for path in damaged) and fragment in line, line


def test_an_unfinished_dataset_says_so_and_how_to_resume(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    command = "lfp generate --out data --routes 300"
    DatasetWriter(tmp_path / "data", rig=tiny_rig(), resume_command=command)  # a generator killed at once
    assert main(["baseline", "--train", str(tmp_path / "data"), "--test", str(tmp_path / "data")]) == 2
    line = _one_line(capsys)
    assert "the dataset is unfinished" in line and f"resume it with: {command}" in line, line
