"""LFPModule: overfitting one batch, a user's own DataModule and Trainer, checkpoints, and ``lfp fit``."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import pytest
import torch
from lightning.pytorch import LightningDataModule, Trainer
from torch.utils.data import DataLoader
from torchmetrics import Metric, MetricCollection

from lfp_lightning.cli import main
from lfp_lightning.core.structures import LFPBatch, LFPOutput, collate_frames
from lfp_lightning.training.loss import LFPLoss
from lfp_lightning.training.module import LFPModule, warmup_cosine
from lfp_lightning.variants import PRESETS, ModelConfig, build
from model_helpers import MICRO, labelled_batch
from paths import CONFIGS
from synthetic import tiny_rig, write_dataset


def _overfit(config: ModelConfig, steps: int, batch_size: int) -> tuple[float, float]:
    torch.manual_seed(0)
    net = build("D", config)
    batch = labelled_batch(config, batch=batch_size)
    loss = LFPLoss()
    optimizer = torch.optim.AdamW(net.parameters(), lr=1e-3, weight_decay=0.0)
    totals = []
    for _ in range(steps):
        total = loss(net(batch.sensors), batch).total
        optimizer.zero_grad()
        total.backward()
        optimizer.step()
        totals.append(float(total.detach()))
    return totals[0], min(totals[-3:])


def test_micro_model_starts_overfitting_one_batch() -> None:
    """Fast check (about 15 s on two idle cores): the loss on one batch halves within 15 steps."""
    first, last = _overfit(MICRO, steps=15, batch_size=1)
    assert last <= 0.5 * first, (first, last)


@pytest.mark.slow
def test_micro_model_overfits_one_batch() -> None:
    first, last = _overfit(MICRO, steps=40, batch_size=1)
    assert last <= 0.1 * first, (first, last)


@pytest.mark.slow
def test_tiny_model_overfits_one_batch() -> None:
    first, last = _overfit(PRESETS["tiny"], steps=300, batch_size=2)
    assert last <= 0.1 * first, (first, last)


def test_warmup_cosine_schedule() -> None:
    assert warmup_cosine(0, 10, 110, 0.0) == pytest.approx(0.1)
    assert warmup_cosine(9, 10, 110, 0.0) == pytest.approx(1.0)
    assert warmup_cosine(60, 10, 110, 0.0) == pytest.approx(0.5)
    assert warmup_cosine(110, 10, 110, 0.1) == pytest.approx(0.1)
    assert warmup_cosine(500, 10, None, 0.1) == 1.0


class SyntheticFrames(torch.utils.data.Dataset[LFPBatch]):
    """A user's own dataset: one-frame LFPBatch items."""

    def __init__(self, frames: int, seed: int) -> None:
        self.frames = [labelled_batch(MICRO, batch=1, seed=seed + i) for i in range(frames)]

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, index: int) -> LFPBatch:
        return self.frames[index]


class UserDataModule(LightningDataModule):
    """What a user writes around their own data (not lfp_lightning.data)."""

    def __init__(self) -> None:
        super().__init__()
        self.train, self.val = SyntheticFrames(4, 0), SyntheticFrames(2, 100)

    def train_dataloader(self) -> DataLoader[LFPBatch]:
        return DataLoader(self.train, batch_size=2, collate_fn=collate_frames)

    def val_dataloader(self) -> DataLoader[LFPBatch]:
        return DataLoader(self.val, batch_size=2, collate_fn=collate_frames)

    def predict_dataloader(self) -> DataLoader[LFPBatch]:
        return self.val_dataloader()


class MatchedLanes(Metric):
    """A toy metric with the ``update(output, batch)`` signature LFPModule calls."""

    full_state_update = False

    def __init__(self) -> None:
        super().__init__()
        self.add_state("lanes", default=torch.tensor(0.0), dist_reduce_fx="sum")

    def update(self, output: LFPOutput, batch: LFPBatch) -> None:
        assert batch.labels is not None
        self.lanes += batch.labels.lanes.valid.sum() + 0 * output.speed.sum().detach()

    def compute(self) -> torch.Tensor:
        return self.lanes


def _trainer(root: Path, steps: int = 2) -> Trainer:
    return Trainer(
        default_root_dir=root,
        accelerator="cpu",
        max_steps=steps,
        limit_val_batches=1,
        logger=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        deterministic=True,
    )


def test_drop_in_with_user_datamodule_and_checkpoint(tmp_path: Path) -> None:
    torch.manual_seed(0)
    module = LFPModule(build("D", MICRO), lr=1e-3, warmup_steps=1, metrics=MetricCollection({"lanes": MatchedLanes()}))
    trainer = _trainer(tmp_path)
    trainer.fit(module, datamodule=UserDataModule())
    logged = trainer.callback_metrics
    for name in ("train_loss", "train_loss_edge", "train_loss_roi", "train_loss_plan", "val_loss", "val_loss_signal"):
        assert name in logged and torch.isfinite(logged[name])
    assert "train_lanes" in logged
    val = UserDataModule().val.frames
    assert float(logged["val_lanes"]) == sum(int(f.labels.lanes.valid.sum()) for f in val if f.labels is not None)
    module.eval()
    with torch.no_grad():  # the logged validation loss is the loss of the final weights on the one val batch
        batch = collate_frames(val)
        expected = LFPLoss()(module.net(batch.sensors), batch)
    assert float(logged["val_loss"]) == pytest.approx(float(expected.total), rel=1e-5)
    assert float(logged["val_loss_signal"]) == pytest.approx(float(expected.signal), rel=1e-5)

    path = tmp_path / "model.ckpt"
    trainer.save_checkpoint(path)
    raw = torch.load(path, weights_only=True, map_location="cpu")
    assert raw["hyper_parameters"]["net"]["class_path"] == "lfp_lightning.model.net.LFPNet"
    restored = LFPModule.load_from_checkpoint(path, weights_only=True)
    assert isinstance(restored.net.fusion, type(module.net.fusion))
    batch = next(iter(UserDataModule().val_dataloader()))
    module.eval()
    restored.eval()
    with torch.no_grad():
        a, b = module.predict_step(batch, 0), restored.predict_step(batch, 0)
    assert isinstance(b, LFPOutput)
    assert torch.equal(a.lanes.points, b.lanes.points) and torch.equal(a.signal, b.signal)

    predictions = _trainer(tmp_path).predict(restored, datamodule=UserDataModule())
    assert predictions is not None and all(isinstance(p, LFPOutput) for p in predictions)


def test_camera_only_module_checkpoint_rebuilds_variant_c(tmp_path: Path) -> None:
    torch.manual_seed(0)
    module = LFPModule(build("C", MICRO), loss=LFPLoss(point_reduction="mean"))
    trainer = _trainer(tmp_path, steps=1)
    trainer.fit(module, datamodule=UserDataModule())
    trainer.save_checkpoint(tmp_path / "c.ckpt")
    restored = LFPModule.load_from_checkpoint(tmp_path / "c.ckpt", weights_only=True)
    assert restored.net.lidar_branch is None
    assert restored.loss.point_reduction == "mean"


def _tiny_dataset(root: Path) -> Path:
    """Six frames in three towns (one per split), 4 x 64x128 images, N_d=12, N_p=20."""
    data = root / "data"
    splits = {"train": ["town_a"], "val": ["town_b"], "test": ["town_c"]}
    write_dataset(data, rig=tiny_rig(width=128, height=64), n_lanes=12, n_points=20, frames=2, splits=splits)
    return data


def test_lfp_fit_on_tiny_config(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    data = _tiny_dataset(tmp_path)
    monkeypatch.setattr(sys, "argv", ["lfp"])
    common = ["--config", str(CONFIGS / "tiny.yaml"), f"--data.init_args.data_dir={data}"]
    common += [f"--trainer.default_root_dir={tmp_path}", "--trainer.enable_progress_bar=false"]
    status = main(["fit", *common, "--trainer.max_steps=2", "--trainer.limit_val_batches=1"])
    assert status == 0
    checkpoints = sorted(tmp_path.rglob("*.ckpt"))
    assert checkpoints, "lfp fit wrote no checkpoint"
    hparams = torch.load(checkpoints[-1], weights_only=True, map_location="cpu")["hyper_parameters"]
    assert hparams["net"]["init_args"]["fusion"]["class_path"] == "lfp_lightning.model.LFPFusion"
    restored = LFPModule.load_from_checkpoint(checkpoints[-1], weights_only=True)
    assert restored.net.num_lanes == 12
    status = main(["validate", *common, "--trainer.limit_val_batches=1", f"--ckpt_path={checkpoints[-1]}"])
    assert status == 0
    status = main(["test", *common, "--trainer.limit_test_batches=1", f"--ckpt_path={checkpoints[-1]}"])
    assert status == 0
    written = sorted(tmp_path.rglob("test_metrics.json"))
    assert written, "lfp test wrote no metrics JSON"
    metrics = json.loads(written[-1].read_text())["metrics"]
    assert {"test_DS_proxy", "test_lane_l1", "test_loss"} <= set(metrics)
    assert main(["fit", "--config", str(CONFIGS / "tiny.yaml"), "--print_config"]) == 0


@pytest.mark.slow
@pytest.mark.parametrize("variant", ["A", "B", "C"])
def test_lfp_fit_variant_configs(variant: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    data = _tiny_dataset(tmp_path)
    monkeypatch.setattr(sys, "argv", ["lfp"])
    args = ["fit", "--config", str(CONFIGS / "tiny.yaml"), "--config", str(CONFIGS / "variants" / f"{variant}.yaml")]
    args += [f"--data.init_args.data_dir={data}", f"--trainer.default_root_dir={tmp_path}", "--trainer.max_steps=2"]
    assert main([*args, "--trainer.limit_val_batches=1", "--trainer.enable_progress_bar=false"]) == 0
    checkpoint = sorted(tmp_path.rglob("*.ckpt"))[-1]
    restored = LFPModule.load_from_checkpoint(checkpoint, weights_only=True)
    assert (restored.net.lidar_branch is None) == (variant == "C")


def test_default_metrics_are_logged_per_split_and_match_a_separate_evaluation(tmp_path: Path) -> None:
    """Epoch metrics logged by LFPModule equal default_metrics() run by hand over the same batches."""
    from lfp_lightning.metrics import default_metrics

    torch.manual_seed(0)
    module = LFPModule(build("D", MICRO), lr=1e-3, warmup_steps=1)
    trainer = _trainer(tmp_path, steps=2)
    trainer.fit(module, datamodule=UserDataModule())
    for split in ("train", "val"):
        for key in ("DS_proxy", "lane_l1", "f1_plan", "speed_mae", "signal_acc"):
            assert f"{split}_{key}" in trainer.logged_metrics, (split, key)
    results = trainer.test(module, datamodule=_TestData(), verbose=False)[0]
    reference = default_metrics()
    module.eval()
    with torch.no_grad():
        for batch in _TestData().test_dataloader():
            reference.update(module.net(batch.sensors), batch)
    expected = reference.compute()
    assert set(f"test_{k}" for k in expected) <= set(results)
    for key, value in expected.items():
        got = results[f"test_{key}"]
        if math.isnan(float(value)):
            assert math.isnan(got), key
        else:
            assert got == pytest.approx(float(value), rel=1e-5, abs=1e-6), key


class _TestData(UserDataModule):
    def test_dataloader(self) -> DataLoader[LFPBatch]:
        return self.val_dataloader()


def test_a_dataset_with_another_bev_range_is_refused(tmp_path: Path) -> None:
    import numpy as np

    from lfp_lightning.data import DatasetWriter, LFPDataModule
    from lfp_lightning.data.format import BevRange
    from synthetic import make_frame

    rig = tiny_rig()
    writer = DatasetWriter(tmp_path / "d", rig=rig, n_lanes=4, n_points=8, bev_range=BevRange(x=(-20.0, 40.0)))
    rng = np.random.default_rng(0)
    for name in ("route_0000", "route_0001"):
        with writer.route(name, {"town": "t"}) as route:
            route.add_frame(make_frame(rng, rig))
    writer.finalize()
    micro = dict(vars(MICRO), num_views=4, image_size=(32, 64))
    module = LFPModule(build("D", ModelConfig(**micro)), metrics=MetricCollection({}))
    datamodule = LFPDataModule(tmp_path / "d", batch_size=1)
    with pytest.raises(ValueError, match=r"covers the BEV box min \(-20.0, -30.0, -4.0\) max \(40.0, 30.0, 4.0\)"):
        _trainer(tmp_path).fit(module, datamodule=datamodule)


def test_bf16_mixed_fit_and_validate_on_cpu(tmp_path: Path) -> None:
    """The ``full`` profile's precision: a D fit and its validation (the LiDAR decoder's inference path) in bf16."""
    torch.manual_seed(0)
    module = LFPModule(build("D", MICRO), lr=1e-3, warmup_steps=1)
    trainer = Trainer(
        default_root_dir=tmp_path,
        accelerator="cpu",
        precision="bf16-mixed",
        max_steps=2,
        limit_val_batches=1,
        logger=False,
        enable_progress_bar=False,
        enable_model_summary=False,
    )
    data = UserDataModule()
    trainer.fit(module, datamodule=data)
    logged = trainer.callback_metrics
    assert torch.isfinite(logged["train_loss"]) and torch.isfinite(logged["val_loss"])
    tested = trainer.validate(module, datamodule=data, verbose=False)[0]
    assert math.isfinite(tested["val_loss"]) and math.isfinite(tested["val_loss_edge"])
