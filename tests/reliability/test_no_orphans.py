"""Killing ``lfp evaluate --workers 2`` (SIGKILL, SIGTERM or Ctrl-C) leaves no process behind within seconds:
the workers end with their parent and nothing else (a multiprocessing manager) is started that could outlive it."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("traci", reason="lfp evaluate needs the simtown extra (SUMO)")


def _session_members(session: int) -> list[int]:
    """PIDs of the live (not zombie) processes whose session id is ``session``."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        state, sid = fields[0], int(fields[3])
        if sid == session and state != "Z":
            found.append(int(entry.name))
    return found


@pytest.mark.slow
@pytest.mark.parametrize("how", ["SIGKILL", "SIGTERM", "Ctrl-C"])
def test_killed_evaluate_leaves_no_process(how: str, tmp_path: Path) -> None:
    args = ["evaluate", "--suite", "short", "--agent", "sumo", "--routes", "4", "--workers", "2"]
    args += ["--out", str(tmp_path / "out")]
    code = "import sys; from lfp_lightning.cli import main; sys.exit(main(sys.argv[1:]))"
    process = subprocess.Popen(  # its own session: every process it starts shares the session id
        [sys.executable, "-c", code, *args], start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    deadline = time.monotonic() + 120
    while len(_session_members(process.pid)) < 3:  # the parent and both workers are up
        assert process.poll() is None, process.stderr.read().decode()[-2000:] if process.stderr else ""
        assert time.monotonic() < deadline, "the workers did not start within 120 s"
        time.sleep(0.2)
    time.sleep(2.0)  # well inside the first routes
    if how == "Ctrl-C":
        os.killpg(process.pid, signal.SIGINT)  # a terminal sends it to the whole foreground group
    else:
        os.kill(process.pid, getattr(signal, how))
    process.wait(timeout=60)
    deadline = time.monotonic() + 10
    while (left := _session_members(process.pid)) and time.monotonic() < deadline:
        time.sleep(0.2)
    for pid in left:
        os.kill(pid, signal.SIGKILL)
    assert not left, f"{how}: {len(left)} process(es) left behind: {left}"
