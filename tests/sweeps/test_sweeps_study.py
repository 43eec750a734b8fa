"""Sweep studies with real training trials (profile ``test``: a network smaller than tiny, tiny synthetic data)."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import optuna
import pytest
from optuna.trial import TrialState
from sweeps.profiles import PAPER_LOSS_WEIGHTS
from sweeps.storage import open_storage

from lfp_lightning.variants import VARIANTS
from sweeps import loss_sweep


@pytest.fixture
def offline_wandb(monkeypatch: pytest.MonkeyPatch) -> None:
    """No API key, no mode set: the sweep must default to offline."""
    for name in ("WANDB_API_KEY", "WANDB_MODE", "WANDB_BASE_URL", "WANDB_PROJECT"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("WANDB_SILENT", "true")


def _load(out: Path, study: str) -> optuna.Study:
    return optuna.load_study(study_name=study, storage=open_storage(str(out / f"{study}.journal")))


def _args(data: Path, out: Path, *extra: str) -> list[str]:
    return ["--profile", "test", "--data", str(data), "--out", str(out), *extra]


def test_one_trial_objective_is_the_logged_validation_ds_proxy(three_town_data: Path, tmp_path: Path) -> None:
    assert loss_sweep.main(_args(three_town_data, tmp_path, "--trials", "1", "--study", "one", "--no-wandb")) == 0
    (trial,) = _load(tmp_path, "one").get_trials()
    assert trial.state == TrialState.COMPLETE
    assert trial.params == pytest.approx(PAPER_LOSS_WEIGHTS)  # the paper's weights come first
    # read the value back from the trial's CSV log, an independent record of what was logged
    with open(tmp_path / "one" / "csv" / "D-trial0000" / "metrics.csv") as handle:
        rows = [r for r in csv.DictReader(handle) if r.get("val_DS_proxy")]
    assert trial.value == pytest.approx(float(rows[-1]["val_DS_proxy"]), rel=1e-6)
    assert 0.0 <= trial.value <= 1.0
    assert (tmp_path / "one" / "trials.csv").is_file() and (tmp_path / "one" / "best.json").is_file()


@pytest.mark.slow
def test_two_trial_study_completes_and_resumes_to_a_third(
    three_town_data: Path, tmp_path: Path, offline_wandb: None
) -> None:
    assert loss_sweep.main(_args(three_town_data, tmp_path, "--trials", "2", "--study", "s")) == 0
    first = _load(tmp_path, "s").get_trials()
    assert [t.state for t in first] == [TrialState.COMPLETE] * 2
    assert first[0].params == pytest.approx(PAPER_LOSS_WEIGHTS)
    assert first[1].params != first[0].params
    for trial in first:
        assert trial.value == pytest.approx(trial.user_attrs["val_metrics"]["val_DS_proxy"])
    runs = sorted((tmp_path / "s" / "wandb").glob("offline-run-*"))
    assert len(runs) == 2 and all(list(r.glob("run-*.wandb")) for r in runs)
    record = next(runs[0].glob("run-*.wandb")).read_bytes()  # the offline run's transaction log
    for text in (b"D-trial0000", b"loss_weights", b"val_DS_proxy"):  # run name, config, logged metric
        assert text in record

    assert loss_sweep.main(_args(three_town_data, tmp_path, "--trials", "3", "--study", "s")) == 0
    again = _load(tmp_path, "s").get_trials()
    assert len(again) == 3 and again[2].state in loss_sweep.FINISHED  # the median pruner may stop the third
    assert [(t.number, t.value, t.params) for t in again[:2]] == [(t.number, t.value, t.params) for t in first]
    assert len(list((tmp_path / "s" / "wandb").glob("offline-run-*"))) == 3
    with open(tmp_path / "s" / "trials.csv") as handle:
        assert [int(r["number"]) for r in csv.DictReader(handle)] == [0, 1, 2]
    assert (tmp_path / "s" / "plots" / "history.png").stat().st_size > 5000
    assert (tmp_path / "s" / "plots" / "parallel_coordinate.png").is_file()


@pytest.mark.slow
def test_cli_two_workers_share_the_journal(three_town_data: Path, tmp_path: Path) -> None:
    args = _args(three_town_data, tmp_path, "--trials", "4", "--workers", "2", "--study", "par", "--no-wandb")
    assert loss_sweep.main(args) == 0
    trials = _load(tmp_path, "par").get_trials()
    finished = [t for t in trials if t.state in loss_sweep.FINISHED]
    assert 4 <= len(finished) <= 5
    assert [t.number for t in trials] == list(range(len(trials)))
    assert len({t.user_attrs["worker"]["pid"] for t in trials}) == 2


@pytest.mark.slow
def test_multi_objective_saves_the_pareto_front(three_town_data: Path, tmp_path: Path) -> None:
    args = _args(three_town_data, tmp_path, "--trials", "2", "--multi-objective", "--study", "mo", "--no-wandb")
    assert loss_sweep.main(args) == 0
    study = _load(tmp_path, "mo")
    assert study.metric_names == ["DS_proxy", "latency_ms"]
    for trial in study.get_trials():
        ds, latency = trial.values
        assert 0.0 <= ds <= 1.0 and latency > 0.0
    front = json.loads((tmp_path / "mo" / "pareto_front.json").read_text())
    assert {p["number"] for p in front} == {t.number for t in study.best_trials}
    assert (tmp_path / "mo" / "plots" / "pareto_front.png").stat().st_size > 5000


@pytest.mark.slow
def test_variant_study_trains_each_variant_once(three_town_data: Path, tmp_path: Path) -> None:
    args = _args(three_town_data, tmp_path, "--search", "variant", "--study", "abl", "--no-wandb")
    assert loss_sweep.main(args) == 0
    trials = _load(tmp_path, "abl").get_trials()
    assert sorted(t.params["variant"] for t in trials) == list(VARIANTS)
    assert all(t.state == TrialState.COMPLETE and math.isfinite(t.value) for t in trials)
