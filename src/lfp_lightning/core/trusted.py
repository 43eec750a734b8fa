"""Which classes a checkpoint may make us import.

A Lightning checkpoint of ``LFPModule`` stores its components as
``class_path``/``init_args`` data; rebuilding the model imports each
``class_path``. A crafted checkpoint could name any installed module, so
before anything is imported every ``class_path`` in its hyper-parameters must
start with a trusted prefix: ``lfp_lightning.``, ``torch.nn.``,
``torchmetrics.`` or ``lightning.pytorch.``, plus whatever the user adds, as
an argument or in the environment variable ``LFP_TRUSTED_CLASSES``
(comma-separated prefixes, e.g. ``my_project.components.``).

A checkpoint written before a module moved names the class at its old home: ``MOVED_CLASS_PATHS`` is the one
map from a moved module to where it lives now (the folder layout of issue 32: ``lfp_lightning.loss`` became
``lfp_lightning.training.loss``), and ``upgrade_class_paths`` rewrites a checkpoint's hyper-parameters with it.
Every loader applies it to what it read before anything is instantiated: ``check_checkpoint_classes`` returns the
rewritten hyper-parameters to ``LFPModule.load_from_checkpoint`` (and so ``agents.lfp_agent.load_net``) and to
``lfp fit|validate|test|predict --ckpt_path``; ``lfp export`` writes them rewritten.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import torch

__all__ = [
    "MOVED_CLASS_PATHS",
    "TRUSTED_PREFIXES",
    "UntrustedCheckpointError",
    "check_checkpoint_classes",
    "check_class_paths",
    "upgrade_class_path",
    "upgrade_class_paths",
]

TRUSTED_PREFIXES = ("lfp_lightning.", "torch.nn.", "torchmetrics.", "lightning.pytorch.")
ENVIRONMENT = "LFP_TRUSTED_CLASSES"
_CLASS_PATH_KEYS = ("class_path", "_class_path")

# The module a checkpoint's ``class_path`` names -> the module that holds the class now (every module that moved;
# a class path ``<old module>.<Class>`` becomes ``<new module>.<Class>``). Old names live only here.
MOVED_CLASS_PATHS: dict[str, str] = {
    # training/
    "lfp_lightning.module": "lfp_lightning.training.module",
    "lfp_lightning.loss": "lfp_lightning.training.loss",
    "lfp_lightning.loss_weights": "lfp_lightning.training.loss_weights",
    "lfp_lightning.matching": "lfp_lightning.training.matching",
    "lfp_lightning.baseline": "lfp_lightning.training.baseline",
    # core/
    "lfp_lightning.structures": "lfp_lightning.core.structures",
    "lfp_lightning.label_classes": "lfp_lightning.core.label_classes",
    "lfp_lightning.lanes": "lfp_lightning.core.lanes",
    "lfp_lightning.ego": "lfp_lightning.core.ego",
    "lfp_lightning.infractions": "lfp_lightning.core.infractions",
    "lfp_lightning.atomic": "lfp_lightning.core.atomic",
    "lfp_lightning.checkpoint_io": "lfp_lightning.core.checkpoint_io",
    "lfp_lightning.folder_lock": "lfp_lightning.core.folder_lock",
    "lfp_lightning.trusted": "lfp_lightning.core.trusted",
    "lfp_lightning.planning.polyline": "lfp_lightning.core.polyline",
    "lfp_lightning.worker_lifetime": "lfp_lightning.core.worker_lifetime",
    "lfp_lightning.progress": "lfp_lightning.core.progress",
    "lfp_lightning.extras": "lfp_lightning.core.extras",
    # cli/
    "lfp_lightning.lightning_cli": "lfp_lightning.cli.lightning_cli",
    "lfp_lightning.quickstart": "lfp_lightning.cli.quickstart",
    "lfp_lightning.export": "lfp_lightning.cli.export",
    # closed_loop/, one subpackage per job
    "lfp_lightning.closed_loop.route_types": "lfp_lightning.closed_loop.routes.route_types",
    "lfp_lightning.closed_loop.lane_path": "lfp_lightning.closed_loop.routes.lane_path",
    "lfp_lightning.closed_loop.suites": "lfp_lightning.closed_loop.routes.suites",
    "lfp_lightning.closed_loop.route_xml": "lfp_lightning.closed_loop.routes.route_xml",
    "lfp_lightning.closed_loop.waypoint_places": "lfp_lightning.closed_loop.routes.waypoint_places",
    "lfp_lightning.closed_loop.scoring": "lfp_lightning.closed_loop.scoring.scoring",
    "lfp_lightning.closed_loop.score_types": "lfp_lightning.closed_loop.scoring.score_types",
    "lfp_lightning.closed_loop.criteria": "lfp_lightning.closed_loop.scoring.criteria",
    "lfp_lightning.closed_loop.results": "lfp_lightning.closed_loop.scoring.results",
    "lfp_lightning.closed_loop.table": "lfp_lightning.closed_loop.scoring.table",
    "lfp_lightning.closed_loop.runner": "lfp_lightning.closed_loop.runner.runner",
    "lfp_lightning.closed_loop.evaluation": "lfp_lightning.closed_loop.runner.evaluation",
    "lfp_lightning.closed_loop.report": "lfp_lightning.closed_loop.runner.report",
    "lfp_lightning.closed_loop.ego_motion": "lfp_lightning.closed_loop.runner.ego_motion",
    "lfp_lightning.closed_loop.world_view": "lfp_lightning.closed_loop.runner.world_view",
    "lfp_lightning.closed_loop.world_checks": "lfp_lightning.closed_loop.runner.world_checks",
    "lfp_lightning.closed_loop.sumo_upkeep": "lfp_lightning.closed_loop.runner.sumo_upkeep",
    "lfp_lightning.closed_loop.expert": "lfp_lightning.closed_loop.runner.expert",
    "lfp_lightning.closed_loop.recorder": "lfp_lightning.closed_loop.recording.recorder",
    "lfp_lightning.closed_loop.bev": "lfp_lightning.closed_loop.recording.bev",
    "lfp_lightning.closed_loop.carla_frame": "lfp_lightning.closed_loop.carla.carla_frame",
    "lfp_lightning.closed_loop.carla_sensors": "lfp_lightning.closed_loop.carla.carla_sensors",
}


class UntrustedCheckpointError(ValueError):
    """A checkpoint names a class outside the trusted prefixes."""


def _prefixes(extra: Iterable[str]) -> tuple[str, ...]:
    from_env = [p.strip() for p in os.environ.get(ENVIRONMENT, "").split(",") if p.strip()]
    return (*TRUSTED_PREFIXES, *extra, *from_env)


def _class_paths(value: Any, where: str) -> Iterable[tuple[str, Any]]:
    if isinstance(value, Mapping):
        for key, item in value.items():
            if key in _CLASS_PATH_KEYS:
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


def upgrade_class_path(path: str) -> str:
    """``path`` (``module.Class``) at the class's home now: its module rewritten by ``MOVED_CLASS_PATHS``
    (the module exactly, not a prefix: ``lfp_lightning.closed_loop.runner.runner.X`` is already new)."""
    module, dot, name = path.rpartition(".")
    return f"{MOVED_CLASS_PATHS[module]}{dot}{name}" if module in MOVED_CLASS_PATHS else path


def upgrade_class_paths(hparams: Any) -> Any:
    """A copy of ``hparams`` with every ``class_path`` / ``_class_path`` string rewritten by ``upgrade_class_path``
    (containers copied, other values shared; ``hparams`` is unchanged)."""
    if isinstance(hparams, Mapping):
        return {
            key: upgrade_class_path(item)
            if key in _CLASS_PATH_KEYS and isinstance(item, str)
            else upgrade_class_paths(item)
            for key, item in hparams.items()
        }
    if isinstance(hparams, list):
        return [upgrade_class_paths(item) for item in hparams]
    if isinstance(hparams, tuple):
        return tuple(upgrade_class_paths(item) for item in hparams)
    return hparams


def check_checkpoint_classes(path: str | os.PathLike[str], trusted: Iterable[str] = ()) -> Mapping[str, Any]:
    """Read ``path`` as data (``weights_only=True``), check its hyper-parameters' class paths and return them with
    moved class paths rewritten (``upgrade_class_paths``)."""
    try:
        checkpoint = torch.load(Path(path), map_location="cpu", weights_only=True)
    except Exception as err:
        first = (str(err).strip().splitlines() or [""])[0]
        raise ValueError(f"checkpoint {path}: not a readable checkpoint ({type(err).__name__}: {first})") from err
    if not isinstance(checkpoint, Mapping):
        raise ValueError(f"checkpoint {path}: expected a dictionary, got {type(checkpoint).__name__}")
    hparams = checkpoint.get("hyper_parameters", {})
    check_class_paths(hparams, f"checkpoint {path}", trusted)
    return upgrade_class_paths(hparams) if isinstance(hparams, Mapping) else {}
