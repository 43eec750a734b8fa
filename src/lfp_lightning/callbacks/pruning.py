"""Optuna pruning glue for Lightning training runs (used by ``sweeps.loss_sweep``).

``StrictPruningCallback`` is ``optuna_integration.PyTorchLightningPruningCallback``
(reports the monitored validation value once per epoch to the trial and
raises ``optuna.TrialPruned`` when the study's pruner says so), made strict:
a monitor name that the module never logs is an error naming the values
that *are* logged, rather than a warning that silently turns pruning off.

``pruning_callback(trial, monitor)`` builds it, refusing multi-objective
studies (Optuna cannot prune those) with a clear message.
"""

from __future__ import annotations

from typing import Any

from lightning.pytorch import LightningModule, Trainer

__all__ = ["StrictPruningCallback", "pruning_callback"]

try:
    import optuna
    from optuna_integration import PyTorchLightningPruningCallback
except ImportError as error:  # pragma: no cover - the sweeps extra is not installed
    _IMPORT_ERROR: ImportError | None = error
    PyTorchLightningPruningCallback = object  # type: ignore[assignment,misc]
else:
    _IMPORT_ERROR = None


class StrictPruningCallback(PyTorchLightningPruningCallback):  # type: ignore[misc,valid-type]
    """``PyTorchLightningPruningCallback`` that fails loudly on a monitor that is never logged."""

    def on_validation_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        if not trainer.sanity_checking and self.monitor not in trainer.callback_metrics:
            logged = sorted(k for k in trainer.callback_metrics if k.startswith("val"))
            raise ValueError(
                f"pruning monitor {self.monitor!r} is not logged by {type(pl_module).__name__}; "
                f"validation values logged: {logged}"
            )
        super().on_validation_end(trainer, pl_module)


def pruning_callback(trial: Any, monitor: str) -> StrictPruningCallback:
    """The pruning callback for one single-objective Optuna ``trial`` watching ``monitor``."""
    if _IMPORT_ERROR is not None:
        raise ImportError(
            "pruning needs optuna and optuna-integration[pytorch_lightning]: pip install 'lfp-lightning[sweeps]'"
        ) from _IMPORT_ERROR
    if not isinstance(trial, optuna.trial.Trial):
        raise ValueError(f"pruning_callback: expected an optuna.trial.Trial, got {type(trial).__name__}")
    if len(trial.study.directions) > 1:
        raise ValueError(
            f"pruning_callback: study {trial.study.study_name!r} has {len(trial.study.directions)} objectives; "
            "Optuna prunes single-objective studies only"
        )
    return StrictPruningCallback(trial, monitor=monitor)
