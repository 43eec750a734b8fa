"""Sweep workers on shared storage: parallel workers, a worker killed mid-trial, resume.

These tests run the real ``run_worker`` / ``open_study`` / storage code in
real worker processes, with a cheap objective injected instead of training
(training trials are covered by test_sweeps_study.py). The shared-storage
scenarios run against the journal file and against a real PostgreSQL server
(a throwaway cluster, ``postgres_helpers``; skipped with the reason where
none can be started).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from collections.abc import Iterator
from functools import partial
from pathlib import Path

import optuna
import pytest
from optuna.trial import TrialState
from sweeps.loss_sweep import FINISHED, SweepConfig, enqueue_paper_weights, open_study, run_worker
from sweeps.plots import save_study_plots
from sweeps.profiles import PAPER_LOSS_WEIGHTS, get_profile
from sweeps.storage import fail_dead_trials, open_storage

from paths import ROOT
from postgres_helpers import PostgresCluster, PostgresUnavailable, postgres_cluster

optuna.logging.set_verbosity(optuna.logging.WARNING)

# run with the repository root on PYTHONPATH (as pytest's pythonpath has it), so that ``import sweeps`` works
WORKER = textwrap.dedent(
    """
    import sys, time
    from pathlib import Path

    from sweeps.loss_sweep import SweepConfig, run_worker
    from sweeps.profiles import get_profile
    from sweeps.profiles import PAPER_LOSS_WEIGHTS

    storage, study, target, index, hang = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), sys.argv[5]
    barrier, n_workers = Path(sys.argv[6]), int(sys.argv[7])
    (barrier / f"ready_{index}").touch()
    while len(list(barrier.glob("ready_*"))) < n_workers:  # start together, so that both run trials
        time.sleep(0.05)
    config = SweepConfig(study=study, storage=storage, data_dir=Path("."), out_dir=Path("."),
                         profile=get_profile("test"), use_wandb=False, sampler_seed=0)

    def objective(trial):
        weights = {k: trial.suggest_float(k, w / 4, w * 4, log=True) for k, w in PAPER_LOSS_WEIGHTS.items()}
        if hang != "-":
            Path(hang).write_text(str(trial.number))
            time.sleep(120)  # killed here
        time.sleep(0.2)
        return sum(weights.values())

    run_worker(config, target, index, objective=objective)
    """
)


@pytest.fixture(scope="module")
def postgres() -> Iterator[PostgresCluster]:
    """A throwaway PostgreSQL server for this module's tests (each test gets its own database)."""
    try:
        with postgres_cluster() as cluster:
            yield cluster
    except PostgresUnavailable as error:
        pytest.skip(f"no PostgreSQL server: {error}")


@pytest.fixture(params=["journal", "postgresql"])
def shared_storage(request: pytest.FixtureRequest, tmp_path: Path) -> str:
    """A storage several worker processes share: a journal file (one machine) or a PostgreSQL database (many)."""
    if request.param == "journal":
        return str(tmp_path / "study.journal")
    return request.getfixturevalue("postgres").new_database()


@pytest.fixture(params=["sqlite", "postgresql"])
def rdb_storage(request: pytest.FixtureRequest, tmp_path: Path) -> str:
    """An SQLAlchemy URL (``RDBStorage``, with Optuna's heartbeat)."""
    pytest.importorskip("sqlalchemy")
    if request.param == "sqlite":
        return f"sqlite:///{tmp_path / 'study.db'}"
    return request.getfixturevalue("postgres").new_database()


def _config(storage: str, study: str = "s", **kw: object) -> SweepConfig:
    return SweepConfig(study=study, storage=storage, data_dir=Path("."), out_dir=Path("."),
                       profile=get_profile("test"), use_wandb=False, **kw)  # type: ignore[arg-type]  # fmt: skip


def _objective(trial: optuna.trial.Trial) -> float:
    return sum(trial.suggest_float(k, w / 4, w * 4, log=True) for k, w in PAPER_LOSS_WEIGHTS.items())


def _worker(
    tmp_path: Path, storage: str, study: str, target: int, index: int, hang: str = "-", n_workers: int = 1
) -> subprocess.Popen:
    script = tmp_path / "worker.py"
    script.write_text(WORKER)
    args = [sys.executable, str(script), storage, study, str(target), str(index), hang, str(tmp_path), str(n_workers)]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p)}
    return subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)


def _load(storage: str, study: str = "s") -> optuna.Study:
    return optuna.load_study(study_name=study, storage=open_storage(storage))


def test_two_workers_make_distinct_trials_none_lost(tmp_path: Path, shared_storage: str) -> None:
    storage = shared_storage
    enqueue_paper_weights(open_study(_config(storage)))  # the parent creates the study and queues the baseline,
    workers = [_worker(tmp_path, storage, "s", 6, i, n_workers=2) for i in range(2)]  # as main() does
    outputs = [w.communicate(timeout=180)[0] for w in workers]
    assert [w.returncode for w in workers] == [0, 0], outputs
    study = _load(storage)
    trials = study.get_trials()
    assert [t.number for t in trials] == list(range(len(trials)))  # no number missing or repeated
    assert all(t.state == TrialState.COMPLETE for t in trials)
    assert 6 <= len(trials) <= 7  # the target, plus at most workers-1 started while the last one finished
    pids = {t.user_attrs["worker"]["pid"] for t in trials}
    assert pids == {w.pid for w in workers}  # both workers ran trials
    params = [tuple(sorted(t.params.items())) for t in trials]
    assert len(set(params)) == len(params)  # distinct suggestions (the baseline is queued once)
    assert trials[0].params == pytest.approx(PAPER_LOSS_WEIGHTS)


def _wait_for(path: Path, proc: subprocess.Popen, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while not path.exists():
        if proc.poll() is not None:
            raise AssertionError(f"worker exited early:\n{proc.communicate()[0]}")
        if time.monotonic() > deadline:
            proc.kill()
            raise AssertionError("worker never started a trial")
        time.sleep(0.1)


def test_killed_worker_trial_is_failed_and_retried(tmp_path: Path, shared_storage: str) -> None:
    """Recovery on the same machine: the next worker sees the dead PID (RDB heartbeats are minutes here)."""
    storage = shared_storage
    open_study(_config(storage))
    marker = tmp_path / "started"
    victim = _worker(tmp_path, storage, "s", 3, 0, hang=str(marker))
    _wait_for(marker, victim)
    os.kill(victim.pid, signal.SIGKILL)
    victim.communicate(timeout=30)
    dead_number = int(marker.read_text())
    running = _load(storage).get_trials(states=(TrialState.RUNNING,))
    assert [t.number for t in running] == [dead_number]
    dead_params = running[0].params

    ran = run_worker(_config(storage), 3, objective=_objective)  # the next run continues the study

    study = _load(storage)
    by_number = {t.number: t for t in study.get_trials()}
    assert by_number[dead_number].state == TrialState.FAIL
    retried = [t for t in by_number.values() if t.user_attrs.get("retry_of") == dead_number]
    assert len(retried) == 1 and retried[0].state == TrialState.COMPLETE
    assert retried[0].params == pytest.approx(dead_params)
    assert len(study.get_trials(states=FINISHED)) == 3
    assert ran == 3
    assert fail_dead_trials(study) == []  # nothing left to recover


def test_running_trial_of_a_live_worker_is_left_alone(tmp_path: Path, shared_storage: str) -> None:
    storage = shared_storage
    open_study(_config(storage))
    marker = tmp_path / "started"
    worker = _worker(tmp_path, storage, "s", 1, 0, hang=str(marker))
    try:
        _wait_for(marker, worker)
        assert fail_dead_trials(_load(storage)) == []
        assert len(_load(storage).get_trials(states=(TrialState.RUNNING,))) == 1
    finally:
        worker.kill()
        worker.communicate(timeout=30)


def test_killed_rdb_worker_on_another_machine_is_failed_by_heartbeat_and_retried(
    tmp_path: Path, rdb_storage: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Recovery across machines: the dead worker's PID means nothing elsewhere, so only Optuna's heartbeat
    (``RDBStorage``) can fail its trial; the retry callback re-queues it with the same parameters."""
    import sweeps.loss_sweep
    import sweeps.storage

    url = rdb_storage
    open_study(_config(url))
    marker = tmp_path / "started"
    victim = _worker(tmp_path, url, "s", 2, 0, hang=str(marker))
    _wait_for(marker, victim)
    os.kill(victim.pid, signal.SIGKILL)
    victim.communicate(timeout=30)
    dead_number = int(marker.read_text())
    dead_params = _load(url).trials[dead_number].params
    # the recovering worker runs "on another machine" (fail_dead_trials leaves the trial alone) with short heartbeats
    monkeypatch.setattr(sweeps.storage.socket, "gethostname", lambda: "another-machine")
    monkeypatch.setattr(sweeps.loss_sweep, "open_storage", partial(open_storage, heartbeat_interval=1, grace_period=1))
    time.sleep(2.5)  # past the grace period since the victim's last heartbeat

    ran = run_worker(_config(url), 2, objective=_objective)

    study = _load(url)
    by_number = {t.number: t for t in study.get_trials()}
    assert by_number[dead_number].state == TrialState.FAIL
    retried = [t for t in by_number.values() if t.system_attrs.get("failed_trial") == dead_number]
    assert len(retried) == 1 and retried[0].state == TrialState.COMPLETE
    assert retried[0].params == pytest.approx(dead_params)
    assert retried[0].user_attrs["worker"]["pid"] == os.getpid()  # claimed again by the worker that ran it
    assert len(study.get_trials(states=FINISHED)) == 2
    assert ran == 2
    assert study.get_trials(states=(TrialState.RUNNING, TrialState.WAITING)) == []


def test_resume_runs_only_the_missing_trials(shared_storage: str) -> None:
    storage = shared_storage
    assert run_worker(_config(storage), 2, objective=_objective) == 2
    first = [(t.number, t.value) for t in _load(storage).get_trials()]
    assert run_worker(_config(storage), 2, objective=_objective) == 0  # already done
    assert run_worker(_config(storage), 3, objective=_objective) == 1
    trials = _load(storage).get_trials()
    assert [(t.number, t.value) for t in trials[:2]] == first
    assert len(trials) == 3


def test_study_with_other_directions_is_refused(tmp_path: Path) -> None:
    storage = str(tmp_path / "study.journal")
    open_study(_config(storage))
    with pytest.raises(ValueError, match="directions"):
        open_study(_config(storage, multi_objective=True))


def test_variant_search_brute_force_covers_the_grid_once(tmp_path: Path) -> None:
    storage = str(tmp_path / "study.journal")
    config = _config(storage, search="variant", seeds=2)

    def objective(trial: optuna.trial.Trial) -> float:
        variant = trial.suggest_categorical("variant", ["A", "B", "C", "D"])
        seed = trial.suggest_categorical("seed", [0, 1])
        return "ABCD".index(str(variant)) + 0.1 * int(seed)

    run_worker(config, None, objective=objective)
    trials = _load(storage).get_trials()
    combos = sorted((t.params["variant"], t.params["seed"]) for t in trials)
    assert combos == [(v, s) for v in "ABCD" for s in (0, 1)]
    assert run_worker(config, None, objective=objective) == 0


def test_study_plots_written_or_skipped_with_reason(tmp_path: Path) -> None:
    single = optuna.create_study(direction="maximize", sampler=optuna.samplers.RandomSampler(seed=0))
    for _ in range(5):
        trial = single.ask()
        value = _objective(trial)
        for step in range(3):
            trial.report(value * (step + 1) / 3, step)
        single.tell(trial, value)
    written, skipped = save_study_plots(single, tmp_path / "single")
    assert set(written) == {"history", "importances", "parallel_coordinate", "intermediate_values"}
    assert skipped == {}
    assert all(p.stat().st_size > 5000 for p in written.values())

    multi = optuna.create_study(directions=["maximize", "minimize"], sampler=optuna.samplers.RandomSampler(seed=0))
    multi.set_metric_names(["DS_proxy", "latency_ms"])
    multi.optimize(lambda t: (_objective(t), t.params["gamma"] * 10), n_trials=5)
    written, skipped = save_study_plots(multi, tmp_path / "multi")
    assert "pareto_front" in written and (tmp_path / "multi" / "pareto_front.png").stat().st_size > 5000
    assert "intermediate_values" in skipped

    empty = optuna.create_study()
    written, skipped = save_study_plots(empty, tmp_path / "empty")
    assert written == {} and set(skipped) >= {"history", "importances"}


def test_a_restarted_worker_does_not_redraw_completed_parameters(tmp_path: Path) -> None:
    """The same worker index started twice in turn on one study (as after a kill) must not repeat the start-up
    trials of the first run: the sampler is seeded by the study's history as well."""
    storage = str(tmp_path / "study.journal")
    config = _config(storage)
    run_worker(config, 3, 0, objective=_objective)
    run_worker(config, 6, 0, objective=_objective)  # a fresh sampler, as in a new process
    complete = _load(storage).get_trials(states=(TrialState.COMPLETE,))
    assert len(complete) == 6
    params = [tuple(sorted(t.params.items())) for t in complete]
    assert len(set(params)) == 6, "a restarted worker repeated completed parameters"


def test_an_exact_repeat_is_pruned_and_says_so(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from sweeps.loss_sweep import prune_repeat

    storage = str(tmp_path / "study.journal")
    study = open_study(_config(storage))
    weights = {k: w * 2 for k, w in PAPER_LOSS_WEIGHTS.items()}

    def objective(trial: optuna.trial.Trial) -> float:
        value = _objective(trial)
        prune_repeat(trial)
        return value

    study.enqueue_trial(weights)
    study.enqueue_trial(weights)
    study.optimize(objective, n_trials=2)
    states = [t.state for t in study.get_trials()]
    assert states == [TrialState.COMPLETE, TrialState.PRUNED]
    assert study.get_trials()[1].user_attrs["repeat_of"] == 0
    assert "trial 1 repeats the parameters of COMPLETE trial 0; pruned" in capsys.readouterr().out
