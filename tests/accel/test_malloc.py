"""``accel.malloc.keep_freed_memory`` (opt-in, ``LFP_ACCEL=1``): freed memory is reused without page faults (glibc),
measured in a child process; the console script and closed-loop workers set it only with the opt-in kernels."""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import textwrap

import pytest

from lfp_lightning import accel, cli
from lfp_lightning.accel import malloc as malloc_tuning

glibc_only = pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="mallopt tuning applies to glibc only")

_CHILD = textwrap.dedent(
    """
    import ctypes, json, resource
    from lfp_lightning.accel.malloc import allocator_setting, freed_memory_kept, keep_freed_memory

    kept_before = freed_memory_kept()
    kept = keep_freed_memory()
    libc = ctypes.CDLL(None)
    libc.malloc.restype = ctypes.c_void_p
    libc.malloc.argtypes = [ctypes.c_size_t]
    libc.free.argtypes = [ctypes.c_void_p]
    size = 64 << 20
    faults = []
    for _ in range(3):  # allocate, write every page, free
        before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        block = libc.malloc(size)
        ctypes.memset(block, 1, size)
        faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
        libc.free(block)
    print(json.dumps({"before": kept_before, "kept": kept, "after": freed_memory_kept(), "faults": faults,
                      "setting": allocator_setting()}))
    """
)


def _child(opt_out: bool) -> dict[str, object]:
    env = dict(os.environ)
    env.pop(malloc_tuning.OPT_OUT_ENV, None)
    if opt_out:
        env[malloc_tuning.OPT_OUT_ENV] = "0"
    done = subprocess.run([sys.executable, "-c", _CHILD], env=env, capture_output=True, text=True, check=True)
    return dict(json.loads(done.stdout.strip().splitlines()[-1]))


@glibc_only
def test_freed_memory_is_reused_without_page_faults() -> None:
    pages = (64 << 20) // os.sysconf("SC_PAGE_SIZE")
    kept, default = _child(opt_out=False), _child(opt_out=True)
    assert kept["before"] is False and kept["kept"] is True and kept["after"] is True
    assert "freed memory kept" in str(kept["setting"])
    assert default["kept"] is False and default["after"] is False and str(default["setting"]).endswith("defaults")
    kept_faults, default_faults = kept["faults"], default["faults"]
    assert isinstance(kept_faults, list) and isinstance(default_faults, list)
    # the first pass faults its pages in either way; later passes reuse them only when freed memory is kept
    assert kept_faults[0] > pages // 2 and default_faults[0] > pages // 2
    assert max(kept_faults[1:]) < pages // 20
    assert min(default_faults[1:]) > pages // 2


@pytest.mark.parametrize("accel_on", [True, False])
def test_console_script_sets_it_only_with_the_opt_in_kernels(
    accel_on: bool, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    calls: list[str] = []

    def recorded() -> bool:
        calls.append("kept")
        return True

    monkeypatch.setenv(accel.ENV, "1" if accel_on else "0")  # restored after the test, as is _enabled
    monkeypatch.setattr(accel, "_enabled", accel_on)
    monkeypatch.setattr(malloc_tuning, "keep_freed_memory", recorded)
    monkeypatch.setattr(sys, "argv", ["lfp", "--help"])
    with pytest.raises(SystemExit) as exit_info:
        cli.console_main()
    assert exit_info.value.code == 0 and calls == (["kept"] if accel_on else [])
    assert "usage: lfp" in capsys.readouterr().out


def test_other_c_libraries_are_left_alone(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(malloc_tuning.platform, "libc_ver", lambda: ("", ""))
    monkeypatch.delenv(malloc_tuning.OPT_OUT_ENV, raising=False)
    assert malloc_tuning.keep_freed_memory() is False


@pytest.mark.parametrize("parent_kept", [True, False])
def test_closed_loop_workers_follow_their_parent(parent_kept: bool, monkeypatch: pytest.MonkeyPatch) -> None:
    """A spawned closed-loop worker runs the opt-in kernels (and keeps freed memory) exactly when its parent did."""
    import torch

    from lfp_lightning.closed_loop.runner import evaluation
    from lfp_lightning.core import worker_lifetime

    calls: list[str] = []

    def recorded() -> bool:
        calls.append("kept")
        return True

    monkeypatch.setattr(malloc_tuning, "keep_freed_memory", recorded)
    monkeypatch.setenv(accel.ENV, "0")
    monkeypatch.setattr(accel, "_enabled", False)
    monkeypatch.setattr(worker_lifetime, "exit_with_parent", lambda: None)
    monkeypatch.setattr(evaluation, "_PROGRESS", None)
    threads = torch.get_num_threads()
    try:
        evaluation._init_worker("queue", threads, parent_kept)
    finally:
        torch.set_num_threads(threads)
    assert calls == (["kept"] if parent_kept else []) and accel.enabled() is parent_kept
