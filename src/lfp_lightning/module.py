"""``LFPModule``: the Lightning wrapper of ``LFPNet`` (loss, metrics, optimiser).

The network itself (``lfp_lightning.model.LFPNet``) knows nothing of
Lightning. This module adds the LFP loss, per-split metric collections
(cloned with the prefixes ``train_``, ``val_``, ``test_``; each metric's
``update(output: LFPOutput, batch: LFPBatch)``), AdamW with a linear warm-up
then cosine decay, and logs every loss term as ``{split}_loss`` (total) and
``{split}_loss_{term}``.

Hyper-parameters are stored as plain data (``class_path``/``init_args``
dictionaries of the injected components), so ``LFPModule.load_from_checkpoint``
rebuilds the exact model, and a checkpoint opens with
``torch.load(..., weights_only=True)``, whether the module was built by
LightningCLI or in a user's script.
"""

from __future__ import annotations

import copy
import dataclasses
import inspect
import math
import os
import warnings
from collections.abc import Iterable
from typing import Any

import torch
from lightning.pytorch import LightningModule
from torch import Tensor
from torchmetrics import MetricCollection

from lfp_lightning.loss import LFPLoss, LFPLossTerms
from lfp_lightning.metrics import default_metrics
from lfp_lightning.model.net import LFPNet
from lfp_lightning.model.recording import component_config
from lfp_lightning.structures import LFPBatch, LFPOutput, SensorBatch
from lfp_lightning.trusted import check_checkpoint_classes

__all__ = ["LFPModule", "NonFiniteLossError", "warmup_cosine"]

_INSTANTIATOR = "lightning.pytorch.cli.instantiate_module"


def warmup_cosine(step: int, warmup_steps: int, total_steps: int | None, min_lr_ratio: float) -> float:
    """Learning-rate factor: linear warm-up to 1 over ``warmup_steps``, then cosine to ``min_lr_ratio``."""
    if step < warmup_steps:
        return (step + 1) / warmup_steps
    if total_steps is None or total_steps <= warmup_steps:
        return 1.0
    progress = min(1.0, (step - warmup_steps) / (total_steps - warmup_steps))
    return min_lr_ratio + (1 - min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * progress))


class NonFiniteLossError(FloatingPointError):
    """A network output or a loss term became NaN or inf; training cannot go on from these weights."""


def _non_finite_fields(container: Any, prefix: str = "") -> list[str]:
    """Names of the tensor fields of an ``LFPOutput`` (nested dataclasses, ``aux``) holding NaN or inf."""
    bad = []
    if isinstance(container, dict):
        items = list(container.items())
    else:
        items = [(f.name, getattr(container, f.name)) for f in dataclasses.fields(container)]
    for name, value in items:
        if isinstance(value, Tensor):
            if value.is_floating_point() and not bool(torch.isfinite(value).all()):
                bad.append(prefix + name)
        elif dataclasses.is_dataclass(value) or isinstance(value, dict):
            bad.extend(_non_finite_fields(value, f"{prefix}{name}."))
    return bad


class LFPModule(LightningModule):
    """Train, evaluate and run an ``LFPNet``.

    Args:
        net: the network (e.g. ``lfp_lightning.variants.build("D", "tiny")``).
        loss: the training loss; ``LFPLoss()`` (paper weights) when None.
        lr: peak AdamW learning rate.
        weight_decay: AdamW weight decay.
        betas: AdamW betas.
        warmup_steps: optimiser steps of linear warm-up.
        max_steps: steps of the cosine schedule; None uses the trainer's
            ``estimated_stepping_batches``.
        min_lr_ratio: final learning rate as a share of ``lr``.
        metrics: metrics updated with ``(output, batch)``, cloned per split;
            ``lfp_lightning.metrics.default_metrics()`` when None (pass an empty
            ``MetricCollection({})`` for none).
        train_metrics_every_n_steps: update the training metrics on every
            n-th optimiser step only (they cost CPU time that training needs;
            0 never updates them). Validation and test update on every batch.
    """

    def __init__(
        self,
        net: LFPNet,
        loss: LFPLoss | None = None,
        lr: float = 2e-4,
        weight_decay: float = 0.01,
        betas: tuple[float, float] = (0.9, 0.999),
        warmup_steps: int = 100,
        max_steps: int | None = None,
        min_lr_ratio: float = 0.01,
        metrics: MetricCollection | None = None,
        train_metrics_every_n_steps: int = 1,
    ) -> None:
        super().__init__()
        if (
            not math.isfinite(lr)
            or lr <= 0
            or warmup_steps < 0
            or not 0 <= min_lr_ratio <= 1
            or train_metrics_every_n_steps < 0
        ):
            raise ValueError(
                f"LFPModule: need lr > 0, warmup_steps >= 0, min_lr_ratio in [0, 1] and "
                f"train_metrics_every_n_steps >= 0, got lr={lr}, warmup_steps={warmup_steps}, "
                f"min_lr_ratio={min_lr_ratio}, train_metrics_every_n_steps={train_metrics_every_n_steps}"
            )
        self.train_metrics_every_n_steps = train_metrics_every_n_steps
        self.net = net
        self.loss = loss if loss is not None else LFPLoss()
        self.lr, self.weight_decay, self.betas = lr, weight_decay, (float(betas[0]), float(betas[1]))
        self.warmup_steps, self.max_steps, self.min_lr_ratio = warmup_steps, max_steps, min_lr_ratio
        if metrics is None:
            metrics = default_metrics()
        self.train_metrics = metrics.clone(prefix="train_")
        self.val_metrics = metrics.clone(prefix="val_")
        self.test_metrics = metrics.clone(prefix="test_")
        self._save_plain_hyperparameters()

    def _save_plain_hyperparameters(self) -> None:
        """Store hparams as data; LightningCLI already gives its parsed config, a script gives objects."""
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*is an instance of `nn.Module`.*")
            frame = inspect.currentframe()
            self.save_hyperparameters(frame=frame.f_back if frame is not None else None)
        if "_instantiator" in self.hparams:
            return
        self.hparams["net"] = component_config(self.net)
        self.hparams["loss"] = component_config(self.loss)
        self.hparams["metrics"] = None  # a checkpoint gets default_metrics() back, not custom metric objects
        self.hparams["betas"] = list(self.betas)
        self.hparams["_instantiator"] = _INSTANTIATOR
        self._hparams_initial = copy.deepcopy(self._hparams)

    @classmethod
    def load_from_checkpoint(  # type: ignore[override]
        cls, checkpoint_path: Any, *args: Any, trusted_classes: Iterable[str] = (), **kwargs: Any
    ) -> LFPModule:
        """Lightning's loader, after checking that every ``class_path`` the checkpoint names is trusted
        (``lfp_lightning.trusted``; ``trusted_classes`` adds prefixes). Nothing else is imported."""
        if isinstance(checkpoint_path, (str, os.PathLike)):
            check_checkpoint_classes(checkpoint_path, trusted_classes)
        return super().load_from_checkpoint(checkpoint_path, *args, **kwargs)  # type: ignore[return-value]

    def forward(self, sensors: SensorBatch) -> LFPOutput:
        return self.net(sensors)

    def setup(self, stage: str) -> None:
        """Refuse a dataset whose BEV range differs from the network's (labels and priors would disagree)."""
        datamodule = getattr(self._trainer, "datamodule", None) if self._trainer is not None else None
        data_bev, net_bev = getattr(datamodule, "bev_range", None), getattr(self.net, "bev_range", None)
        if data_bev is None or net_bev is None:
            return
        data_range = (
            tuple(float(v) for v in (data_bev.x[0], data_bev.y[0], data_bev.z[0])),
            tuple(float(v) for v in (data_bev.x[1], data_bev.y[1], data_bev.z[1])),
        )
        if data_range != (tuple(net_bev[0]), tuple(net_bev[1])):
            raise ValueError(
                f"the dataset {getattr(datamodule, 'data_dir', '')} covers the BEV box min {data_range[0]} max "
                f"{data_range[1]} m, the network min {net_bev[0]} max {net_bev[1]} m; build the network with the "
                "dataset's range (bev_min/bev_max) or regenerate the data"
            )

    def _step(self, batch: LFPBatch, split: str, metrics: MetricCollection | None) -> tuple[LFPOutput, LFPLossTerms]:
        output = self.net(batch.sensors)
        bad = _non_finite_fields(output)
        if bad:
            raise NonFiniteLossError(
                f"{split} step {self.global_step}: the network output is NaN or inf in {bad} (diverged: lower the "
                f"learning rate, now {self.lr:g}, or check the input)"
            )
        terms = self.loss(output, batch)
        bad = [name for name, value in terms.as_dict().items() if not bool(torch.isfinite(value).all())]
        if bad:
            raise NonFiniteLossError(f"{split} step {self.global_step}: loss terms {bad} are NaN or inf")
        logs = {f"{split}_loss_{k}": v for k, v in terms.as_dict().items() if k != "total"}
        # synced: under DDP a process's loss alone is not its batch's loss (LFPLoss divides by the global counts)
        options: dict[str, Any] = {"batch_size": batch.batch_size, "on_epoch": True, "sync_dist": True}
        self.log(f"{split}_loss", terms.total, on_step=split == "train", prog_bar=True, **options)
        self.log_dict(logs, on_step=split == "train", **options)
        if metrics is not None:
            with torch.no_grad():
                metrics.update(output, batch)
        return output, terms

    def _log_epoch_metrics(self, metrics: MetricCollection | None) -> None:
        """Log ``metrics.compute()`` (already synced across processes by torchmetrics) and reset.

        ``sync_dist=True`` averages values that are equal on every process (a no-op up to rounding), and keeps
        Lightning from warning about every unsynced epoch-level value under DDP.
        """
        if metrics is None or not any(m.update_called for m in metrics.values()):
            return
        values = {name: torch.as_tensor(value, dtype=torch.float32) for name, value in metrics.compute().items()}
        self.log_dict(values, on_step=False, on_epoch=True, sync_dist=True)
        metrics.reset()

    def on_train_epoch_end(self) -> None:
        self._log_epoch_metrics(self.train_metrics)

    def on_validation_epoch_end(self) -> None:
        self._log_epoch_metrics(self.val_metrics)

    def on_test_epoch_end(self) -> None:
        self._log_epoch_metrics(self.test_metrics)

    def training_step(self, batch: LFPBatch, batch_idx: int) -> Tensor:
        every = self.train_metrics_every_n_steps
        metrics = self.train_metrics if every and self.global_step % every == 0 else None
        return self._step(batch, "train", metrics)[1].total

    def validation_step(self, batch: LFPBatch, batch_idx: int) -> None:
        self._step(batch, "val", self.val_metrics)

    def test_step(self, batch: LFPBatch, batch_idx: int) -> None:
        self._step(batch, "test", self.test_metrics)

    def predict_step(self, batch: LFPBatch, batch_idx: int, dataloader_idx: int = 0) -> LFPOutput:
        return self.net(batch.sensors)

    def _total_steps(self) -> int | None:
        if self.max_steps is not None:
            return self.max_steps
        trainer = self._trainer
        if trainer is None:
            return None
        total = trainer.estimated_stepping_batches
        return int(total) if math.isfinite(total) else None

    def configure_optimizers(self) -> Any:
        optimizer = torch.optim.AdamW(self.parameters(), lr=self.lr, weight_decay=self.weight_decay, betas=self.betas)
        total = self._total_steps()
        warmup, floor = self.warmup_steps, self.min_lr_ratio
        scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda step: warmup_cosine(step, warmup, total, floor))
        return {"optimizer": optimizer, "lr_scheduler": {"scheduler": scheduler, "interval": "step"}}
