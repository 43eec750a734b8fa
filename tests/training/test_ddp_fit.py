"""DDP: ``lfp fit --trainer.devices=2`` (2 gloo processes on the CPU, batches of 2) against one process with batches
of 4, same seed and optimiser steps: the final validation metrics and the weights after each epoch agree.

Why they can agree: ``LFPDataModule`` deals each epoch's order out to the processes in turn (step ``k`` of the two
processes sees the frames of step ``k`` of the one process); DDP averages the two gradients and ``LFPLoss`` divides
its lane terms by the matched pairs of both processes (``sync_dist``), which makes that average the big batch's
gradient; the speed and signal terms are means over equal halves. The gradients then agree to ~2e-6 relative
(float32 sums in another order: two half-batch sums, then the all-reduce).

Tolerances. AdamW's first steps move a weight by about ``lr * sign(g)`` whatever ``|g|``, so the few elements
whose gradient is ~0 may step either way on float noise alone: weights are compared as the norm of the
difference against one epoch's change of the one-process run (measured 0.009 after the first epoch, 0.022 after
the second; allowed 0.2), metrics relatively (measured 6e-5; allowed 1e-3). A deliberate difference fails both
by far: per-process counts in the loss (``sync_dist=False``) give a weight ratio of 1.3 and metrics 17 % apart,
Lightning's second shuffle of the epoch order (the data module's behaviour before it sharded the order itself)
3.7 and 22 %.

One thing cannot agree on the CPU: BatchNorm (the ResNet trunk, the pillar encoder) normalises with each
process's own batch statistics, and ``SyncBatchNorm`` needs a GPU. Both runs here keep BatchNorm in eval mode
(``EvalBatchNorm``: a fixed affine layer); in train mode, 2 x 2 and 1 x 4 end 0.8 apart in weight ratio with
validation metrics up to 2.5x apart on this micro model (docs/reliability.md, "DDP").

The two-process run is a real ``python -m lfp_lightning.cli fit`` subprocess with ``--trainer.devices=2`` and the
default strategy, so it also checks that ``devices: 2`` works from the command line (Lightning's ``ddp`` starts
the same command again for rank 1).
"""

from __future__ import annotations

import csv
import math
import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch
import yaml
from lightning.pytorch import Callback, LightningModule, Trainer
from torch import nn

from lfp_lightning.cli import main
from lfp_lightning.data import SensorRig
from lfp_lightning.model.recording import component_config
from lfp_lightning.variants import build
from model_helpers import MICRO
from paths import ROOT, TESTS_DIR
from synthetic import THREE_TOWN_SPLITS, tiny_rig, write_dataset

TINY = ROOT / "configs" / "tiny.yaml"
FRAMES = 8  # per split: 2 optimiser steps of 4 frames per epoch, and shards without padding
EPOCHS = 2
WEIGHT_RATIO = 0.2  # ||w_ddp - w_one|| / ||one epoch's change of w_one|| (see the module docstring)
METRIC_RTOL, METRIC_ATOL = 1e-3, 1e-6


class EvalBatchNorm(Callback):
    """BatchNorm layers use their running statistics in training too (see the module docstring)."""

    def on_train_batch_start(self, trainer: Trainer, pl_module: LightningModule, batch: object, batch_idx: int) -> None:
        for module in pl_module.modules():
            if isinstance(module, nn.modules.batchnorm._BatchNorm):
                module.eval()


def _write_config(folder: Path, data: Path) -> Path:
    """The tiny config's trainer and optimiser with the MICRO network, a CSV log and a checkpoint per epoch."""
    config = {
        "model": {"warmup_steps": 1, "net": component_config(build("D", MICRO))},
        "data": {"init_args": {"data_dir": str(data)}},
        "trainer": {
            "default_root_dir": str(folder),
            "max_epochs": EPOCHS,
            "check_val_every_n_epoch": EPOCHS,
            "num_sanity_val_steps": 0,
            "enable_progress_bar": False,
            "enable_model_summary": False,
            "logger": {"class_path": "lightning.pytorch.loggers.CSVLogger", "init_args": {"save_dir": str(folder)}},
            "callbacks": [
                {"class_path": f"{__name__}.EvalBatchNorm"},
                {
                    "class_path": "lightning.pytorch.callbacks.ModelCheckpoint",
                    "init_args": {
                        "dirpath": str(folder / "checkpoints"),
                        "save_top_k": -1,
                        "save_on_train_epoch_end": True,
                    },
                },
            ],
        },
    }
    path = folder / "micro.yaml"
    path.write_text(yaml.safe_dump(config))
    return path


def _args(folder: Path, data: Path, batch_size: int) -> list[str]:
    folder.mkdir()
    config = _write_config(folder, data)
    return ["fit", "--config", str(TINY), "--config", str(config), f"--data.init_args.batch_size={batch_size}"]


def _last_metrics(folder: Path) -> dict[str, float]:
    """The last logged value of every ``val_`` column of the CSV log."""
    values: dict[str, float] = {}
    with open(next(folder.rglob("metrics.csv")), newline="") as f:
        for row in csv.DictReader(f):
            values.update({k: float(v) for k, v in row.items() if k.startswith("val_") and v != ""})
    return values


def _weights(folder: Path) -> list[torch.Tensor]:
    """The floating-point state of each epoch's checkpoint as one float64 vector, in epoch order."""
    paths = sorted((folder / "checkpoints").glob("epoch=*.ckpt"))
    assert len(paths) == EPOCHS, paths
    states = [torch.load(p, weights_only=True, map_location="cpu")["state_dict"] for p in paths]
    return [torch.cat([v.double().flatten() for _, v in sorted(s.items()) if v.is_floating_point()]) for s in states]


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("ddp_data")
    rig = tiny_rig()
    rig = SensorRig(cameras=rig.cameras[: MICRO.num_views], lidar=rig.lidar)
    write_dataset(
        root, rig=rig, n_lanes=MICRO.num_lanes, n_points=MICRO.points_per_lane, frames=FRAMES, splits=THREE_TOWN_SPLITS
    )
    return root


def test_two_process_fit_equals_one_process_on_the_same_global_batch(
    data: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = os.pathsep.join(p for p in (str(Path(__file__).parent), str(TESTS_DIR), os.environ.get("PYTHONPATH")) if p)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": path}  # the config names EvalBatchNorm in this file
    ddp_args = _args(tmp_path / "ddp", data, batch_size=2)
    ddp = subprocess.Popen(
        [sys.executable, "-m", "lfp_lightning.cli", *ddp_args, "--trainer.devices=2"],
        cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    monkeypatch.setattr(sys, "argv", ["lfp"])
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        assert main(_args(tmp_path / "one", data, batch_size=4)) == 0
    finally:
        torch.set_num_threads(threads)
    output, _ = ddp.communicate(timeout=600)
    assert ddp.returncode == 0, output[-4000:]
    assert "Starting with 2 processes" in output, output[-4000:]

    one, two = _last_metrics(tmp_path / "one"), _last_metrics(tmp_path / "ddp")
    assert {"val_loss", "val_lane_l1", "val_DS_proxy", "val_speed_mae"} <= set(one)
    assert set(one) == set(two)
    for key, value in one.items():
        same = math.isnan(value) and math.isnan(two[key])
        assert same or math.isclose(two[key], value, rel_tol=METRIC_RTOL, abs_tol=METRIC_ATOL), (key, two[key], value)

    weights_one, weights_two = _weights(tmp_path / "one"), _weights(tmp_path / "ddp")
    epoch_change = float((weights_one[1] - weights_one[0]).norm())
    assert epoch_change > 0.1, f"the second epoch changed the weights by only {epoch_change:g}"
    for epoch, (a, b) in enumerate(zip(weights_one, weights_two, strict=True)):
        assert a.shape == b.shape
        ratio = float((b - a).norm()) / epoch_change
        assert ratio < WEIGHT_RATIO, (epoch, ratio)


def test_the_epoch_order_is_dealt_out_to_the_processes() -> None:
    """Under DDP the train sampler is a ``DistributedSampler`` (Lightning keeps it): rank ``r`` of 2 takes the
    epoch order's positions ``r, r + 2, ...``, every epoch (``set_epoch`` reaches the epoch shuffle)."""
    from torch.utils.data import DistributedSampler

    from lfp_lightning.data import LFPDataModule
    from lfp_lightning.data.datamodule import EpochShuffleSampler

    dm = LFPDataModule(train_dataset=list(range(10)), seed=3)  # type: ignore[arg-type]
    reference = EpochShuffleSampler(10, seed=3)
    for epoch in (0, 1):
        reference.set_epoch(epoch)
        order = list(reference)
        shards = []
        for rank in (0, 1):
            connector = SimpleNamespace(use_distributed_sampler=True)
            dm.trainer = SimpleNamespace(  # type: ignore[assignment]
                distributed_sampler_kwargs={"num_replicas": 2, "rank": rank}, _accelerator_connector=connector
            )
            sampler = dm.train_dataloader().sampler
            assert isinstance(sampler, DistributedSampler)
            sampler.set_epoch(epoch)
            shards.append(list(sampler))
        assert shards == [order[0::2], order[1::2]], epoch
    dm.trainer = None
    assert isinstance(dm.train_dataloader().sampler, EpochShuffleSampler)
