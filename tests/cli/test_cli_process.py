"""The ``lfp`` process: SimTown commands keep numpy's BLAS on one thread unless the user chose a count, and the
console script ends normally (exit handlers, the interpreter's teardown, threads waited for, the status kept)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from lfp_lightning import cli


@pytest.fixture()
def no_blas_setting(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "placeholder")  # recorded, so that the test's value is undone
    monkeypatch.delenv("OPENBLAS_NUM_THREADS")


@pytest.mark.usefixtures("no_blas_setting")
def test_simtown_commands_set_one_blas_thread_before_numpy_loads(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["generate", "--help"]) == 0
    assert os.environ["OPENBLAS_NUM_THREADS"] == cli.SIMTOWN_BLAS_THREADS == "1"
    assert "usage" in capsys.readouterr().out


@pytest.mark.usefixtures("no_blas_setting")
def test_other_commands_and_a_users_own_setting_are_left_alone(monkeypatch: pytest.MonkeyPatch) -> None:
    assert cli.main(["export", "--help"]) == 0
    assert "OPENBLAS_NUM_THREADS" not in os.environ
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "4")
    assert cli.main(["generate", "--help"]) == 0
    assert os.environ["OPENBLAS_NUM_THREADS"] == "4"


def _console(script: str, *args: str) -> subprocess.CompletedProcess[str]:
    """``script`` (which ends by calling ``console_main``) in a fresh interpreter with ``sys.argv[1:] = args``."""
    return subprocess.run([sys.executable, "-c", script, *args], capture_output=True, text=True, timeout=120)


_PRELUDE = (
    "import atexit, sys, threading, time\n"
    "from lfp_lightning.cli import console_main\n"
    "atexit.register(lambda: print('exit handler ran', flush=True))\n"
    "print('buffered, no newline', end='')\n"
    "class Teardown:\n"
    "    def __del__(self): print('teardown ran', flush=True)\n"
    "kept = Teardown()\n"
)


@pytest.mark.parametrize("args", [("generate", "--help"), ("generate", "--routes", "0", "--out", "x")])
def test_the_console_script_ends_normally(args: tuple[str, ...]) -> None:
    done = _console(_PRELUDE + "console_main()", *args)
    assert done.returncode == (0 if "--help" in args else 2), done.stderr
    assert done.stdout.startswith("buffered, no newline") and "exit handler ran" in done.stdout
    assert "teardown ran" in done.stdout  # no os._exit: the interpreter's own teardown ran
    assert "usage" in done.stdout or "--routes: must be a positive number" in done.stderr


def test_a_running_thread_is_waited_for() -> None:
    worker = "threading.Thread(target=lambda: (time.sleep(0.5), print('thread finished', flush=True))).start()\n"
    done = _console(_PRELUDE + worker + "console_main()", "generate", "--help")
    assert done.returncode == 0 and "exit handler ran" in done.stdout and "thread finished" in done.stdout


def test_a_reader_that_left_is_no_traceback() -> None:
    """``lfp --help | head -1``: stdout's reader is gone before the usage is written; the command ends with one
    status and no ``BrokenPipeError`` traceback."""
    read, write = os.pipe()
    os.close(read)  # the reader left
    try:
        done = subprocess.run(
            [sys.executable, "-c", "import sys; from lfp_lightning.cli import console_main; console_main()", "--help"],
            stdout=write, stderr=subprocess.PIPE, text=True, timeout=120,
        )  # fmt: skip
    finally:
        os.close(write)
    assert done.returncode == 1 and "Traceback" not in done.stderr, done.stderr
