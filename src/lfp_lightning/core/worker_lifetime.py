"""Worker processes that end with their parent.

``multiprocessing`` workers outlive a parent killed with SIGKILL (nothing
runs in the parent to stop them): a killed ``lfp generate`` left its workers
writing routes until they hit a broken pipe. ``exit_with_parent()``, called
in a worker's initializer, starts a daemon thread that ends the worker
(``os._exit``) within ``poll_s`` seconds once its parent is gone: the parent's
pid no longer matches (the worker was re-parented) or the pid no longer exists.
"""

from __future__ import annotations

import multiprocessing
import os
import threading

__all__ = ["exit_with_parent"]


def _parent_alive(parent: int) -> bool:
    if os.getppid() != parent:
        return False
    try:
        os.kill(parent, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def exit_with_parent(poll_s: float = 0.5) -> threading.Thread:
    """Start the watchdog thread of this (worker) process; returns it (a daemon).

    The parent is the process that started this one (``multiprocessing.parent_process()``), not the current
    ``getppid()``: a parent killed while the worker was still importing has already re-parented it.
    """
    known = multiprocessing.parent_process()
    parent = known.pid if known is not None and known.pid is not None else os.getppid()

    def watch() -> None:
        stop = threading.Event()
        while _parent_alive(parent):
            stop.wait(poll_s)
        os._exit(1)

    thread = threading.Thread(target=watch, name="exit-with-parent", daemon=True)
    thread.start()
    return thread
