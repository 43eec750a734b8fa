"""Loggers of sweep runs: CSV always, Weights & Biases offline by default.

``run_loggers(save_dir, group, name, config)`` returns a ``CSVLogger``
(``<save_dir>/csv/<name>/``) and, unless ``use_wandb=False``, a
``WandbLogger`` grouped by ``group`` (the study or ablation), named ``name``
(variant/trial) and carrying ``config``. The wandb mode is ``WANDB_MODE`` when
set, else ``"offline"``: runs are written under ``<save_dir>/wandb/`` with no
network and no API key (``wandb sync`` uploads them later). Call
``finish_wandb()`` after every run so the next trial opens a new wandb run.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from lightning.pytorch.loggers import CSVLogger, Logger

__all__ = ["WANDB_PROJECT", "finish_wandb", "run_loggers", "wandb_mode"]

WANDB_PROJECT = "lfp-lightning"


def wandb_mode() -> str:
    """``WANDB_MODE`` if the user set it (``online``, ``offline``, ``disabled``), else ``offline``."""
    return os.environ.get("WANDB_MODE") or "offline"


def run_loggers(
    save_dir: str | os.PathLike[str],
    group: str,
    name: str,
    config: Mapping[str, Any],
    use_wandb: bool = True,
    project: str | None = None,
) -> list[Logger]:
    """CSV logger plus (by default) an offline wandb logger for one run."""
    save_dir = Path(save_dir)
    loggers: list[Logger] = [CSVLogger(save_dir / "csv", name=name, version="")]
    if use_wandb:
        try:
            from lightning.pytorch.loggers import WandbLogger
        except ImportError as error:  # pragma: no cover - lightning always has it
            raise ImportError("wandb logging needs `pip install wandb` (the sweeps extra)") from error
        (save_dir / "wandb").mkdir(parents=True, exist_ok=True)
        loggers.append(
            WandbLogger(
                project=project or os.environ.get("WANDB_PROJECT") or WANDB_PROJECT,
                group=group,
                name=name,
                job_type=group.split("/")[0],
                config=dict(config),
                save_dir=str(save_dir),
                mode=wandb_mode(),
                reinit="finish_previous",
            )
        )
    return loggers


def finish_wandb() -> None:
    """Close the current wandb run, if any (safe to call when wandb is not installed or not used)."""
    try:
        import wandb
    except ImportError:
        return
    if wandb.run is not None:
        wandb.finish()
