"""The `cpu` recipe's parts: exact resume, the epoch-seeded shuffle, training-metric interval, the constant-prior
baseline, checkpoint export, the shallow backbone and the wall-clock callback."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from lightning.pytorch import Trainer
from torchmetrics import Metric, MetricCollection

from lfp_lightning.callbacks import WallClockCallback
from lfp_lightning.cli import main
from lfp_lightning.cli.export import export_checkpoint
from lfp_lightning.cli.export import main as export_main
from lfp_lightning.core.structures import LFPBatch, LFPOutput
from lfp_lightning.data import LFPDataModule
from lfp_lightning.data.datamodule import EpochShuffleSampler
from lfp_lightning.model.image_branch import ResNetBackbone
from lfp_lightning.training.baseline import ConstantPrior
from lfp_lightning.training.baseline import main as baseline_main
from lfp_lightning.training.module import LFPModule
from lfp_lightning.variants import build
from model_helpers import MICRO
from paths import CONFIGS, TESTS_DIR
from synthetic import THREE_TOWN_SPLITS, tiny_rig, write_dataset

CPU_CONFIG = CONFIGS / "cpu.yaml"


@pytest.fixture(scope="module")
def cpu_sized_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("cpu_data")
    write_dataset(root, rig=tiny_rig(width=128, height=64), n_lanes=8, n_points=20, frames=3, splits=THREE_TOWN_SPLITS)
    return root


def test_epoch_shuffle_is_a_function_of_seed_and_epoch() -> None:
    sampler = EpochShuffleSampler(50, seed=3)
    orders = []
    for epoch in (0, 1, 0):
        sampler.set_epoch(epoch)
        orders.append(list(sampler))
    assert orders[0] == orders[2] and orders[0] != orders[1]
    assert sorted(orders[1]) == list(range(50)) and len(sampler) == 50
    with pytest.raises(ValueError, match="size"):
        EpochShuffleSampler(-1)


def _fit(folder: Path, data: Path, epochs: int, resume: bool, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.chdir(folder)  # configs/cpu.yaml writes to runs/cpu/ under the working folder
    args = ["fit", "--config", str(CPU_CONFIG), f"--data.init_args.data_dir={data}", "--data.init_args.batch_size=1"]
    args += [f"--trainer.max_epochs={epochs}", "--trainer.limit_val_batches=1", "--trainer.enable_progress_bar=false"]
    args += ["--model.warmup_steps=2", "--model.max_steps=9", "--model.train_metrics_every_n_steps=2"]
    assert main([*args, *(["--ckpt_path=last"] if resume else [])]) == 0
    return folder / "runs" / "cpu" / "checkpoints" / "last.ckpt"


def test_cpu_recipe_resumes_exactly(cpu_sized_data: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Three epochs in one go equal two epochs, a stop, and ``--ckpt_path last`` for the third."""
    monkeypatch.setattr(sys, "argv", ["lfp"])
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    whole = _fit(tmp_path / "a", cpu_sized_data, 3, False, monkeypatch)
    _fit(tmp_path / "b", cpu_sized_data, 2, False, monkeypatch)
    resumed = _fit(tmp_path / "b", cpu_sized_data, 3, True, monkeypatch)
    a = torch.load(whole, weights_only=True, map_location="cpu")
    b = torch.load(resumed, weights_only=True, map_location="cpu")
    assert a["global_step"] == b["global_step"] == 9
    for name, value in a["state_dict"].items():
        assert torch.equal(value, b["state_dict"][name]), name
    minutes = b["callbacks"]["WallClockCallback"]["seconds"]
    assert minutes > 0  # the resumed run counted on from the first part's time

    # killed mid-epoch (SIGKILL at step 4 of 9, inside the second epoch), then `--ckpt_path last`
    (tmp_path / "c").mkdir()
    args = ["fit", "--config", str(CPU_CONFIG), f"--data.init_args.data_dir={cpu_sized_data}"]
    args += ["--data.init_args.batch_size=1", "--trainer.max_epochs=3", "--trainer.limit_val_batches=1"]
    args += ["--trainer.enable_progress_bar=false", "--model.warmup_steps=2", "--model.max_steps=9"]
    args += ["--model.train_metrics_every_n_steps=2", "--trainer.callbacks+=kill_helpers.KillAtStep",
             "--trainer.callbacks.step=4"]  # fmt: skip
    path = os.pathsep.join([str(Path(__file__).parent), str(TESTS_DIR), os.environ.get("PYTHONPATH", "")])
    # the same thread count as this process: float sums in another order are not bit-identical
    env = {**os.environ, "PYTHONPATH": path, "OMP_NUM_THREADS": str(torch.get_num_threads())}
    code = "import sys; from lfp_lightning.cli import main; sys.exit(main(sys.argv[1:]))"
    killed = subprocess.run([sys.executable, "-c", code, *args], cwd=tmp_path / "c", env=env, capture_output=True)
    assert killed.returncode == -signal.SIGKILL, killed.stderr.decode()[-2000:]
    partial = torch.load(tmp_path / "c" / "runs" / "cpu" / "checkpoints" / "last.ckpt", weights_only=True)
    assert partial["global_step"] == 3  # the last checkpoint is the end of the first epoch
    again = torch.load(_fit(tmp_path / "c", cpu_sized_data, 3, True, monkeypatch), weights_only=True)
    assert again["global_step"] == 9
    for name, value in a["state_dict"].items():
        assert torch.equal(value, again["state_dict"][name]), name


class CountUpdates(Metric):
    full_state_update = False

    def __init__(self) -> None:
        super().__init__()
        self.add_state("calls", default=torch.tensor(0.0), dist_reduce_fx="sum")

    def update(self, output: LFPOutput, batch: LFPBatch) -> None:
        self.calls += 1

    def compute(self) -> torch.Tensor:
        return self.calls


@pytest.mark.parametrize(("every", "expected"), [(1, 4.0), (3, 2.0), (0, None)])
def test_training_metrics_run_every_n_steps(every: int, expected: float | None, tmp_path: Path) -> None:
    data = tmp_path / "d"
    write_dataset(data, rig=tiny_rig(), n_lanes=4, n_points=8, frames=2, towns=("a", "b"), routes_per_town=2)
    net = build("D", dataclasses.replace(MICRO, num_views=4))
    module = LFPModule(net, metrics=MetricCollection({"calls": CountUpdates()}), train_metrics_every_n_steps=every)
    dm = LFPDataModule(data, batch_size=1, splits={"train": ["a"], "val": ["b"]})
    trainer = Trainer(default_root_dir=tmp_path, max_epochs=1, limit_val_batches=1, logger=False,
                      enable_progress_bar=False, enable_checkpointing=False, enable_model_summary=False)  # fmt: skip
    trainer.fit(module, datamodule=dm)
    if expected is None:
        assert "train_calls" not in trainer.callback_metrics
    else:
        assert float(trainer.callback_metrics["train_calls"]) == expected
    with pytest.raises(ValueError, match="train_metrics_every_n_steps"):
        LFPModule(build("D", MICRO), train_metrics_every_n_steps=-1)


def test_constant_prior_is_the_per_slot_mean_and_majority(tmp_path: Path) -> None:
    frames = write_dataset(tmp_path / "d", rig=tiny_rig(), n_lanes=4, n_points=8, frames=5, towns=("a",))
    records = frames["route_0000"]
    prior = ConstantPrior.fit(tmp_path / "d", ["route_0000"])
    valid = np.stack([r.valid for r in records])  # [F, N_d]
    points = np.stack([r.points for r in records])  # [F, N_d, 2, P, 3]
    plan = np.stack([r.plan for r in records])
    for slot in range(4):
        rows = valid[:, slot]
        if rows.any():
            assert np.allclose(prior.points[slot], points[rows, slot].mean(axis=0), atol=1e-5)
            assert np.array_equal(prior.plan[slot], plan[rows, slot].mean(axis=0) > 0.5)
        assert prior.exist[slot] == (rows.mean() > 0.5)
    speeds = [r.target_speed for r in records]
    assert prior.speed == pytest.approx(float(np.mean(speeds)))
    assert prior.signal == int(np.bincount([r.signal for r in records], minlength=4).argmax())


def test_the_prior_as_a_network_ignores_its_sensors(tmp_path: Path) -> None:
    from lfp_lightning.core.structures import collate_frames
    from lfp_lightning.data import LFPDataset
    from lfp_lightning.training.baseline import ConstantPriorNet

    write_dataset(tmp_path / "d", rig=tiny_rig(), n_lanes=4, n_points=8, frames=3, towns=("a",))
    prior = ConstantPrior.fit(tmp_path / "d", ["route_0000"])
    batch = collate_frames([LFPDataset(tmp_path / "d", ["route_0000"])[i] for i in range(3)])
    net = ConstantPriorNet(prior)
    output = net(batch.sensors)
    expected = prior.output(batch)
    assert output.lanes.points.shape == (3, 4, 2, 4, 3)  # N_p = 8: 4 points an edge
    for field in dataclasses.fields(expected.lanes):
        assert torch.equal(getattr(output.lanes, field.name), getattr(expected.lanes, field.name)), field.name
    assert torch.equal(output.signal, expected.signal) and torch.equal(output.speed, expected.speed)
    assert torch.allclose(output.lanes.points[1], torch.as_tensor(prior.points))  # the per-slot means, every frame
    noise = dataclasses.replace(batch.sensors, images=torch.randint_like(batch.sensors.images, 255))
    assert torch.equal(net(noise).lanes.points, output.lanes.points)


def test_lfp_baseline_scores_and_refuses_bad_splits(cpu_sized_data: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "baseline.json"
    assert baseline_main(["--train", str(cpu_sized_data), "--test", str(cpu_sized_data), "--out", str(out)]) == 0
    metrics = json.loads(out.read_text())["metrics"]
    assert {"lane_l1", "f1_plan", "plan_lat_10m", "signal_acc"} <= set(metrics)
    assert baseline_main(["--train", str(cpu_sized_data), "--test", str(cpu_sized_data), "--test-split", "x"]) == 2
    assert "unknown split 'x'" in capsys.readouterr().err


def test_export_keeps_weights_and_drops_training_state(tmp_path: Path) -> None:
    module = LFPModule(build("D", MICRO))
    trainer = Trainer(default_root_dir=tmp_path, max_steps=0, logger=False, enable_progress_bar=False)
    trainer.strategy.connect(module)
    full = tmp_path / "full.ckpt"
    trainer.save_checkpoint(full)
    exported = tmp_path / "small.ckpt"
    assert export_main([str(full), str(exported)]) == 0
    data = torch.load(exported, weights_only=True, map_location="cpu")
    assert set(data) <= {"state_dict", "hyper_parameters", "epoch", "global_step", "pytorch-lightning_version"}
    restored = LFPModule.load_from_checkpoint(exported, weights_only=True)
    for name, value in module.state_dict().items():
        assert torch.equal(value, restored.state_dict()[name]), name
    export_checkpoint(full, tmp_path / "half.ckpt", half=True)
    half = LFPModule.load_from_checkpoint(tmp_path / "half.ckpt", weights_only=True)
    weight = module.net.heads.speed[0].weight
    assert torch.allclose(half.net.heads.speed[0].weight, weight, atol=1e-3)
    (tmp_path / "junk.ckpt").write_text("not a checkpoint")
    assert export_main([str(tmp_path / "junk.ckpt"), str(tmp_path / "x.ckpt")]) == 2
    assert export_main([str(tmp_path / "missing.ckpt"), str(tmp_path / "x.ckpt")]) == 2


@pytest.mark.parametrize(("name", "stages", "channels", "stride"), [("resnet18", 3, 256, 16), ("resnet18", 4, 512, 32),
                                                                     ("resnet50", 3, 1024, 16)])  # fmt: skip
def test_shallow_backbone_channels_and_stride(name: str, stages: int, channels: int, stride: int) -> None:
    backbone = ResNetBackbone(name, num_stages=stages)
    out = backbone(torch.zeros(1, 3, 64, 128))
    assert backbone.out_channels == channels == out.shape[1] and backbone.stride == stride
    assert tuple(out.shape[2:]) == (64 // stride, 128 // stride)
    with pytest.raises(ValueError, match="backbone_stages"):
        ResNetBackbone(name, num_stages=5)


def test_wall_clock_carries_on_after_a_resume() -> None:
    first = WallClockCallback()
    first.previous_s = 90.0
    state = first.state_dict()
    second = WallClockCallback()
    second.load_state_dict(state)
    assert second.minutes() == pytest.approx(1.5)


def test_v3_recipe_fits_on_signal_camera_data(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """``configs/cpu_v3.yaml`` builds, reads the signal camera and trains its signal head; without the camera it
    stops with the one line naming ``--signal-camera``."""
    from lfp_lightning.data.rig import signal_camera

    monkeypatch.setattr(sys, "argv", ["lfp"])
    monkeypatch.chdir(tmp_path)
    rig = tiny_rig(width=128, height=64).with_signal(signal_camera(64, 64))
    data = tmp_path / "data"
    write_dataset(data, rig=rig, n_lanes=8, n_points=20, frames=2, splits=THREE_TOWN_SPLITS)
    args = ["fit", "--config", str(CONFIGS / "cpu_v3.yaml"), f"--data.init_args.data_dir={data}"]
    args += ["--data.init_args.batch_size=2", "--trainer.max_epochs=1", "--trainer.limit_val_batches=1"]
    args += ["--trainer.enable_progress_bar=false", "--model.warmup_steps=1", "--model.max_steps=1"]
    assert main(args) == 0
    state = torch.load(tmp_path / "runs" / "cpu3" / "checkpoints" / "last.ckpt", weights_only=True)["state_dict"]
    assert any(name.startswith("net.signal_head.") for name in state)
    plain = tmp_path / "plain"
    write_dataset(plain, rig=tiny_rig(width=128, height=64), n_lanes=8, n_points=20, frames=2, splits=THREE_TOWN_SPLITS)
    capsys.readouterr()
    assert main(["fit", "--config", str(CONFIGS / "cpu_v3.yaml"), f"--data.init_args.data_dir={plain}", *args[4:]]) != 0
    assert "lfp generate --signal-camera" in capsys.readouterr().err
