"""Progress that suits its output: with stderr not a terminal (a pipe, a log file) ``lfp fit`` and
``lfp generate`` write plain lines, not tqdm's carriage-return redraws."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from lfp_lightning.core.progress import LineProgress
from paths import CONFIGS
from synthetic import tiny_rig, write_dataset

CODE = "import sys; from lfp_lightning.cli import main; sys.exit(main(sys.argv[1:]))"


def _run(args: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", CODE, *args], cwd=cwd, capture_output=True, text=True, timeout=600)


def test_line_progress_prints_at_most_every_interval(capsys: pytest.CaptureFixture[str]) -> None:
    bar = LineProgress(total=1000, desc="work", unit="frame", interval_s=3600)
    for _ in range(1000):
        bar.update()
    bar.set_postfix_str("route_0007")
    bar.close()
    bar.close()
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("work: 1000/1000 frame (") and lines[0].endswith("route_0007")


@pytest.mark.slow
def test_fit_to_a_pipe_writes_lines_not_redraws(tmp_path: Path) -> None:
    rig = tiny_rig(width=256, height=128)
    write_dataset(tmp_path / "data", towns=("t",), routes_per_town=4, frames=2, rig=rig, n_lanes=12, n_points=20)
    args = ["fit", "--config", str(CONFIGS / "tiny.yaml"), f"--data.data_dir={tmp_path / 'data'}"]
    args += ["--trainer.max_epochs=2", "--trainer.logger=false", f"--trainer.default_root_dir={tmp_path / 'run'}"]
    done = _run(args, tmp_path)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stderr.count("\r") == 0, done.stderr[-2000:]
    assert "epoch 1: validation val_loss" in done.stderr


def test_generate_to_a_pipe_writes_lines_not_redraws(tmp_path: Path) -> None:
    pytest.importorskip("traci", reason="lfp generate needs the simtown extra (SUMO)")
    args = ["generate", "--out", str(tmp_path / "d"), "--routes", "2", "--frames-per-route", "2"]
    args += ["--width", "64", "--height", "32", "--workers", "1"]
    done = _run(args, tmp_path)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stderr.count("\r") == 0, done.stderr[-2000:]
    assert "lfp generate: 4/4 frame" in done.stderr
