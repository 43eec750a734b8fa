"""Which classes a checkpoint may make us import.

A Lightning checkpoint of ``LFPModule`` stores its components as
``class_path``/``init_args`` data; rebuilding the model imports each
``class_path``. A crafted checkpoint could name any installed module, so
before anything is imported every ``class_path`` in its hyper-parameters must
start with a trusted prefix: ``lfp_lightning.``, ``torch.nn.``,
``torchmetrics.`` or ``lightning.pytorch.``, plus whatever the user adds, as
an argument or in the environment variable ``LFP_TRUSTED_CLASSES``
(comma-separated prefixes, e.g. ``my_project.components.``).
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import torch

__all__ = ["TRUSTED_PREFIXES", "UntrustedCheckpointError", "check_checkpoint_classes", "check_class_paths"]

TRUSTED_PREFIXES = ("lfp_lightning.", "torch.nn.", "torchmetrics.", "lightning.pytorch.")
ENVIRONMENT = "LFP_TRUSTED_CLASSES"


class UntrustedCheckpointError(ValueError):
    """A checkpoint names a class outside the trusted prefixes."""


def _prefixes(extra: Iterable[str]) -> tuple[str, ...]:
    from_env = [p.strip() for p in os.environ.get(ENVIRONMENT, "").split(",") if p.strip()]
    return (*TRUSTED_PREFIXES, *extra, *from_env)


def _class_paths(value: Any, where: str) -> Iterable[tuple[str, Any]]:
    if isinstance(value, Mapping):
        for key, item in value.items():
            if key in ("class_path", "_class_path"):
                yield where or "hyper_parameters", item
            else:
                yield from _class_paths(item, f"{where}.{key}" if where else str(key))
    elif isinstance(value, (list, tuple)):
        for i, item in enumerate(value):
            yield from _class_paths(item, f"{where}[{i}]")


def check_class_paths(hparams: Any, source: str, trusted: Iterable[str] = ()) -> None:
    """Raise ``UntrustedCheckpointError`` when a ``class_path`` in ``hparams`` is not under a trusted prefix."""
    prefixes = _prefixes(trusted)
    for where, path in _class_paths(hparams, ""):
        if not isinstance(path, str) or not path.startswith(prefixes):
            raise UntrustedCheckpointError(
                f"{source}: {where} names the class {path!r}, outside the trusted prefixes {list(prefixes)}; "
                f"nothing was imported (trust it with {ENVIRONMENT}=<prefix>)"
            )


def check_checkpoint_classes(path: str | os.PathLike[str], trusted: Iterable[str] = ()) -> Mapping[str, Any]:
    """Read ``path`` as data (``weights_only=True``), check its hyper-parameters' class paths, return them."""
    try:
        checkpoint = torch.load(Path(path), map_location="cpu", weights_only=True)
    except Exception as err:
        first = (str(err).strip().splitlines() or [""])[0]
        raise ValueError(f"checkpoint {path}: not a readable checkpoint ({type(err).__name__}: {first})") from err
    if not isinstance(checkpoint, Mapping):
        raise ValueError(f"checkpoint {path}: expected a dictionary, got {type(checkpoint).__name__}")
    hparams = checkpoint.get("hyper_parameters", {})
    check_class_paths(hparams, f"checkpoint {path}", trusted)
    return hparams if isinstance(hparams, Mapping) else {}
