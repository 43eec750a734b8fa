"""``scripts/lab/fusion_weights.py``: a checkpoint's fusion weights on a split, printed and merged into result.json."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest
import torch
from lightning.pytorch import Trainer

from lfp_lightning.core.structures import collate_frames
from lfp_lightning.data import LFPDataset
from lfp_lightning.training.module import LFPModule
from lfp_lightning.variants import build
from model_helpers import MICRO
from paths import load_script
from synthetic import THREE_TOWN_SPLITS, tiny_rig, write_dataset


def test_fusion_weights_of_a_checkpoint_are_merged_into_its_result(tmp_path: Path, capsys) -> None:
    write_dataset(tmp_path / "d", frames=3, rig=tiny_rig(), n_lanes=4, n_points=8, splits=THREE_TOWN_SPLITS)
    torch.manual_seed(0)
    module = LFPModule(build("D", dataclasses.replace(MICRO, num_views=4)))  # the rig has 4 cameras
    trainer = Trainer(default_root_dir=tmp_path, max_steps=0, logger=False, enable_progress_bar=False)
    trainer.strategy.connect(module)
    trainer.save_checkpoint(tmp_path / "m.ckpt")
    result = tmp_path / "result.json"
    result.write_text(json.dumps({"variant": "D", "test": {"test_lane_l1": 1.0}}))

    script = load_script("lab/fusion_weights")
    assert script.main([str(tmp_path / "m.ckpt"), str(tmp_path / "d"), "--merge-into", str(result)]) == 0
    merged = json.loads(result.read_text())["test"]
    assert merged["test_lane_l1"] == 1.0  # what the record held is kept
    printed = capsys.readouterr().out
    assert json.loads(printed[printed.index("{") :]) == {k: v for k, v in merged.items() if "fusion" in k}

    frames = LFPDataset(tmp_path / "d", ["route_0002"])  # town_c: the test split
    batch = collate_frames([frames[i] for i in range(len(frames))])
    with torch.no_grad():
        lane_weight = module.eval().net(batch.sensors).lane_weight  # [F, N_d]: alpha = 1 - W_lane for D
    assert merged["test_fusion_alpha"] == pytest.approx(float((1 - lane_weight).double().mean()), abs=1e-5)
    for k in range(4):
        assert merged[f"test_fusion_alpha_slot{k}"] == pytest.approx(float((1 - lane_weight[:, k]).mean()), abs=1e-5)
