"""SUMO's executables: where they are, and running a network tool atomically into a ``.net.xml`` file."""

from __future__ import annotations

import functools
import os
import shutil
import subprocess
import sys
from pathlib import Path

__all__ = ["run_network_tool", "sumo_binary", "sumo_version"]


def sumo_binary(name: str) -> Path:
    """Path of a SUMO executable (``netgenerate``, ``sumo``...) from the ``eclipse-sumo`` package or the venv."""
    candidates: list[Path] = []
    try:
        import sumo  # the eclipse-sumo wheel

        candidates.append(Path(sumo.SUMO_HOME) / "bin" / name)
    except ImportError:
        pass
    if os.environ.get("SUMO_HOME"):
        candidates.append(Path(os.environ["SUMO_HOME"]) / "bin" / name)
    found = shutil.which(name, path=str(Path(sys.executable).parent))
    if found:
        candidates.append(Path(found))
    for path in candidates:
        if path.is_file() and os.access(path, os.X_OK):
            return path
    raise FileNotFoundError(
        f"SUMO executable {name!r} not found (install the 'eclipse-sumo' package); tried {candidates}"
    )


@functools.cache
def sumo_version() -> str:
    """The ``eclipse-sumo`` package's version (a SUMO from ``SUMO_HOME``: its netconvert's mtime), for cache keys."""
    try:
        from importlib.metadata import version

        return version("eclipse-sumo")
    except Exception:  # a SUMO from SUMO_HOME: key the cache on the binary instead
        return str(sumo_binary("netconvert").stat().st_mtime_ns)


def run_network_tool(command: list[str], out: Path, what: str) -> None:
    """Run a SUMO network tool whose ``command`` ends with its output option, into a temp file next to ``out``,
    then rename it onto ``out`` (atomic; the temp file is removed on failure)."""
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp.net.xml")
    cmd = [*command, str(tmp)]
    result = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if result.returncode != 0 or not tmp.is_file():
        tmp.unlink(missing_ok=True)
        raise RuntimeError(f"{what} failed ({' '.join(cmd)}):\n{result.stderr[-2000:]}")
    os.replace(tmp, out)
