"""The Optuna pruning glue: reports the monitored value, prunes, and refuses bad monitors and studies."""

from __future__ import annotations

from pathlib import Path

import optuna
import pytest
import torch
from lightning.pytorch import LightningModule, Trainer

from lfp_lightning.callbacks.pruning import StrictPruningCallback, pruning_callback

optuna.logging.set_verbosity(optuna.logging.WARNING)


class _Constant(LightningModule):
    """Logs ``val_score`` = 0.25 every validation epoch."""

    def __init__(self) -> None:
        super().__init__()
        self.weight = torch.nn.Parameter(torch.zeros(1))

    def training_step(self, batch: torch.Tensor, batch_idx: int) -> torch.Tensor:
        return (batch * self.weight).sum()

    def validation_step(self, batch: torch.Tensor, batch_idx: int) -> None:
        self.log("val_score", 0.25, on_epoch=True, batch_size=1)

    def configure_optimizers(self) -> torch.optim.Optimizer:
        return torch.optim.SGD(self.parameters(), lr=0.1)


def _fit(callback: StrictPruningCallback, tmp_path: Path, epochs: int = 3) -> None:
    loader = torch.utils.data.DataLoader(torch.ones(2, 1), batch_size=1)
    trainer = Trainer(max_epochs=epochs, accelerator="cpu", logger=False, callbacks=[callback],
                      enable_checkpointing=False, enable_progress_bar=False, enable_model_summary=False,
                      default_root_dir=tmp_path)  # fmt: skip
    trainer.fit(_Constant(), loader, loader)


def test_reports_each_epoch_and_completes(tmp_path: Path) -> None:
    study = optuna.create_study(direction="maximize", pruner=optuna.pruners.NopPruner())
    trial = study.ask()
    _fit(pruning_callback(trial, "val_score"), tmp_path)
    assert study.trials[0].intermediate_values == {0: 0.25, 1: 0.25, 2: 0.25}


def test_prunes_when_the_pruner_says_so(tmp_path: Path) -> None:
    study = optuna.create_study(direction="maximize", pruner=optuna.pruners.ThresholdPruner(lower=0.5))

    def objective(trial: optuna.trial.Trial) -> float:
        _fit(pruning_callback(trial, "val_score"), tmp_path)
        return 0.25

    study.optimize(objective, n_trials=1)
    assert study.trials[0].state == optuna.trial.TrialState.PRUNED
    assert list(study.trials[0].intermediate_values) == [0]  # stopped after the first epoch


def test_unknown_monitor_names_the_logged_values(tmp_path: Path) -> None:
    trial = optuna.create_study(direction="maximize").ask()
    with pytest.raises(ValueError, match=r"'val_DS'.*val_score"):
        _fit(pruning_callback(trial, "val_DS"), tmp_path)


def test_refuses_multi_objective_studies() -> None:
    trial = optuna.create_study(directions=["maximize", "minimize"]).ask()
    with pytest.raises(ValueError, match="single-objective"):
        pruning_callback(trial, "val_score")
