"""The ablation driver: Table V aggregation and layout, and a real (small) run that resumes."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
from sweeps.ablations import (
    DriveSpec,
    aggregate,
    render_markdown,
    run_ablation,
    run_dir_of,
    summarise,
    table_columns,
    table_values,
)
from sweeps.profiles import get_profile

from sweeps import ablations

KEYS = (
    "lane_l1_near", "lane_l1_far", "lane_l1_z", "f1_plan", "f1_existence", "speed_mae", "signal_acc",
    "DS_proxy", "RC_proxy", "IS_proxy",
)  # fmt: skip


def _record(variant: str, seed: int, rng: np.random.Generator) -> dict:
    return {"variant": variant, "seed": seed, "test": {f"test_{k}": float(rng.uniform(0.1, 0.9)) for k in KEYS}}


def test_aggregate_matches_numpy_mean_and_sample_std() -> None:
    rng = np.random.default_rng(0)
    runs = [_record(v, s, rng) for v in "ABCD" for s in range(3)]
    for run in runs:
        run["closed_loop"] = {"agent": run["variant"], "DS": rng.uniform(0, 100), "RC": 50.0, "IS": 0.5}
    summary = aggregate(runs)
    for variant in "ABCD":
        mine = [r for r in runs if r["variant"] == variant]
        for key in KEYS:
            xs = np.array([r["test"][f"test_{key}"] for r in mine])
            assert summary[variant][key] == pytest.approx((xs.mean(), xs.std(ddof=1), 3))
        ds = np.array([r["closed_loop"]["DS"] for r in mine])
        assert summary[variant]["DS"] == pytest.approx((ds.mean(), ds.std(ddof=1), 3))


def test_undefined_metrics_stay_nan_and_render_as_na() -> None:
    rng = np.random.default_rng(1)
    run = _record("C", 0, rng)
    run["test"]["test_lane_l1_near"] = None  # no predicted lane: nothing to score
    values = table_values(run["test"])
    assert math.isnan(values["lane_l1_near"]) and values["f1_plan"] == run["test"]["test_f1_plan"]
    text = render_markdown(aggregate([run]), "# t")
    row = next(line for line in text.splitlines() if line.startswith("| C |"))
    assert "n/a" in row and "±" not in row  # one seed: no std

    other = _record("C", 1, rng)
    text = render_markdown(aggregate([run, other]), "# t")
    row = next(line for line in text.splitlines() if line.startswith("| C |"))
    assert f"{other['test']['test_lane_l1_near']:.2f} (n=1)" in row  # the L1 of the one seed that had lanes


def test_closed_loop_columns_and_reference_rows() -> None:
    rng = np.random.default_rng(3)
    runs = [_record("D", s, rng) for s in range(2)]
    for run, ds in zip(runs, (40.0, 60.0), strict=True):
        run["closed_loop"] = {"agent": "D", "DS": ds, "RC": 80.0, "IS": 0.5}
    references = summarise(
        {
            "SUMO driver": [{"DS": 98.0, "RC": 100.0, "IS": 0.98}, {"DS": 96.0, "RC": 100.0, "IS": 0.96}],
            "constant prior": [{"lane_l1_near": 4.5, "DS": 10.0, "RC": 20.0, "IS": 0.9}] * 2,
        }
    )
    text = render_markdown(aggregate(runs), "# t", table_columns(driven=True), references)
    head = next(line for line in text.splitlines() if line.startswith("| ID |"))
    assert "DS ↑" in head and "DS proxy" not in head
    rows = {line.split("|")[1].strip(): line.split("|")[2:-1] for line in text.split("For reference")[0].splitlines()
            if line.startswith("| ") and not line.startswith("| ID")}  # fmt: skip
    columns = [c.key for c in table_columns(driven=True)]
    assert rows["**D**"][3 + columns.index("DS")].strip() == f"50.0 ± {np.std([40, 60], ddof=1):.1f}"
    sumo = rows["SUMO driver"]
    assert [c.strip() for c in sumo[:3]] == ["—"] * 3  # no modules
    assert sumo[3 + columns.index("lane_l1_near")].strip() == "—"  # not an open-loop model
    assert sumo[3 + columns.index("DS")].strip() == "97.0 ± 1.4"
    assert rows["constant prior"][3 + columns.index("lane_l1_near")].strip() == "4.50 ± 0.00"
    with pytest.raises(ValueError, match="lacks \\['IS'\\]"):
        table_values(runs[0]["test"], {"agent": "D", "DS": 1.0, "RC": 1.0})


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
    with pytest.raises(ValueError, match="lane_l1_near"):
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
    with open(out / "ablations_runs.csv") as handle:  # run_ablation's default stem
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


def test_a_driven_ablation_scores_each_run_and_the_references_closed_loop(
    three_town_data: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "results"
    drive = DriveSpec("short", perception_period=2, references=("sumo",), traffic=0.0, routes=1, max_steps=30)
    kwargs = dict(variants=("D",), use_wandb=False, drive=drive, stem="ablations_test")
    report = run_ablation(get_profile("test"), three_town_data, out, seeds=1, **kwargs)  # type: ignore[arg-type]
    run_dir = out / "ablation_runs" / "test" / "D_seed0"
    driven = json.loads((run_dir / "closed_loop_short_p2" / "summary.json").read_text())["rows"]
    assert [r["agent"] for r in driven] == ["D"] and (run_dir / "model.ckpt").is_file()
    record = json.loads((run_dir / "closed_loop_short_p2" / "D.json").read_text())["_checkpoint"]["records"][0]
    assert record["meta"]["steps"] == 30
    assert report["summary"]["D"]["DS"][0] == pytest.approx(driven[0]["DS"])
    references = out / "ablation_runs" / "test" / "references"
    rows = json.loads((references / "seed0_closed_loop_short_p2" / "summary.json").read_text())["rows"]
    assert [r["agent"] for r in rows] == ["sumo", "prior"]
    assert report["references"]["SUMO driver"]["DS"][0] == pytest.approx(rows[0]["DS"])
    prior_test = json.loads((references / "prior_test.json").read_text())
    assert report["references"]["constant prior"]["lane_l1_near"][0] == pytest.approx(prior_test["test_lane_l1_near"])
    markdown = (out / "ablations_test.md").read_text()
    assert "| SUMO driver | — | — | — |" in markdown and "| constant prior | — | — | — |" in markdown
    assert "DS proxy" not in markdown and "network" in markdown
    with open(out / "ablations_test.csv") as handle:
        table = {row["row"]: row for row in csv.DictReader(handle)}
    assert float(table["D"]["DS_mean"]) == pytest.approx(driven[0]["DS"])

    def no_training(*args: object, **kwargs: object) -> None:
        raise AssertionError("a finished run was trained again")

    monkeypatch.setattr(ablations, "train_and_evaluate", no_training)
    from lfp_lightning.closed_loop.runner import report as closed_loop_report

    evaluate = closed_loop_report.evaluate

    def scored_routes_only(setup, specs, route_count, *args, finished=None, **kw):  # type: ignore[no-untyped-def]
        assert all(len((finished or {}).get(s.name, {})) == route_count for s in specs), "a route driven again"
        return evaluate(setup, specs, route_count, *args, finished=finished, **kw)

    monkeypatch.setattr(closed_loop_report, "evaluate", scored_routes_only)
    again = run_ablation(get_profile("test"), three_town_data, out, seeds=1, **kwargs)  # type: ignore[arg-type]
    assert again["summary"]["D"]["DS"] == report["summary"]["D"]["DS"]

    (run_dir / "model.ckpt").unlink()  # a later session: the results were kept, the checkpoint was not
    monkeypatch.setattr(closed_loop_report, "evaluate", no_training)
    later = run_ablation(get_profile("test"), three_town_data, out, seeds=1, **kwargs)  # type: ignore[arg-type]
    assert later["summary"] == report["summary"] and later["references"] == report["references"]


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


def test_a_bad_drive_is_refused_before_any_data_is_made(tmp_path: Path, capsys) -> None:
    from sweeps.ablations import main

    args = ["--drive", "short", "--perception-period", "0", "--data", str(tmp_path / "none")]
    assert main([*args, "--out", str(tmp_path / "out")]) == 2
    assert "--perception-period and --workers: expected >= 1, got 0, 1" in capsys.readouterr().err
    assert not (tmp_path / "none").exists()
