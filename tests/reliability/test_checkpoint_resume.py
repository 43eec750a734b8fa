"""Checkpoints under faults: any config resumes with ``--ckpt_path last`` bit-exactly, a missing or truncated
last checkpoint is one line naming it, and a full disk never leaves a partial file under the final name."""

from __future__ import annotations

import errno
import sys
import tempfile
import typing
from pathlib import Path

import lightning.pytorch  # noqa: F401  # its log handler binds to pytest's stream, not to one capsys
import pytest
import torch

from lfp_lightning.cli import main
from lfp_lightning.core.checkpoint_io import AtomicCheckpointIO
from paths import CONFIGS
from synthetic import tiny_rig, write_dataset

TINY = str(CONFIGS / "tiny.yaml")


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("resume_data")
    rig = tiny_rig(width=256, height=128)  # configs/tiny.yaml's sizes: 128x256 views, N_d 12, N_p 20
    write_dataset(root, towns=("t",), routes_per_town=4, frames=1, rig=rig, n_lanes=12, n_points=20)
    return root


def _fit(root: Path, data: Path, epochs: int, *extra: str) -> int:
    args = ["fit", "--config", TINY, f"--data.data_dir={data}", f"--trainer.default_root_dir={root}"]
    args += [f"--trainer.max_epochs={epochs}", "--trainer.limit_val_batches=1", "--trainer.enable_progress_bar=false"]
    # a fixed schedule horizon: by default it follows max_epochs, and the first part runs fewer epochs
    args += ["--trainer.logger=false", "--model.warmup_steps=1", "--model.max_steps=20"]
    return main([*args, *extra])


@pytest.mark.slow
def test_tiny_config_resumes_bit_exactly(data: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """``configs/tiny.yaml`` names no checkpoint callback: Lightning's default now keeps ``last.ckpt`` in
    ``<default_root_dir>/checkpoints``, and three epochs equal two, a stop, and a resume."""
    monkeypatch.setattr(sys, "argv", ["lfp"])
    assert _fit(tmp_path / "whole", data, 3) == 0
    assert _fit(tmp_path / "parts", data, 2) == 0
    assert _fit(tmp_path / "parts", data, 3, "--ckpt_path=last") == 0
    whole = torch.load(tmp_path / "whole" / "checkpoints" / "last.ckpt", weights_only=True)
    parts = torch.load(tmp_path / "parts" / "checkpoints" / "last.ckpt", weights_only=True)
    assert whole["epoch"] == parts["epoch"] == 2 and whole["global_step"] == parts["global_step"] > 0
    for name, value in whole["state_dict"].items():
        assert torch.equal(value, parts["state_dict"][name]), name


def test_resume_without_a_last_checkpoint_is_one_line(
    data: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(sys, "argv", ["lfp"])
    assert _fit(tmp_path, data, 1, "--ckpt_path=last") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--ckpt_path last: no last.ckpt in" in err[0], err
    assert str(tmp_path / "checkpoints") in err[0]
    assert not (tmp_path / "checkpoints").exists() or not any((tmp_path / "checkpoints").iterdir())


def test_truncated_last_checkpoint_is_one_line_naming_it(
    data: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(sys, "argv", ["lfp"])
    good = {"state_dict": {"w": torch.zeros(1000)}, "epoch": 0}
    last = tmp_path / "checkpoints" / "last.ckpt"
    last.parent.mkdir()
    torch.save(good, last)
    last.write_bytes(last.read_bytes()[: last.stat().st_size // 2])
    assert _fit(tmp_path, data, 1, "--ckpt_path=last") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"checkpoint {last}: not a readable checkpoint" in err[0], err


def test_atomic_checkpoint_io_writes_beside_the_target(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The temp file lives in the checkpoint's folder: a system temp folder on another filesystem (or none at
    all) does not matter, and what is read back is what was saved."""
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "no_such_temp_folder"))
    io = AtomicCheckpointIO()
    target = tmp_path / "run" / "epoch00.ckpt"
    io.save_checkpoint({"state_dict": {"w": torch.arange(5.0)}}, target)
    assert torch.equal(io.load_checkpoint(target)["state_dict"]["w"], torch.arange(5.0))
    assert [p.name for p in target.parent.iterdir()] == ["epoch00.ckpt"]


@pytest.mark.parametrize("wrapped", [False, True], ids=["enospc", "enospc-wrapped"])
def test_full_disk_leaves_no_partial_checkpoint(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, wrapped: bool) -> None:
    """A write that runs out of space half way: the old checkpoint stays whole, no temp file is left, and the
    error says "no space left on device" and names the file (also when the writer wraps the OSError)."""
    io = AtomicCheckpointIO()
    target = tmp_path / "last.ckpt"
    io.save_checkpoint({"step": 1}, target)
    before = target.read_bytes()

    def full_disk_save(obj: object, handle: typing.IO[bytes]) -> None:
        handle.write(b"x" * 4096)
        if wrapped:
            try:
                raise OSError(errno.ENOSPC, "No space left on device")
            except OSError as err:
                raise RuntimeError("[enforce fail at inline_container.cc] . unexpected pos 4096 vs 8192") from err
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(torch, "save", full_disk_save)
    with pytest.raises(OSError, match=rf"no space left on device: {target}") as caught:
        io.save_checkpoint({"step": 2}, target)
    assert caught.value.errno == errno.ENOSPC
    assert target.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["last.ckpt"]
