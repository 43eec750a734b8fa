"""One training run of an LFP variant, evaluated on the validation (and test) split.

``train_and_evaluate(spec, callbacks, loggers)`` builds the network with
``lfp_lightning.variants.build``, the loss with ``LFPLoss(**weights)``, wraps
them in ``LFPModule``, fits on the dataset's train split, and returns the
epoch-level validation values (``val_*``: losses and the module's
``default_metrics()``) of the last
epoch, plus ``test_*`` when asked. Runs are seeded
(``seed_everything``); the data split does not depend on the seed, so every
seed of an ablation is scored on the same frames. The test is run with the
weights at the end of training (no best-checkpoint selection).

The network's lane sizes follow the dataset: ``num_lanes``/``points_per_lane``
are set from ``dataset.json``'s ``n_lanes``/``n_points`` and ``num_views``
from its rig, whatever the profile says.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lightning.pytorch import Callback, Trainer, seed_everything
from lightning.pytorch.loggers import Logger

from lfp_lightning.data import LFPDataModule, read_dataset_info, resolve_splits
from lfp_lightning.data.format import DatasetInfo
from lfp_lightning.training.loss import LFPLoss
from lfp_lightning.training.matching import HungarianMatcher, SlotOrderMatcher
from lfp_lightning.training.module import LFPModule
from lfp_lightning.variants import ModelConfig, build, resolve_config
from sweeps.profiles import PAPER_LOSS_WEIGHTS, Profile

__all__ = [
    "PAPER_LOSS_WEIGHTS",
    "RunResult",
    "RunSpec",
    "dataset_splits",
    "model_config_for",
    "save_checkpoint",
    "train_and_evaluate",
]


@dataclass
class RunSpec:
    """What to train: a variant, its loss weights, a seed, a profile, the data and where to write."""

    variant: str
    profile: Profile
    data_dir: Path
    run_dir: Path
    seed: int = 0
    loss_weights: Mapping[str, float] = field(default_factory=lambda: dict(PAPER_LOSS_WEIGHTS))
    checkpoint: Path | None = None  # save the trained LFPModule here (atomically), e.g. for closed-loop driving

    def config(self) -> dict[str, Any]:
        """Plain-data description (for loggers and trial attributes)."""
        model = self.profile.model if isinstance(self.profile.model, str) else dict(self.profile.model)
        return {
            "variant": self.variant,
            "seed": self.seed,
            "profile": self.profile.name,
            "model": model,
            "loss_weights": dict(self.loss_weights),
            "data_dir": str(self.data_dir),
            "max_epochs": self.profile.max_epochs,
            "batch_size": self.profile.batch_size,
            "lr": self.profile.lr,
        }


@dataclass
class RunResult:
    """Scalars of the finished run: last-epoch ``val_*`` values, ``test_*`` values (or empty), wall seconds."""

    val: dict[str, float]
    test: dict[str, float]
    seconds: float
    run_dir: Path


def model_config_for(profile: Profile, info: DatasetInfo) -> ModelConfig:
    """The profile's ``ModelConfig`` with lane sizes, views and image size taken from the dataset."""
    config = resolve_config(profile.model)
    return dataclasses.replace(
        config,
        num_lanes=info.n_lanes,
        points_per_lane=info.n_points,
        num_views=len(info.rig.camera_names),
        image_size=tuple(info.rig.image_size),  # type: ignore[arg-type]
    )


def dataset_splits(info: DatasetInfo) -> dict[str, list[str]]:
    """Route splits of the dataset; if its validation split is empty, its last train route becomes validation."""
    splits = resolve_splits(info)
    if not splits["val"] and len(splits["train"]) > 1:
        splits = dict(splits, train=splits["train"][:-1], val=splits["train"][-1:])
    for name in ("train", "val"):
        if not splits[name]:
            raise ValueError(f"dataset {info.root}: the {name!r} split is empty (splits: {splits})")
    return splits


def _scalars(metrics: Mapping[str, Any], prefix: str) -> dict[str, float]:
    values = {}
    for key, value in metrics.items():
        if key.startswith(prefix):
            number = float(value)
            values[key] = number
    return values


def train_and_evaluate(
    spec: RunSpec,
    callbacks: Sequence[Callback] = (),
    loggers: Sequence[Logger] | None = None,
    test: bool = False,
    enable_progress_bar: bool = False,
) -> RunResult:
    """Fit ``spec.variant`` on the train split; return validation (and test) scalars."""
    start = time.perf_counter()
    info = read_dataset_info(spec.data_dir)
    seed_everything(spec.seed, workers=True, verbose=False)
    net = build(spec.variant, model_config_for(spec.profile, info), prior_seed=spec.seed)
    profile = spec.profile
    matcher = SlotOrderMatcher() if profile.matcher == "slot_order" else HungarianMatcher()
    loss = LFPLoss(**dict(spec.loss_weights), point_reduction=profile.point_reduction, matcher=matcher)  # type: ignore[arg-type]
    module = LFPModule(
        net,
        loss=loss,
        lr=profile.lr,
        warmup_steps=profile.warmup_steps,
        min_lr_ratio=profile.min_lr_ratio,
        train_metrics_every_n_steps=profile.train_metrics_every_n_steps,
    )
    splits = dataset_splits(info)
    if test and not splits["test"]:
        raise ValueError(f"dataset {info.root}: the 'test' split is empty (splits: {splits})")
    datamodule = LFPDataModule(
        spec.data_dir,
        batch_size=spec.profile.batch_size,
        num_workers=spec.profile.num_workers,
        pin_memory=spec.profile.accelerator != "cpu",
        seed=0,
        splits=splits,
    )
    spec.run_dir.mkdir(parents=True, exist_ok=True)
    trainer = Trainer(
        default_root_dir=spec.run_dir,
        logger=list(loggers) if loggers else False,
        callbacks=list(callbacks),
        enable_checkpointing=False,
        enable_progress_bar=enable_progress_bar,
        enable_model_summary=False,
        **spec.profile.trainer_kwargs(),
    )
    trainer.fit(module, datamodule=datamodule)
    if spec.checkpoint is not None:
        save_checkpoint(trainer, spec.checkpoint)
    val = _scalars(trainer.callback_metrics, "val_")
    test_values: dict[str, float] = {}
    if test:
        trainer.test(module, datamodule=datamodule, verbose=False)
        test_values = _scalars(trainer.callback_metrics, "test_")
    return RunResult(val=val, test=test_values, seconds=time.perf_counter() - start, run_dir=spec.run_dir)


def save_checkpoint(trainer: Trainer, path: Path) -> Path:
    """``trainer.save_checkpoint`` to a temporary name in the same folder, then ``os.replace`` (atomic)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(f".{path.name}.partial")
    trainer.save_checkpoint(partial)
    os.replace(partial, path)
    return path


def finite(values: Mapping[str, float]) -> dict[str, float]:
    """The entries whose value is a finite number (NaN/inf dropped), for JSON attributes."""
    return {k: v for k, v in values.items() if math.isfinite(v)}
