"""Lightning checkpoint files written atomically in their own folder and read with errors that name the file.

Lightning's ``TorchCheckpointIO`` saves through an fsspec transaction that stages the file in the system temp
folder and moves it: across filesystems that move fails (``EXDEV``) and can leave a partial file under the
final name. ``AtomicCheckpointIO`` writes local checkpoints with ``lfp_lightning.core.atomic.atomic_write`` (temp file
beside the target, fsync, rename), so the final name only ever holds a whole checkpoint, and a failure says its
real cause (``no space left on device: PATH``). Remote URLs (``s3://`` and the like) keep Lightning's path.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

import torch
from lightning.fabric.utilities.types import _PATH
from lightning.pytorch.plugins.io import TorchCheckpointIO

from lfp_lightning.core.atomic import atomic_write

__all__ = ["AtomicCheckpointIO"]


def _is_local(path: _PATH) -> bool:
    return "://" not in str(path) or str(path).startswith("file://")


def _local_path(path: _PATH) -> str:
    text = str(path)
    return text[len("file://") :] if text.startswith("file://") else text


class AtomicCheckpointIO(TorchCheckpointIO):
    """``TorchCheckpointIO`` with atomic local saves and one-line load errors naming the file."""

    def save_checkpoint(self, checkpoint: dict[str, Any], path: _PATH, storage_options: Any | None = None) -> None:
        """Write ``checkpoint`` to ``path`` (temp file in the same folder, fsync, rename)."""
        if not _is_local(path):
            super().save_checkpoint(checkpoint, path, storage_options)
            return
        if storage_options is not None:
            raise TypeError(f"{type(self).__name__}.save_checkpoint takes no storage_options for a local path")
        atomic_write(_local_path(path), lambda handle: torch.save(checkpoint, handle))

    def load_checkpoint(
        self,
        path: _PATH,
        map_location: Callable[..., Any] | None = lambda storage, loc: storage,
        weights_only: bool | None = None,
    ) -> dict[str, Any]:
        """Read ``path``; a missing, truncated or unreadable file is an error whose message names it."""
        if _is_local(path) and not os.path.isfile(_local_path(path)):
            raise FileNotFoundError(f"checkpoint {path}: not found")
        try:
            return super().load_checkpoint(path, map_location=map_location, weights_only=weights_only)
        except (FileNotFoundError, PermissionError):
            raise
        except Exception as err:  # torch.load's errors on a truncated zip or a text file are RuntimeError, EOFError..
            first = (str(err).strip().splitlines() or [""])[0]
            raise ValueError(
                f"checkpoint {path}: not a readable checkpoint, truncated or corrupt ({type(err).__name__}: {first})"
            ) from err
