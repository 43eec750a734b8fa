"""``lfp quickstart``: data, a quick model, the comparison with a trained checkpoint and its constant prior."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from lfp_lightning.cli.quickstart import main
from lfp_lightning.training.baseline import ConstantPrior


@pytest.mark.slow
def test_quickstart_compares_the_quick_model_with_a_checkpoint_and_its_prior(tmp_path: Path, capsys) -> None:
    data, out = tmp_path / "data", tmp_path / "out"
    common = ["--data", str(data), "--routes", "18", "--frames-per-route", "1", "--epochs", "1", "--no-progress"]
    common += ["--drive-routes", "0"]
    assert main([*common, "--out", str(out / "a"), "--checkpoint", str(tmp_path / "none.ckpt")]) == 0
    assert "no trained checkpoint" in capsys.readouterr().out
    quick = sorted((out / "a").rglob("*.ckpt"))[-1]  # the quick model stands in for a shipped one
    ConstantPrior.fit(data, ["route_0000", "route_0001"]).save(quick.with_name(f"{quick.stem}_prior.npz"))
    assert main([*common, "--out", str(out / "b"), "--checkpoint", str(quick)]) == 0
    table = capsys.readouterr().out
    assert "constant prior" in table and quick.stem in table
    compared = json.loads((out / "b" / "test_metrics.json").read_text())["compared"]
    assert set(compared) == {"quick D (1 epochs)", quick.stem, "constant prior"}
    first, shipped = compared["quick D (1 epochs)"], compared[quick.stem]
    assert np.isclose(first["lane_l1"], shipped["lane_l1"])  # same weights, same frames, same numbers
    assert main([*common, "--out", str(out / "c"), "--drive-routes", "-1"]) == 2
