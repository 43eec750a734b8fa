"""Optional parts of lfp-lightning (pip extras) and the one line a command gives when one is missing.

``pip install lfp-lightning`` is the Lightning plugin: model, module, data, loss, metrics, callbacks and
``lfp fit|validate|test|predict|baseline|export|bench``. The ``simtown`` extra adds the driving world that
``lfp generate|show|evaluate|quickstart`` need: SUMO (``sumolib``, ``libsumo`` or ``traci``, the ``sumo``
binaries), Panda3D cameras, embree LiDAR ray casting (``embreex``) and PyAV videos (``av``).
"""

from __future__ import annotations

import importlib.util
from collections.abc import Iterable

__all__ = ["EXTRA_OF", "SIMTOWN_REQUIRES", "MissingExtraError", "extra_of", "install_hint", "missing_extra", "require"]

# top-level module -> the extra that installs it
EXTRA_OF: dict[str, str] = {
    **dict.fromkeys(
        ("sumo", "sumolib", "libsumo", "traci", "panda3d", "direct", "embreex", "av", "threadpoolctl"), "simtown"
    ),
    **dict.fromkeys(("optuna", "optuna_integration", "wandb", "psycopg2"), "sweeps"),
}
# what the SimTown commands need, checked before they start; a tuple is "any one of"
SIMTOWN_REQUIRES: tuple[str | tuple[str, ...], ...] = (
    "sumolib",
    ("libsumo", "traci"),
    "panda3d",
    "embreex",
    "av",
    "threadpoolctl",
)


class MissingExtraError(ImportError):
    """A module of an optional extra is not installed; the message names the ``pip install`` line."""


def install_hint(extra: str) -> str:
    """The command that installs ``extra``."""
    return f"pip install 'lfp-lightning[{extra}]'"


def missing_extra(extra: str, err: ImportError) -> MissingExtraError:
    """``err`` (a failed import of one of ``extra``'s modules) as a ``MissingExtraError`` naming the install line."""
    return MissingExtraError(f"needs the {extra} extra ({err}): {install_hint(extra)}", name=err.name)


def extra_of(err: ImportError) -> str | None:
    """The extra whose module ``err`` could not import, or ``None`` when it is not an optional module."""
    top = (err.name or "").partition(".")[0]
    return EXTRA_OF.get(top)


def _importable(name: str) -> bool:
    try:
        return importlib.util.find_spec(name) is not None
    except (ImportError, ValueError):  # a broken install or a finder that refuses the name
        return False


def require(extra: str, modules: Iterable[str | tuple[str, ...]]) -> None:
    """Raise ``MissingExtraError`` naming ``extra`` unless every module (or one of each tuple) is importable.

    Only looks the modules up (``find_spec``): nothing is imported, so the check is fast.
    """
    for entry in modules:
        names = (entry,) if isinstance(entry, str) else entry
        if not any(_importable(name) for name in names):
            shown = " or ".join(repr(n) for n in names)
            raise MissingExtraError(
                f"needs the {extra} extra (no module named {shown}): {install_hint(extra)}", name=names[0]
            )
