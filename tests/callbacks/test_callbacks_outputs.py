"""Each callback produces its output on a 2-step run (tiny data, a network smaller than the tiny preset)."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from lightning.pytorch import LightningModule, Trainer
from lightning.pytorch.loggers import CSVLogger
from PIL import Image
from torch import nn

from lfp_lightning.callbacks import (
    FusionWeightCallback,
    LanePlotCallback,
    LatencyCallback,
    LidarFeatureCountCallback,
)
from lfp_lightning.callbacks.lane_plot import project_to_camera
from lfp_lightning.data import LFPDataModule
from lfp_lightning.model import BEV_MAX, BEV_MIN
from lfp_lightning.training.module import LFPModule
from lfp_lightning.variants import build
from synthetic import tiny_rig, write_dataset

SMALL = {"embed_dim": 16, "num_lanes": 4, "points_per_lane": 8, "num_heads": 2, "pillar_channels": 16}
SPLITS = {"train": ["town_a"], "val": ["town_b"], "test": ["town_c"]}


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("cb_data") / "ds"
    write_dataset(root, frames=4, rig=tiny_rig(128, 64), n_lanes=4, n_points=8, splits=SPLITS)
    return root


def _fit(data_dir: Path, tmp_path: Path, callbacks: list, variant: str = "D", loggers: list | None = None) -> Trainer:
    torch.manual_seed(0)
    module = LFPModule(build(variant, SMALL), warmup_steps=1)
    trainer = Trainer(
        max_steps=2,
        limit_val_batches=2,
        accelerator="cpu",
        logger=loggers if loggers is not None else CSVLogger(tmp_path / "logs"),
        callbacks=callbacks,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        num_sanity_val_steps=0,
        default_root_dir=tmp_path,
    )
    trainer.fit(module, LFPDataModule(data_dir, batch_size=2))
    return trainer


@dataclass
class _Run:
    trainer: Trainer
    plots: LanePlotCallback
    latency: LatencyCallback
    counts: LidarFeatureCountCallback
    tensorboard_dir: Path


@pytest.fixture(scope="module")
def run_d(data_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> _Run:
    """One 2-step fit of variant D with all three callbacks, a CSV and a TensorBoard logger."""
    pytest.importorskip("tensorboard", reason="TensorBoardLogger needs the tensorboard package")
    from lightning.pytorch.loggers import TensorBoardLogger

    tmp_path = tmp_path_factory.mktemp("run_d")
    plots = LanePlotCallback(every_n_batches=1, out_dir=tmp_path / "plots")
    latency, counts = LatencyCallback(warmup_batches=1), LidarFeatureCountCallback()
    tb = TensorBoardLogger(tmp_path / "tb", name="run", version=0)
    callbacks = [plots, latency, counts]
    trainer = _fit(data_dir, tmp_path, callbacks, loggers=[CSVLogger(tmp_path / "logs"), tb])
    return _Run(trainer, plots, latency, counts, Path(tb.log_dir))


def test_lane_plot_writes_png_and_tensorboard_image(run_d: _Run) -> None:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    plots = run_d.plots
    assert [p.name for p in plots.saved] == [
        "val_lane_plot_epoch000_step000002_batch0000.png",
        "val_lane_plot_epoch000_step000002_batch0001.png",
    ]
    image = np.asarray(Image.open(plots.saved[0]))
    assert image.ndim == 3 and image.shape[0] > 200 and image.shape[1] > 400
    assert image.std() > 5  # not a blank canvas
    events = EventAccumulator(str(run_d.tensorboard_dir), size_guidance={"images": 0})
    events.Reload()
    assert "val_lane_plot" in events.Tags()["images"]
    assert len(events.Images("val_lane_plot")) == 2


def test_lane_plot_every_n_batches(data_dir: Path, tmp_path: Path) -> None:
    plots = LanePlotCallback(every_n_batches=2)  # batches 0 and 2 only; there are 2 val batches
    trainer = _fit(data_dir, tmp_path, [plots])
    assert len(plots.saved) == 1
    assert plots.saved[0].parent == Path(trainer.log_dir) / "lane_plots"


def test_projection_matches_pinhole_by_hand() -> None:
    # OpenCV camera at the ego origin looking along +x: camera z = ego x, camera x = -ego y, camera y = -ego z
    camera_to_ego = np.array([[0, 0, 1, 0], [-1, 0, 0, 0], [0, -1, 0, 0], [0, 0, 0, 1]], float)
    k = np.array([[100.0, 0, 64], [0, 100.0, 32], [0, 0, 1]])
    points = np.array([[10.0, 1.0, -0.5], [-5.0, 0.0, 0.0]])
    uv, in_front = project_to_camera(points, k, camera_to_ego)
    assert in_front.tolist() == [True, False]
    np.testing.assert_allclose(uv[0], [64 + 100 * (-1.0) / 10, 32 + 100 * 0.5 / 10])


def _reference_pillar_count(lidar: np.ndarray, size: tuple[float, float] = (0.5, 0.5)) -> int:
    """Non-empty pillars counted with numpy: unique (ix, iy) cells of the points inside the BEV range."""
    lo, hi = np.array(BEV_MIN), np.array(BEV_MAX)
    inside = np.all((lidar[:, :3] >= lo) & (lidar[:, :3] < hi), axis=1)
    cells = np.floor((lidar[inside, :2] - lo[:2]) / np.array(size)).astype(int)
    return len({tuple(c) for c in cells})


def test_lidar_counts_logged_and_match_an_independent_count(data_dir: Path, run_d: _Run) -> None:
    counts, trainer = run_d.counts, run_d.trainer
    datamodule = LFPDataModule(data_dir, batch_size=2)
    datamodule.setup("validate")
    frames = [batch.sensors for batch in datamodule.val_dataloader()]
    reference = [
        _reference_pillar_count(s.lidar[i, : int(s.lidar_counts[i])].numpy())
        for s in frames
        for i in range(s.batch_size)
    ]
    assert counts.last["val_lidar_pillars_before"] == pytest.approx(np.mean(reference))
    assert counts.last["val_lidar_pillars_after"] == pytest.approx(SMALL["num_lanes"] * SMALL["points_per_lane"])
    assert 0 < counts.last["val_lidar_pillars_unique"] <= counts.last["val_lidar_pillars_after"]
    logged = trainer.callback_metrics
    for key in ("val_lidar_pillars_before", "val_lidar_pillars_after", "val_lidar_pillars_kept_ratio"):
        assert float(logged[key]) == pytest.approx(counts.last[key], rel=1e-6)
    csv_text = (Path(trainer.loggers[0].log_dir) / "metrics.csv").read_text()
    assert "val_lidar_pillars_before" in csv_text


def test_lidar_counts_silent_for_camera_only(data_dir: Path, tmp_path: Path) -> None:
    counts = LidarFeatureCountCallback()
    trainer = _fit(data_dir, tmp_path, [counts], variant="C")
    assert counts.last == {}
    assert not any("lidar" in k for k in trainer.callback_metrics)


@pytest.mark.parametrize("variant", ["D", "B", "C"])
def test_fusion_weights_are_the_means_of_what_the_network_used(data_dir: Path, tmp_path: Path, variant: str) -> None:
    fusion = FusionWeightCallback()
    trainer = _fit(data_dir, tmp_path, [fusion], variant=variant)
    module = trainer.lightning_module.eval()
    datamodule = LFPDataModule(data_dir, batch_size=2)
    datamodule.setup("validate")
    with torch.no_grad():  # the same frames again, through the trained network: alpha [F, N_d]
        alpha = torch.cat([module(b.sensors).aux["fusion_alpha"] for b in datamodule.val_dataloader()])
    expected = {"D": None, "B": 1.0, "C": 0.0}[variant]
    if expected is not None:
        assert torch.all(alpha == expected)
    else:  # D: alpha = 1 - W_lane, beta = W_lane, one weight per lane
        assert 0.0 < fusion.last["val_fusion_alpha"] < 1.0
        assert fusion.last["val_fusion_beta"] == pytest.approx(1.0 - fusion.last["val_fusion_alpha"], abs=1e-6)
    assert fusion.last["val_fusion_alpha"] == pytest.approx(float(alpha.double().mean()), abs=1e-6)
    for k in range(SMALL["num_lanes"]):
        assert fusion.last[f"val_fusion_alpha_slot{k}"] == pytest.approx(float(alpha[:, k].double().mean()), abs=1e-6)
    assert float(trainer.callback_metrics["val_fusion_alpha"]) == pytest.approx(fusion.last["val_fusion_alpha"])


def test_latency_logged_and_consistent(run_d: _Run) -> None:
    latency, trainer = run_d.latency, run_d.trainer
    last = latency.last
    assert last["val_latency_ms"] > 0
    # one measured forward of a batch of 2 frames remains after the warm-up one
    assert last["val_latency_ms_per_frame"] == pytest.approx(last["val_latency_ms"] / 2)
    assert last["val_fps"] == pytest.approx(2000.0 / last["val_latency_ms"])
    assert float(trainer.callback_metrics["val_fps"]) == pytest.approx(last["val_fps"], rel=1e-5)


class _SleepNet(nn.Module):
    def __init__(self, seconds: float) -> None:
        super().__init__()
        self.seconds = seconds
        self.weight = nn.Parameter(torch.zeros(1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        _CLOCK.advance(self.seconds)
        return x * self.weight


class _FakeClock:
    """A ``time.perf_counter`` stand-in that moves only when the test says: latency without real timing."""

    def __init__(self) -> None:
        self.now = 1000.0

    def advance(self, seconds: float) -> None:
        self.now += seconds

    def __call__(self) -> float:
        return self.now


_CLOCK = _FakeClock()


class _SlowStepModule(LightningModule):
    """The network sleeps 40 ms, the rest of the validation step 300 ms: only the former is latency."""

    def __init__(self) -> None:
        super().__init__()
        self.net = _SleepNet(0.04)

    def training_step(self, batch: torch.Tensor, batch_idx: int) -> torch.Tensor:
        return self.net(batch).sum()

    def validation_step(self, batch: torch.Tensor, batch_idx: int) -> None:
        self.net(batch)
        _CLOCK.advance(0.3)

    def configure_optimizers(self) -> torch.optim.Optimizer:
        return torch.optim.SGD(self.parameters(), lr=0.1)


def test_latency_times_the_network_only(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """On a fake clock the net takes exactly 40 ms and the rest of the step 300 ms: latency is the 40 ms."""
    import lfp_lightning.callbacks.capture as capture

    monkeypatch.setattr(capture, "time", SimpleNamespace(perf_counter=_CLOCK))
    latency = LatencyCallback(warmup_batches=0)
    loader = torch.utils.data.DataLoader(torch.zeros(4, 3), batch_size=2)
    trainer = Trainer(max_steps=2, limit_val_batches=2, accelerator="cpu", logger=False, callbacks=[latency],
                      enable_checkpointing=False, enable_progress_bar=False, num_sanity_val_steps=0,
                      default_root_dir=tmp_path)  # fmt: skip
    trainer.fit(_SlowStepModule(), loader, loader)
    assert latency.last["val_latency_ms"] == pytest.approx(40.0)
    assert latency.last["val_fps"] == pytest.approx(1 / 0.04)  # a plain tensor batch counts as one frame


def test_wandb_offline_run_gets_the_lane_plot(data_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    pytest.importorskip("wandb")
    import wandb
    from lightning.pytorch.loggers import WandbLogger

    for name in ("WANDB_API_KEY", "WANDB_MODE", "WANDB_BASE_URL"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("WANDB_SILENT", "true")
    logger = WandbLogger(project="lfp-test", name="D-plot", save_dir=str(tmp_path), mode="offline")
    try:
        _fit(data_dir, tmp_path, [LanePlotCallback(every_n_batches=1)], loggers=[logger])
    finally:
        wandb.finish()
    runs = list((tmp_path / "wandb").glob("offline-run-*"))
    assert len(runs) == 1
    assert list(runs[0].glob("run-*.wandb"))
    media = list(runs[0].glob("files/media/images/val_lane_plot_*.png"))
    assert len(media) == 2, sorted(os.listdir(runs[0] / "files"))


def test_module_val_metrics_equal_a_direct_pass_over_the_val_split(data_dir: Path, run_d: _Run) -> None:
    from lfp_lightning.metrics import default_metrics

    net = run_d.trainer.lightning_module.net.eval()
    datamodule = LFPDataModule(data_dir, batch_size=2)
    datamodule.setup("validate")
    reference = default_metrics()
    with torch.no_grad():
        for batch in datamodule.val_dataloader():
            reference.update(net(batch.sensors), batch)
    expected = {f"val_{k}": float(v) for k, v in reference.compute().items()}
    assert "val_DS_proxy" in expected and "val_lane_l1" in expected
    for key, value in expected.items():
        logged = float(run_d.trainer.callback_metrics[key])
        assert logged == pytest.approx(value, rel=1e-5, nan_ok=True), key
