"""``LFPModule``: the Lightning wrapper of ``LFPNet`` (loss, metrics, optimiser).

The network itself (``lfp_lightning.model.LFPNet``) knows nothing of
Lightning. This module adds the LFP loss, per-split metric collections
(cloned with the prefixes ``train_``, ``val_``, ``test_``; each metric's
``update(output: LFPOutput, batch: LFPBatch)``), AdamW with a linear warm-up
then cosine decay, and logs every loss term as ``{split}_loss`` (total) and
``{split}_loss_{term}``.

Each step matches the network's lanes to the labels once and passes the
pairing explicitly to the loss and to the metrics (docs/model.md,
"Matching"). ``validation_step`` and ``test_step`` return a ``StepOutput``
(output, batch, pairing), which callbacks receive as ``outputs`` in
``on_validation_batch_end``/``on_test_batch_end``.

Hyper-parameters are stored as plain data (``class_path``/``init_args``
dictionaries of the injected components), so ``LFPModule.load_from_checkpoint``
rebuilds the exact model, and a checkpoint opens with
``torch.load(..., weights_only=True)``, whether the module was built by
LightningCLI (its parsed config) or in a user's script (the arguments each
component recorded, ``lfp_lightning.model.RecordsInitArgs``). A component
that recorded none (e.g. a plain ``nn.Module`` of the user's) cannot be
rebuilt from data: the module warns, stores ``net``/``loss`` as None and names
it under ``not_recorded``, the checkpoint keeps its weights, and loading needs
the object back: ``LFPModule.load_from_checkpoint(path, net=<the same
network>)``.
"""

from __future__ import annotations

import copy
import dataclasses
import inspect
import math
import os
import warnings
from collections.abc import Iterable, Mapping
from typing import Any

import torch
from lightning.pytorch import LightningModule
from lightning.pytorch.utilities import rank_zero_warn
from torch import Tensor
from torchmetrics import MetricCollection

from lfp_lightning.core.structures import LaneMatch, LFPBatch, LFPOutput, SensorBatch, StepOutput
from lfp_lightning.core.trusted import check_checkpoint_classes
from lfp_lightning.metrics import default_metrics
from lfp_lightning.model.net import LFPNet
from lfp_lightning.model.recording import ConfigNotRecordedError, component_config
from lfp_lightning.training.loss import LFPLoss, LFPLossTerms
from lfp_lightning.training.matching import HungarianMatcher, match_output

__all__ = ["LFPModule", "NonFiniteLossError", "StepOutput", "warmup_cosine"]

_INSTANTIATOR = "lightning.pytorch.cli.instantiate_module"
_NOT_RECORDED = "not_recorded"  # hparams key: components stored as None, to be passed back on loading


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


def _recorded_config(name: str, component: Any) -> Any:
    """``component_config(component)``, or None (with a warning) for a component that recorded no arguments."""
    try:
        return component_config(component, name)
    except ConfigNotRecordedError as err:
        rank_zero_warn(
            f"LFPModule: {err}. Checkpoints will hold the {name}'s weights but not its configuration; load them "
            f"with LFPModule.load_from_checkpoint(path, {name}=<the same {name}>)"
        )
        return None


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
        configs = {"net": _recorded_config("net", self.net), "loss": _recorded_config("loss", self.loss)}
        self.hparams.update(configs)
        not_recorded = [name for name, config in configs.items() if config is None]
        if not_recorded:
            self.hparams[_NOT_RECORDED] = not_recorded
        self.hparams["metrics"] = None  # a checkpoint gets default_metrics() back, not custom metric objects
        self.hparams["betas"] = list(self.betas)
        self.hparams["_instantiator"] = _INSTANTIATOR
        self._hparams_initial = copy.deepcopy(self._hparams)

    @classmethod
    def load_from_checkpoint(  # type: ignore[override]
        cls, checkpoint_path: Any, *args: Any, trusted_classes: Iterable[str] = (), **kwargs: Any
    ) -> LFPModule:
        """Lightning's loader, after checking that every ``class_path`` the checkpoint names is trusted
        (``lfp_lightning.core.trusted``; ``trusted_classes`` adds prefixes). Nothing else is imported.

        A class path at a module's old home (a checkpoint written before the module moved) is built from where the
        class is now: the hyper-parameters that ``core.trusted.MOVED_CLASS_PATHS`` rewrites are passed to
        Lightning's loader in place of the stored ones (a keyword given here wins).

        A checkpoint whose ``net`` or ``loss`` could not be recorded as configuration needs it passed back as a
        keyword (``net=...``); without it a ``ValueError`` says so.
        """
        if isinstance(checkpoint_path, (str, os.PathLike)):
            hparams = check_checkpoint_classes(checkpoint_path, trusted_classes)  # moved class paths rewritten
            missing = [name for name in hparams.get(_NOT_RECORDED, ()) if kwargs.get(name) is None]
            if missing:
                raise ValueError(
                    f"checkpoint {checkpoint_path}: it stores the weights of its {' and '.join(missing)} but not "
                    "their configuration (a component recorded no constructor arguments); pass them back: "
                    "LFPModule.load_from_checkpoint(path, " + ", ".join(f"{n}=..." for n in missing) + ")"
                )
            components = {
                key: value
                for key, value in hparams.items()
                if key == "_class_path" or (isinstance(value, Mapping) and "class_path" in value)
            }
            kwargs = {**components, **kwargs}
        return super().load_from_checkpoint(checkpoint_path, *args, **kwargs)  # type: ignore[return-value]

    def forward(self, sensors: SensorBatch) -> LFPOutput:
        return self.net(sensors)

    def setup(self, stage: str) -> None:
        """Refuse a dataset whose BEV range or ``N_p`` differs from the network's (labels and priors would
        disagree), naming both. (``N_d`` may differ: the matcher pairs any number of labelled lanes with the
        network's slots.)"""
        datamodule = getattr(self._trainer, "datamodule", None) if self._trainer is not None else None
        for symbol, data_name, net_name in (("N_p", "n_points", "points_per_lane"),):
            data_size, net_size = getattr(datamodule, data_name, None), getattr(self.net, net_name, None)
            if data_size is not None and net_size is not None and int(data_size) != int(net_size):
                raise ValueError(
                    f"the dataset {getattr(datamodule, 'data_dir', '')} has {symbol}={data_size} ({data_name}), the "
                    f"network {symbol}={net_size} ({net_name}); configure the network with the dataset's sizes or "
                    "regenerate the data (lfp generate --n-lanes/--n-points)"
                )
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

    def _forward_and_loss(self, batch: LFPBatch, split: str) -> tuple[LFPOutput, LFPLossTerms, LaneMatch]:
        """Network output, loss terms (logged) and the loss's pairing of one batch."""
        output = self.net(batch.sensors)
        bad = _non_finite_fields(output)
        if bad:
            raise NonFiniteLossError(
                f"{split} step {self.global_step}: the network output is NaN or inf in {bad} (diverged: lower the "
                f"learning rate, now {self.lr:g}, or check the input)"
            )
        match = self.loss.match(output, batch)
        terms = self.loss(output, batch, match)
        bad = [name for name, value in terms.as_dict().items() if not bool(torch.isfinite(value).all())]
        if bad:
            raise NonFiniteLossError(f"{split} step {self.global_step}: loss terms {bad} are NaN or inf")
        logs = {f"{split}_loss_{k}": v for k, v in terms.as_dict().items() if k != "total"}
        # synced: under DDP a process's loss alone is not its batch's loss (LFPLoss divides by the global counts)
        options: dict[str, Any] = {"batch_size": batch.batch_size, "on_epoch": True, "sync_dist": True}
        self.log(f"{split}_loss", terms.total, on_step=split == "train", prog_bar=True, **options)
        self.log_dict(logs, on_step=split == "train", **options)
        return output, terms, match

    def _score(self, metrics: MetricCollection, output: LFPOutput, batch: LFPBatch, loss_match: LaneMatch) -> LaneMatch:
        """Update ``metrics`` and return the pairing they scored with.

        That is the loss's own pairing when its matcher is a ``HungarianMatcher`` (one solve per step; loss and
        metrics pair lanes identically, whatever its cost weights), else ``match_lanes`` at the default costs
        (a model trained by slot order is scored like any other).
        """
        if isinstance(self.loss.matcher, HungarianMatcher):
            match = loss_match
        else:
            assert batch.labels is not None  # the loss checked
            match = match_output(output, batch.labels)
        with torch.no_grad():
            metrics.update(output, batch, match=match)
        return match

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
        output, terms, match = self._forward_and_loss(batch, "train")
        every = self.train_metrics_every_n_steps
        if every and self.global_step % every == 0:
            self._score(self.train_metrics, output, batch, match)
        return terms.total

    # Lightning types step outputs as tensor, mapping or None, but hands any object on to the callbacks
    def validation_step(self, batch: LFPBatch, batch_idx: int) -> StepOutput:  # type: ignore[override]
        return self._evaluation_step(batch, "val", self.val_metrics)

    def test_step(self, batch: LFPBatch, batch_idx: int) -> StepOutput:  # type: ignore[override]
        return self._evaluation_step(batch, "test", self.test_metrics)

    def _evaluation_step(self, batch: LFPBatch, split: str, metrics: MetricCollection) -> StepOutput:
        output, _, loss_match = self._forward_and_loss(batch, split)
        return StepOutput(output=output, batch=batch, match=self._score(metrics, output, batch, loss_match))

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
