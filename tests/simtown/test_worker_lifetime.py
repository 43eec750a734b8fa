"""A killed ``lfp generate`` takes its worker processes with it (nothing keeps writing routes)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.skipif(not Path("/proc").is_dir(), reason="reads child processes from /proc (Linux)")


def _children(pid: int) -> set[int]:
    found: set[int] = set()
    for task in Path(f"/proc/{pid}/task").glob("*"):
        text = (task / "children").read_text() if (task / "children").is_file() else ""
        found |= {int(c) for c in text.split()}
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().split(") ")[-1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state != "Z"


def test_workers_exit_when_generate_is_killed(tmp_path: Path) -> None:
    sizes = ["--width", "32", "--height", "16", "--n-lanes", "2", "--n-points", "4", "--workers", "2", "--no-progress"]
    args = [
        "--out",
        str(tmp_path / "data"),
        "--towns",
        "town_grid",
        "--routes",
        "4",
        "--frames-per-route",
        "400",
        *sizes,
    ]
    code = "import sys; from lfp_lightning.cli import main; sys.exit(main(['generate', *sys.argv[1:]]))"
    parent = subprocess.Popen([sys.executable, "-c", code, *args], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline, workers = time.monotonic() + 60, set()
        while time.monotonic() < deadline and len(workers) < 2:
            workers = {c for c in _children(parent.pid) if "spawn_main" in Path(f"/proc/{c}/cmdline").read_text()}
            time.sleep(0.2)
        assert len(workers) >= 2, "the workers never started"
        # both initialised (the watchdog starts first in the initializer) and writing: two routes in progress
        # (a fixed sleep was too short on a loaded machine, where importing the world takes seconds)
        deadline, partial = time.monotonic() + 120, []
        while time.monotonic() < deadline and len(partial) < 2:
            partial = list((tmp_path / "data").glob("*.partial"))
            time.sleep(0.2)
        assert len(partial) >= 2, "the workers never started a route"
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait(10)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and any(_alive(w) for w in workers):
            time.sleep(0.2)
        assert not [w for w in workers if _alive(w)], "workers outlived the killed lfp generate"
    finally:
        if parent.poll() is None:
            parent.kill()
