"""Runs bad-input cases for ``test_bad_inputs.py``: started once, it imports torch, Lightning and the ``lfp`` CLI,
then forks one child per request, so that each case runs in a fresh process of its own without paying the imports.

Protocol: one JSON object per line on stdin ``{"argv": [...], "module": "sweeps.x" | null, "cwd": DIR,
"stderr": FILE, "timeout": SECONDS}``; one JSON line back on stdout ``{"rc": int | null, "seconds": float}`` (``rc``
null: killed with its process group at the timeout). The child's stderr goes to ``stderr``, its stdout to
/dev/null.
"""

from __future__ import annotations

import contextlib
import importlib
import json
import os
import signal
import sys
import time
import traceback


def _child(argv: list[str], module: str | None, cwd: str, stderr: str) -> int:
    os.setsid()
    os.chdir(cwd)
    out = os.open(os.devnull, os.O_WRONLY)
    err = os.open(stderr, os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
    os.dup2(out, 1)
    os.dup2(err, 2)
    sys.argv = [module or "lfp", *argv]
    try:
        if module:
            return int(importlib.import_module(module).main(argv) or 0)
        from lfp_lightning.cli import main

        return int(main(argv) or 0)
    except SystemExit as exit_:
        return exit_.code if isinstance(exit_.code, int) else (0 if exit_.code is None else 1)
    except BaseException:
        traceback.print_exc()
        return 1


def run(request: dict) -> dict:  # type: ignore[type-arg]
    start = time.perf_counter()
    pid = os.fork()
    if pid == 0:
        code = 1
        try:
            code = _child(request["argv"], request["module"], request["cwd"], request["stderr"])
        finally:
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(code)
    deadline = start + float(request["timeout"])
    rc: int | None = None
    while True:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            rc = os.waitstatus_to_exitcode(status)
            break
        if time.perf_counter() > deadline:
            os.killpg(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
            break
        time.sleep(0.02)
    with contextlib.suppress(ProcessLookupError, PermissionError):  # what the case started must not outlive it
        os.killpg(pid, signal.SIGKILL)
    return {"rc": rc, "seconds": time.perf_counter() - start}


def main() -> None:
    import lightning.pytorch  # noqa: F401
    import torch

    import lfp_lightning.cli
    import lfp_lightning.cli.lightning_cli  # noqa: F401

    torch.set_num_threads(1)
    print(json.dumps({"ready": True}), flush=True)
    for line in sys.stdin:
        print(json.dumps(run(json.loads(line))), flush=True)


if __name__ == "__main__":
    main()
