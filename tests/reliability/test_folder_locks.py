"""One writer per output folder: a second ``generate``, ``evaluate`` or ``fit`` on a folder another live process
holds is refused in one line naming the holder's PID; the lock dies with its holder."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import lightning.pytorch  # noqa: F401  # its log handler binds to pytest's stream, not to one capsys
import pytest

from lfp_lightning.cli import main
from lfp_lightning.core.folder_lock import LOCK_NAME, FolderInUseError, hold_folder
from paths import CONFIGS

HOLD = (
    "import sys, time\n"
    "from lfp_lightning.core.folder_lock import hold_folder\n"
    "with hold_folder(sys.argv[1], 'lfp test-holder'):\n"
    "    print('held', flush=True)\n"
    "    time.sleep(60)\n"
)


@pytest.fixture
def holder(tmp_path: Path) -> Iterator[tuple[Path, subprocess.Popen[str]]]:
    """A child process that holds ``tmp_path / "out"``; yields (folder, process)."""
    folder = tmp_path / "out"
    process = subprocess.Popen([sys.executable, "-c", HOLD, str(folder)], stdout=subprocess.PIPE, text=True)
    assert process.stdout is not None and process.stdout.readline().strip() == "held"
    yield folder, process
    process.kill()
    process.wait()


def test_a_held_folder_is_refused_naming_the_holder(holder: tuple[Path, subprocess.Popen[str]]) -> None:
    folder, process = holder
    refused = pytest.raises(FolderInUseError, match=rf"in use by lfp test-holder \(PID {process.pid}\)")
    with refused, hold_folder(folder, "second"):
        pass


def test_the_lock_dies_with_its_holder(holder: tuple[Path, subprocess.Popen[str]]) -> None:
    folder, process = holder
    os.kill(process.pid, signal.SIGKILL)
    process.wait()
    with hold_folder(folder, "after") as held:
        assert (held / LOCK_NAME).read_text().strip() == f"after (PID {os.getpid()})"


def test_a_folder_made_only_for_the_lock_is_removed(tmp_path: Path) -> None:
    with hold_folder(tmp_path / "new", "x"):
        assert (tmp_path / "new" / LOCK_NAME).exists()
    assert not (tmp_path / "new").exists()
    with hold_folder(tmp_path / "kept", "x") as held:
        (held / "result.json").write_text("{}")
    assert sorted(p.name for p in (tmp_path / "kept").iterdir()) == [LOCK_NAME, "result.json"]


def _one_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


def test_generate_refuses_a_held_folder(
    holder: tuple[Path, subprocess.Popen[str]], capsys: pytest.CaptureFixture[str]
) -> None:
    pytest.importorskip("traci", reason="lfp generate needs the simtown extra (SUMO)")
    folder, process = holder
    assert main(["generate", "--out", str(folder), "--routes", "1", "--frames-per-route", "1", "--no-progress"]) == 2
    line = _one_line(capsys)
    assert line.startswith("lfp generate: error:") and f"PID {process.pid}" in line


def test_evaluate_refuses_a_held_folder(
    holder: tuple[Path, subprocess.Popen[str]], capsys: pytest.CaptureFixture[str]
) -> None:
    folder, process = holder
    args = ["evaluate", "--suite", "short", "--agent", "brake", "--routes", "1", "--out", str(folder)]
    assert main(args) == 2
    line = _one_line(capsys)
    assert line.startswith("lfp evaluate: error:") and f"PID {process.pid}" in line
    assert sorted(p.name for p in folder.iterdir()) == [LOCK_NAME]  # nothing written


def test_fit_refuses_a_held_checkpoint_folder(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    from synthetic import write_dataset

    monkeypatch.setattr(sys, "argv", ["lfp"])
    write_dataset(tmp_path / "data", towns=("t",), routes_per_town=4, frames=1)
    folder = tmp_path / "root" / "checkpoints"
    process = subprocess.Popen([sys.executable, "-c", HOLD, str(folder)], stdout=subprocess.PIPE, text=True)
    try:
        assert process.stdout is not None and process.stdout.readline().strip() == "held"
        args = ["fit", "--config", str(CONFIGS / "tiny.yaml"), f"--data.data_dir={tmp_path / 'data'}"]
        args += [f"--trainer.default_root_dir={tmp_path / 'root'}", "--trainer.logger=false"]
        started = time.perf_counter()
        assert main(args) == 2
        assert time.perf_counter() - started < 30
        line = _one_line(capsys)
        assert line.startswith("lfp fit: error:") and f"PID {process.pid}" in line
    finally:
        process.kill()
        process.wait()
