"""A ``lfp fit`` that fails before its first optimiser step (missing dataset, a config that does not fit the
data) leaves nothing behind: no ``lightning_logs/`` version folder, no CSV log folder, no checkpoint folder."""

from __future__ import annotations

import sys
from pathlib import Path

import lightning.pytorch  # noqa: F401  # its log handler binds to pytest's stream, not to one capsys
import pytest

from lfp_lightning.cli import main
from paths import CONFIGS
from synthetic import write_dataset


@pytest.fixture(scope="module")
def wrong_size_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Images too small for configs/tiny.yaml's CLM pooling: the model fails in its first forward."""
    root = tmp_path_factory.mktemp("wrong_size")
    write_dataset(root, towns=("t",), routes_per_town=4, frames=1)
    return root


@pytest.mark.parametrize("config", ["tiny.yaml", "cpu.yaml"])  # TensorBoard's default logger; a CSVLogger
@pytest.mark.parametrize("data", ["missing", "wrong size"])
def test_a_fit_that_fails_before_training_leaves_nothing(
    config: str, data: str, wrong_size_data: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(sys, "argv", ["lfp"])
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)  # configs/cpu.yaml writes under runs/cpu of the working folder, tiny.yaml into it
    folder = tmp_path / "nope" if data == "missing" else wrong_size_data
    args = [
        "fit",
        "--config",
        str(CONFIGS / config),
        f"--data.data_dir={folder}",
        "--trainer.enable_progress_bar=false",
    ]
    assert main(args) == 2
    assert sorted(str(p.relative_to(work)) for p in work.rglob("*")) == []
