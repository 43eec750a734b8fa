"""The closed-loop sweep: variants trained, saved, then driven beside the reference agents in one table."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from sweeps.closed_loop import main

from sweeps import ablations


def test_variants_are_trained_saved_and_driven_beside_the_sumo_expert(
    three_town_data: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    data = three_town_data
    out = tmp_path / "results"
    args = ["--profile", "test", "--data", str(data), "--out", str(out), "--variants", "D"]
    args += ["--references", "sumo", "--routes", "1", "--max-steps", "40", "--traffic", "0", "--no-wandb"]
    assert main(args) == 0
    for variant in ("D",):
        assert (out / "ablation_runs" / "test" / f"{variant}_seed0" / "model.ckpt").is_file()
    table_dir = out / "closed_loop" / "test_short"
    summary = json.loads((table_dir / "summary.json").read_text())
    assert [r["agent"] for r in summary["rows"]] == ["D", "sumo"]
    doc = json.loads((table_dir / "D.json").read_text())
    assert doc["_checkpoint"]["records"][0]["meta"]["steps"] == 40
    assert "rgb_front" in doc["sensors"] and "lidar" in doc["sensors"]
    sumo = json.loads((table_dir / "sumo.json").read_text())["_checkpoint"]["records"][0]
    assert sumo["scores"]["score_route"] > 0.0  # SUMO's driver moved within 2 s

    def no_training(*args: object, **kwargs: object) -> None:
        raise AssertionError("a saved run was trained again")

    monkeypatch.setattr(ablations, "train_and_evaluate", no_training)
    assert main(args) == 0  # the saved runs are reused, not retrained
    again = json.loads((table_dir / "summary.json").read_text())
    assert [r["DS"] for r in again["rows"]] == [r["DS"] for r in summary["rows"]]

    assert main([*args, "--perception-period", "2"]) == 0  # the same saved run, its network every 2nd step
    slow_rows = json.loads((out / "closed_loop" / "test_short_p2" / "setup.json").read_text())["rows"]
    assert slow_rows["D"]["perception_period"] == 2 and "perception_period" not in slow_rows["sumo"]
    assert json.loads((out / "closed_loop" / "test_short_p2" / "D.json").read_text())["_checkpoint"]["records"]


def test_a_perception_period_below_one_is_refused_before_any_training(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["--profile", "test", "--data", str(tmp_path), "--perception-period", "0"]) == 2
    assert "--perception-period: expected at least 1, got 0" in capsys.readouterr().err


def test_seeds_and_periods_get_their_own_table_folder() -> None:
    from sweeps.closed_loop import table_dir

    out = Path("r")
    assert table_dir(out, "cpu-e4", "short", 0, 1) == Path("r/closed_loop/cpu-e4_short")
    assert table_dir(out, "cpu-e4", "short", 2, 4) == Path("r/closed_loop/cpu-e4_short_seed2_p4")
    assert table_dir(out, "test", "xml:/x/routes_town05.xml", 1, 1) == Path("r/closed_loop/test_routes_town05_seed1")
