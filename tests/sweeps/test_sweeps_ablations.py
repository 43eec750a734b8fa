"""The ablation driver: Table V aggregation and layout, and a real (small) run that resumes."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
from sweeps.ablations import aggregate, render_markdown, run_ablation, run_dir_of, table_values
from sweeps.profiles import get_profile

from sweeps import ablations

KEYS = ("DS_proxy", "RC_proxy", "IS_proxy", "lane_l1", "f1_intersection", "f1_direction", "f1_occupancy", "f1_plan")


def _record(variant: str, seed: int, rng: np.random.Generator) -> dict:
    return {"variant": variant, "seed": seed, "test": {f"test_{k}": float(rng.uniform(0.1, 0.9)) for k in KEYS}}


def test_aggregate_matches_numpy_mean_and_sample_std() -> None:
    rng = np.random.default_rng(0)
    runs = [_record(v, s, rng) for v in "ABCD" for s in range(3)]
    summary = aggregate(runs)
    for variant in "ABCD":
        tests = [r["test"] for r in runs if r["variant"] == variant]
        ds = np.array([t["test_DS_proxy"] for t in tests])
        f1 = np.array([np.mean([t[f"test_{a}"] for a in KEYS[4:]]) for t in tests])
        mean, std, n = summary[variant]["DS_proxy"]
        assert (mean, std, n) == pytest.approx((ds.mean(), ds.std(ddof=1), 3))
        assert summary[variant]["attribute_f1"][:2] == pytest.approx((f1.mean(), f1.std(ddof=1)))


def test_undefined_metrics_stay_nan_and_render_as_na() -> None:
    rng = np.random.default_rng(1)
    run = _record("C", 0, rng)
    run["test"]["test_lane_l1"] = None  # no predicted lane: nothing to score
    run["test"]["test_f1_plan"] = None
    values = table_values(run["test"])
    assert math.isnan(values["lane_l1"])
    expected_f1 = np.mean([run["test"][f"test_{a}"] for a in ("f1_intersection", "f1_direction", "f1_occupancy")])
    assert values["attribute_f1"] == pytest.approx(expected_f1)
    text = render_markdown(aggregate([run]), "# t")
    row = next(line for line in text.splitlines() if line.startswith("| C |"))
    assert "n/a" in row and "±" not in row  # one seed: no std

    other = _record("C", 1, rng)
    text = render_markdown(aggregate([run, other]), "# t")
    row = next(line for line in text.splitlines() if line.startswith("| C |"))
    assert f"{other['test']['test_lane_l1']:.2f} (n=1)" in row  # the L1 of the one seed that had lanes


def test_table_layout_follows_paper_table_v() -> None:
    rng = np.random.default_rng(2)
    text = render_markdown(aggregate([_record(v, s, rng) for v in "ABCD" for s in range(2)]), "# t")
    ours = text.split("For reference")[0]
    rows = {line.split("|")[1].strip(): line for line in ours.splitlines() if line.startswith("| ")}
    assert rows["A"].split("|")[2:5] == [" ✗ ", " ✓ ", " ✓ "]
    assert rows["B"].split("|")[2:5] == [" ✓ ", " ✗ ", " ✓ "]
    assert rows["C"].split("|")[2:5] == [" ✓ ", " ✓ ", " ✗ "]
    assert rows["**D**"].split("|")[2:5] == [" ✓ ", " ✓ ", " ✓ "]
    assert "91.1" in text  # the paper's closed-loop numbers are quoted for reference


def test_missing_metric_is_a_clear_error() -> None:
    with pytest.raises(ValueError, match="lane_l1"):
        table_values({"test_DS_proxy": 0.5})


@pytest.mark.slow
def test_real_ablation_writes_table_and_resumes(
    three_town_data: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    data = three_town_data
    out = tmp_path / "results"
    report = run_ablation(get_profile("test"), data, out, seeds=2, variants=("C", "D"), use_wandb=False)
    for path in report["files"].values():
        assert path.is_file() and path.stat().st_size > 0
    with open(out / "ablations_runs.csv") as handle:
        rows = list(csv.DictReader(handle))
    assert [(r["variant"], r["seed"]) for r in rows] == [("C", "0"), ("C", "1"), ("D", "0"), ("D", "1")]
    for row in rows:
        assert 0.0 <= float(row["DS_proxy"]) <= 1.0
    result = json.loads((out / "ablation_runs" / "test" / "D_seed0" / "result.json").read_text())
    assert result["test"]["test_DS_proxy"] == pytest.approx(float(rows[2]["DS_proxy"]))
    markdown = (out / "ablations.md").read_text()
    assert "| C | ✓ | ✓ | ✗ |" in markdown and "| **D** | ✓ | ✓ | ✓ |" in markdown
    assert list((out / "ablation_runs" / "test" / "D_seed0" / "lane_plots").glob("*.png"))

    def no_training(*args: object, **kwargs: object) -> None:
        raise AssertionError("a finished run was trained again")

    monkeypatch.setattr(ablations, "train_and_evaluate", no_training)  # finished runs are loaded, not retrained
    again = run_ablation(get_profile("test"), data, out, seeds=2, variants=("C", "D"), use_wandb=False)
    for variant, stats in report["summary"].items():
        for metric, values in stats.items():
            assert again["summary"][variant][metric] == pytest.approx(values, nan_ok=True)


def test_bad_seed_count_is_refused_before_any_data_is_made(tmp_path: Path, capsys) -> None:
    from sweeps.ablations import main

    assert main(["--seeds", "0", "--data", str(tmp_path / "none"), "--out", str(tmp_path / "out")]) == 2
    assert "--seeds: expected >= 1, got 0" in capsys.readouterr().err
    assert not (tmp_path / "none").exists()


def test_a_per_run_budget_renames_the_runs_and_keeps_the_data() -> None:
    from sweeps.data import default_data_dir
    from sweeps.profiles import with_budget

    cpu = get_profile("cpu")
    short = with_budget(cpu, 3)
    assert (short.name, short.max_epochs, short.trainer_kwargs()["max_epochs"]) == ("cpu-e3", 3, 3)
    assert short.model == cpu.model and short.generate == cpu.generate and short.lr == cpu.lr
    assert with_budget(cpu, None) is cpu and with_budget(cpu, cpu.max_epochs) is cpu
    assert run_dir_of(Path("r"), short, "D", 1) == Path("r/ablation_runs/cpu-e3/D_seed1")
    assert default_data_dir(cpu) == Path("data/simtown-cpu")  # the sweeps pass the base profile for the data
    with pytest.raises(ValueError, match="--max-epochs: expected >= 1, got 0"):
        with_budget(cpu, 0)


def test_a_bad_budget_is_refused_before_any_data_is_made(tmp_path: Path, capsys) -> None:
    from sweeps.ablations import main

    assert main(["--max-epochs", "0", "--data", str(tmp_path / "none"), "--out", str(tmp_path / "out")]) == 2
    assert "--max-epochs: expected >= 1, got 0" in capsys.readouterr().err
    assert not (tmp_path / "none").exists()
