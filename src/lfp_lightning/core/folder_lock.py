"""One writer per output folder: an OS file lock (``flock``) on ``<folder>/.lfp.lock``.

``lfp generate``, ``lfp evaluate``, ``lfp fit`` and the sweep drivers hold the lock of their output folder while
they write; a second command on the same folder is refused at once with a line naming the holder (its command
and PID). The kernel releases the lock when the holder dies, however it dies, so a killed run never leaves a
stale lock: the file stays, the lock does not. A folder that the lock itself created and that holds nothing
else when the block ends (a run refused before it wrote) is removed again, with the parents made for it.
"""

from __future__ import annotations

import fcntl
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

__all__ = ["LOCK_NAME", "FolderInUseError", "hold_folder"]

LOCK_NAME = ".lfp.lock"


class FolderInUseError(OSError):
    """Another live process holds the folder's lock."""


@contextmanager
def hold_folder(folder: str | os.PathLike[str], command: str) -> Iterator[Path]:
    """Create ``folder`` and hold its lock while the block runs; ``FolderInUseError`` if another process has it.

    ``command`` (e.g. ``"lfp generate"``) is written into the lock file with the PID so that the refusal can
    say who holds the folder. The lock is not re-entrant across processes; within one process, nest it only
    on different folders.
    """
    root = Path(folder)
    made = [parent for parent in (root, *root.parents) if not parent.exists()]  # deepest first
    root.mkdir(parents=True, exist_ok=True)
    path = root / LOCK_NAME
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 200, 0).decode("utf-8", "replace").strip() or "another process"
            raise FolderInUseError(
                f"{root} is in use by {holder}; wait for it to end or give another output folder"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{command} (PID {os.getpid()})\n".encode(), 0)
        try:
            yield root
        finally:
            os.ftruncate(fd, 0)
            if made and [p.name for p in root.iterdir()] == [LOCK_NAME]:
                path.unlink()  # still holding the lock: a newcomer can only lock a new file
                for parent in made:  # and the parents made for it, while they are empty
                    try:
                        parent.rmdir()
                    except OSError:
                        break
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)
