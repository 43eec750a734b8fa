"""Atomic file writes: a temp file in the target's folder, fsync, then ``os.replace``.

Readers never see a half-written file; an interrupted write leaves the old
file (or none) and no temp file behind. Files are made world-readable
(``0o644``) like ordinary ``open(..., "w")`` output. A full disk or quota is
an ``OSError`` saying so and naming the target (``no space left on device:
PATH``), whatever the writing library made of the short write.
"""

from __future__ import annotations

import errno
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO

__all__ = ["atomic_write", "atomic_write_text", "disk_full_error"]

_NO_SPACE = {errno.ENOSPC: "no space left on device", errno.EDQUOT: "disk quota exceeded"}


def _no_space_cause(err: BaseException) -> int | None:
    """The errno of a full disk or quota in ``err``'s cause chain (a library may wrap it), else ``None``."""
    seen: set[int] = set()
    current: BaseException | None = err
    while current is not None and id(current) not in seen:
        seen.add(id(current))
        if isinstance(current, OSError) and current.errno in _NO_SPACE:
            return current.errno
        current = current.__cause__ or current.__context__
    return None


def _is_full(folder: Path) -> bool:
    """Whether the filesystem of ``folder`` has no block left for an ordinary user."""
    try:
        stats = os.statvfs(folder)
    except OSError:
        return False
    return stats.f_bavail == 0


def disk_full_error(err: BaseException, target: str | os.PathLike[str]) -> OSError | None:
    """``OSError(ENOSPC, "no space left on device: TARGET")`` (or the quota's) when ``err``, raised while writing
    ``target``, comes from a full disk, else ``None``. numpy and others report a short write without the errno:
    for those the target's filesystem is asked whether it is full."""
    code = _no_space_cause(err)
    if code is None and isinstance(err, (OSError, RuntimeError)) and _is_full(Path(target).parent):
        code = errno.ENOSPC
    return None if code is None else OSError(code, f"{_NO_SPACE[code]}: {target}")


def atomic_write(path: str | os.PathLike[str], write: Callable[[IO[bytes]], object]) -> None:
    """Write ``path`` through ``write(binary_file)`` into a temp file in the same folder, then rename."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        os.fchmod(fd, 0o644)  # mkstemp makes 0600
        with os.fdopen(fd, "wb") as handle:
            write(handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, target)
    except BaseException as err:
        full = disk_full_error(err, target)  # before the temp file goes and frees its blocks
        Path(tmp).unlink(missing_ok=True)
        if full is not None:
            raise full from err
        raise


def atomic_write_text(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    atomic_write(path, lambda handle: handle.write(text.encode("utf-8")))
