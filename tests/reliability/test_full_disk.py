"""A full disk while a dataset or a result is written: the message says ``no space left on device`` and names
the file, also when the writing library reports only a short write (numpy: "N requested and M written")."""

from __future__ import annotations

import errno
from pathlib import Path

import numpy as np
import pytest

from lfp_lightning.core import atomic
from lfp_lightning.core.atomic import atomic_write, atomic_write_text
from lfp_lightning.data import format_write


def _short_write(handle: object) -> None:
    raise OSError("116528 requested and 44000 written")  # numpy's message, no errno


def test_a_short_write_on_a_full_disk_says_so(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(atomic, "_is_full", lambda folder: True)
    with pytest.raises(OSError, match=f"no space left on device: {tmp_path / 'scan.npy'}") as caught:
        atomic_write(tmp_path / "scan.npy", _short_write)
    assert caught.value.errno == errno.ENOSPC and list(tmp_path.iterdir()) == []
    with pytest.raises(OSError, match=f"no space left on device: {tmp_path / 'frame.npy'}"):
        format_write._write(tmp_path / "frame.npy", _short_write)


def test_a_short_write_with_space_left_keeps_its_own_message(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(atomic, "_is_full", lambda folder: False)
    with pytest.raises(OSError, match="116528 requested and 44000 written"):
        atomic_write(tmp_path / "scan.npy", _short_write)
    with pytest.raises(OSError, match="116528 requested"):
        format_write._write(tmp_path / "frame.npy", _short_write)


def test_enospc_from_the_kernel_names_the_file(tmp_path: Path) -> None:
    def no_space(handle: object) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    with pytest.raises(OSError, match=f"no space left on device: {tmp_path / 'a.json'}"):
        atomic_write(tmp_path / "a.json", no_space)
    atomic_write_text(tmp_path / "b.json", "{}")  # and an ordinary write still works
    assert (tmp_path / "b.json").read_text() == "{}"
    np.save(tmp_path / "c.npy", np.zeros(3))  # (numpy itself is untouched)
