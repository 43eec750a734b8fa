"""``scripts/occupancy_threshold.py``: occupancy stops of a checkpoint per threshold, precision-chosen on a split."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import torch
from lightning.pytorch import Trainer

from lfp_lightning.data import LFPDataset
from lfp_lightning.training.module import LFPModule
from lfp_lightning.variants import build
from model_helpers import MICRO
from paths import load_script
from synthetic import THREE_TOWN_SPLITS, tiny_rig, write_dataset


def test_choose_takes_the_smallest_threshold_reaching_the_precision() -> None:
    script = load_script("occupancy_threshold")
    labelled = np.array([1, 1, 0, 0, 0], bool)
    decisions = np.array(
        [labelled, [1, 1, 1, 1, 0], [1, 1, 1, 0, 0], [1, 0, 0, 0, 0], [0, 0, 0, 0, 0]], bool
    )  # precision 0.5, 0.667, 1.0, never stops
    thresholds = (0.5, 0.7, 0.9, 0.99)
    assert script.choose(decisions, thresholds, 0.6) == 0.7
    assert script.choose(decisions, thresholds, 0.9) == 0.9
    assert script.choose(decisions[:3], thresholds[:2], 0.9) is None
    lines = script.table(decisions, thresholds)
    assert lines[0] == "5 frames, 2 where the labels' plan is blocked."
    assert "| 0.7 | 3 | 2 (0.667) | 1.000 |" in lines and "| 0.99 | 0 | 0 (—) | 0.000 |" in lines


def test_the_script_reports_a_checkpoint_on_the_validation_split(tmp_path: Path) -> None:
    write_dataset(tmp_path / "d", frames=6, rig=tiny_rig(), n_lanes=4, n_points=8, splits=THREE_TOWN_SPLITS)
    torch.manual_seed(0)
    module = LFPModule(build("D", dataclasses.replace(MICRO, num_views=4)))
    trainer = Trainer(default_root_dir=tmp_path, max_steps=0, logger=False, enable_progress_bar=False)
    trainer.strategy.connect(module)
    trainer.save_checkpoint(tmp_path / "m.ckpt")
    script = load_script("occupancy_threshold")

    decisions = script.stop_decisions(module.net.eval(), LFPDataset(tmp_path / "d", ["route_0001"]), script.THRESHOLDS)
    assert decisions.shape == (1 + len(script.THRESHOLDS), 6)
    stops = decisions[1:].sum(axis=1)
    assert (np.diff(stops) <= 0).all()  # a higher threshold marks a subset of the stations occupied

    out = tmp_path / "report.md"
    args = ["--checkpoint", str(tmp_path / "m.ckpt"), "--data", str(tmp_path / "d"), "--check", str(tmp_path / "d")]
    assert script.main([*args, "--out", str(out)]) == 0
    text = out.read_text()
    assert "Chosen on the val split" in text and "(1 routes)" in text and "6 frames" in text
    assert "18 frames" in text  # --check: every frame of the dataset
    assert "Smallest threshold with precision >= 0.9" in text
