"""Optuna studies over LFP's loss weights, its ablation variants, or accuracy vs latency.

``python -m sweeps.loss_sweep [--trials N] [--workers W] [--storage URL] [--study NAME] ...``

Search spaces (``--search``):

* ``loss`` (default) — the eight weights γ δ ε ε' ζ η θ ι of paper Sec. III-F,
  each log-uniform in ``[w/s, w·s]`` around the paper's 3:2:1:3:4:5:1:0.1
  (``--spread s``, default 4); the paper's weights are the first trial.
  TPE sampler (multivariate, constant liar for parallel workers), median
  pruning on the validation DS proxy through
  ``optuna_integration.PyTorchLightningPruningCallback``.
* ``variant`` — the ablation variants A–D (× ``--seeds``) with
  ``BruteForceSampler``: every combination once, then the study stops
  (no pruning: each variant is trained to the end).

The objective is the validation ``DS_proxy`` of the last epoch (maximised).
``--multi-objective`` adds the network's median forward latency in ms
(``LatencyCallback``, minimised); the Pareto front is written to
``pareto_front.json`` and plotted (no pruning: Optuna cannot prune
multi-objective studies).

Storage: a journal file ``<out>/<study>.journal`` by default (many workers on
one machine), or any SQLAlchemy URL for many machines (see ``sweeps.storage``).
The study is loaded if it exists, so rerunning a stopped sweep resumes it:
``--trials N`` is the number of finished (complete or pruned) trials the
study should hold, and a rerun runs only the missing ones. ``--workers W``
starts W worker processes on the same storage (each with its own sampler
seed); together they may finish up to W−1 trials beyond N. A worker that
died mid-trial leaves a RUNNING trial; the next worker marks it FAIL and
re-queues its parameters.

Outputs under ``<out>/<study>/``: ``runs/trial_NNNN/`` (CSV logs), ``wandb/``
(offline runs, grouped by study, named ``<variant>-trialNNNN``),
``trials.csv``, ``best.json`` or ``pareto_front.json``, ``plots/*.png``.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import os
import subprocess
import sys
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import optuna
from optuna.samplers import BaseSampler, BruteForceSampler, TPESampler
from optuna.study import MaxTrialsCallback
from optuna.trial import TrialState

from lfp_lightning.core.atomic import atomic_write_text
from lfp_lightning.variants import VARIANTS
from sweeps.profiles import PAPER_LOSS_WEIGHTS, PROFILES, Profile, get_profile
from sweeps.storage import claim_trial, fail_dead_trials, is_journal_url, open_storage

# torch, Lightning and the model are imported where a trial trains, so that workers and tools start fast

__all__ = [
    "FINISHED",
    "SweepConfig",
    "TrialObjective",
    "main",
    "open_study",
    "run_worker",
    "suggest_loss_weights",
    "write_summary",
]

FINISHED = (TrialState.COMPLETE, TrialState.PRUNED)
SEARCHES = ("loss", "variant")


@dataclass
class SweepConfig:
    """Everything a sweep worker needs (the CLI fills it)."""

    study: str
    storage: str
    data_dir: Path
    out_dir: Path
    profile: Profile
    search: str = "loss"
    variant: str = "D"
    seeds: int = 1
    spread: float = 4.0
    multi_objective: bool = False
    monitor: str = "val_DS_proxy"
    latency_key: str = "val_latency_ms"
    use_wandb: bool = True
    sampler_seed: int = 0
    train_seed: int = 0
    max_retry: int = 2
    catch: tuple[type[Exception], ...] = field(default=(RuntimeError, ValueError))

    def __post_init__(self) -> None:
        if self.search not in SEARCHES:
            raise ValueError(f"search: expected one of {SEARCHES}, got {self.search!r}")
        if self.variant not in VARIANTS:
            raise ValueError(f"variant: expected one of {list(VARIANTS)}, got {self.variant!r}")
        if not (math.isfinite(self.spread) and self.spread > 1.0):
            raise ValueError(f"spread: expected a factor > 1, got {self.spread}")
        if self.seeds < 1:
            raise ValueError(f"seeds: expected >= 1, got {self.seeds}")

    @property
    def study_dir(self) -> Path:
        return self.out_dir / self.study

    @property
    def directions(self) -> list[Literal["maximize", "minimize"]]:
        return ["maximize", "minimize"] if self.multi_objective else ["maximize"]

    @property
    def metric_names(self) -> list[str]:
        return ["DS_proxy", "latency_ms"] if self.multi_objective else ["DS_proxy"]

    def grid_size(self) -> int | None:
        return len(VARIANTS) * self.seeds if self.search == "variant" else None


def suggest_loss_weights(trial: optuna.trial.Trial, spread: float = 4.0) -> dict[str, float]:
    """The eight LFPLoss weights, each log-uniform in ``[w/spread, w*spread]`` around the paper's ``w``."""
    return {name: trial.suggest_float(name, w / spread, w * spread, log=True) for name, w in PAPER_LOSS_WEIGHTS.items()}


def _sampler(config: SweepConfig, worker_index: int, history: int = 0) -> BaseSampler:
    """The worker's sampler, seeded by (sampler seed, worker, trials already in the study): a worker started
    again on a study that has trials does not redraw the random start-up parameters of the first one."""
    seed = int(np.random.SeedSequence([config.sampler_seed, worker_index, history]).generate_state(1)[0])
    if config.search == "variant":
        return BruteForceSampler(seed=seed)
    return TPESampler(seed=seed, multivariate=True, constant_liar=True, n_startup_trials=4)


def _pruner(config: SweepConfig) -> optuna.pruners.BasePruner:
    if config.multi_objective or config.search == "variant":  # every variant must be trained to the end
        return optuna.pruners.NopPruner()
    return optuna.pruners.MedianPruner(n_startup_trials=2, n_warmup_steps=0)


def open_study(config: SweepConfig, worker_index: int = 0) -> optuna.Study:
    """Create the study or load it (``load_if_exists``); refuse one made with other directions or search."""
    study = optuna.create_study(
        storage=open_storage(config.storage, max_retry=config.max_retry),
        study_name=config.study,
        sampler=_sampler(config, worker_index),
        pruner=_pruner(config),
        directions=config.directions,
        load_if_exists=True,
    )
    study.sampler = _sampler(config, worker_index, len(study.get_trials(deepcopy=False)))
    found = [d.name.lower() for d in study.directions]
    if found != config.directions:
        raise ValueError(
            f"study {config.study!r} in {config.storage} has directions {found}, this sweep needs {config.directions}; "
            "use another --study name"
        )
    search = study.user_attrs.get("search")
    if search is None:
        study.set_user_attr("search", config.search)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            study.set_metric_names(config.metric_names)
    elif search != config.search:
        raise ValueError(f"study {config.study!r} searches {search!r}, not {config.search!r}; use another --study")
    return study


def enqueue_paper_weights(study: optuna.Study) -> None:
    """Make the paper's weights the study's first trial (once)."""
    if not study.get_trials(deepcopy=False):
        study.enqueue_trial(dict(PAPER_LOSS_WEIGHTS), user_attrs={"baseline": "paper"}, skip_if_exists=True)


def prune_repeat(trial: optuna.trial.Trial) -> None:
    """``TrialPruned`` when a COMPLETE trial of the study already has this trial's parameters (a re-queued
    retry of a dead trial is FAIL, not COMPLETE, so it runs); the trial records ``repeat_of``."""
    for done in trial.study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)):
        if done.params and done.params == trial.params:
            message = f"trial {trial.number} repeats the parameters of COMPLETE trial {done.number}; pruned"
            print(f"sweeps: {message}", flush=True)
            trial.set_user_attr("repeat_of", done.number)
            raise optuna.TrialPruned(message)


class TrialObjective:
    """Train one variant with the trial's choices; return the validation DS proxy (and latency)."""

    def __init__(self, config: SweepConfig) -> None:
        self.config = config

    def __call__(self, trial: optuna.trial.Trial) -> float | tuple[float, float]:
        from lfp_lightning.callbacks import LatencyCallback
        from lfp_lightning.callbacks.pruning import pruning_callback
        from sweeps.loggers import finish_wandb, run_loggers
        from sweeps.training import RunSpec, finite, train_and_evaluate

        c = self.config
        if c.search == "variant":
            variant = str(trial.suggest_categorical("variant", list(VARIANTS)))
            seed = int(trial.suggest_categorical("seed", list(range(c.seeds))))
            weights = dict(PAPER_LOSS_WEIGHTS)
        else:
            variant, seed, weights = c.variant, c.train_seed, suggest_loss_weights(trial, c.spread)
            prune_repeat(trial)
        name = f"{variant}-trial{trial.number:04d}"
        spec = RunSpec(
            variant, c.profile, c.data_dir, c.study_dir / "runs" / f"trial_{trial.number:04d}", seed, weights
        )
        latency = LatencyCallback()
        callbacks: list[Any] = [latency]
        if not c.multi_objective and c.search == "loss":
            callbacks.append(pruning_callback(trial, c.monitor))
        config = {**spec.config(), "study": c.study, "trial": trial.number, "search": c.search}
        loggers = run_loggers(c.study_dir, group=c.study, name=name, config=config, use_wandb=c.use_wandb)
        try:
            result = train_and_evaluate(spec, callbacks, loggers)
        finally:
            finish_wandb()
        trial.set_user_attr("val_metrics", finite(result.val))
        trial.set_user_attr("seconds", round(result.seconds, 3))
        if c.monitor not in result.val:
            raise ValueError(f"objective {c.monitor!r} was not logged; validation values: {sorted(result.val)}")
        value = result.val[c.monitor]
        if not math.isfinite(value):
            raise ValueError(f"objective {c.monitor!r} is {value} (no scorable validation frame?)")
        if c.multi_objective:
            if c.latency_key not in latency.last:
                raise ValueError(f"latency {c.latency_key!r} was not measured; got {sorted(latency.last)}")
            return value, latency.last[c.latency_key]
        return value


def finished_count(study: optuna.Study) -> int:
    return len(study.get_trials(deepcopy=False, states=FINISHED))


def run_worker(
    config: SweepConfig,
    target_trials: int | None,
    worker_index: int = 0,
    objective: Callable[[optuna.trial.Trial], float | tuple[float, float]] | None = None,
) -> int:
    """Run trials until the study holds ``target_trials`` finished ones (None: the variant grid). Returns trials run.

    ``objective`` defaults to ``TrialObjective(config)`` (training runs); tests inject a cheap one.
    """
    study = open_study(config, worker_index)
    dead = fail_dead_trials(study, max_retry=config.max_retry)
    if dead:
        print(f"sweeps: marked dead trials {dead} as FAIL and re-queued them", flush=True)
    if config.search == "loss" and worker_index == 0:  # one queuer: two racing workers could both queue it
        enqueue_paper_weights(study)
    target = target_trials if target_trials is not None else config.grid_size()
    if target is None:
        raise ValueError("--trials is required for the loss search")
    missing = target - finished_count(study)
    if missing <= 0:
        return 0
    chosen = objective if objective is not None else TrialObjective(config)
    started: list[int] = []

    def claimed(trial: optuna.trial.Trial) -> float | tuple[float, float]:
        claim_trial(trial)  # so that a later worker can tell if this process died mid-trial
        started.append(trial.number)
        return chosen(trial)

    study.optimize(
        claimed,
        n_trials=missing,
        callbacks=[MaxTrialsCallback(target, states=FINISHED)],
        catch=config.catch,
        gc_after_trial=True,
    )
    return len(started)


def _trial_row(trial: optuna.trial.FrozenTrial, names: Sequence[str]) -> dict[str, Any]:
    row: dict[str, Any] = {"number": trial.number, "state": trial.state.name}
    for i, name in enumerate(names):
        row[name] = trial.values[i] if trial.values is not None else ""
    duration = trial.duration
    row["seconds"] = round(duration.total_seconds(), 3) if duration is not None else ""
    row.update({f"param_{k}": v for k, v in trial.params.items()})
    row["retry_of"] = trial.user_attrs.get("retry_of", "")
    row["worker_pid"] = (trial.user_attrs.get("worker") or {}).get("pid", "")
    return row


def write_summary(study: optuna.Study, out_dir: Path) -> dict[str, Any]:
    """``trials.csv``, ``best.json`` / ``pareto_front.json`` and ``plots/`` for ``study`` under ``out_dir``."""
    names = study.metric_names or [f"value_{i}" for i in range(len(study.directions))]
    trials = study.get_trials(deepcopy=False)
    rows = [_trial_row(t, names) for t in trials]
    columns: list[str] = []
    for row in rows:
        columns += [k for k in row if k not in columns]
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=columns or ["number"], restval="")
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_text(out_dir / "trials.csv", buffer.getvalue())
    complete = [t for t in trials if t.state == TrialState.COMPLETE]
    summary: dict[str, Any] = {
        "study": study.study_name,
        "states": {s.name: sum(t.state == s for t in trials) for s in TrialState},
    }
    if complete and len(study.directions) == 1:
        best = study.best_trial
        summary["best"] = {"number": best.number, names[0]: best.value, "params": best.params}
        atomic_write_text(out_dir / "best.json", json.dumps(summary["best"], indent=2) + "\n")
    elif complete:
        front = [
            {"number": t.number, **dict(zip(names, t.values, strict=True)), "params": t.params}
            for t in study.best_trials
        ]
        summary["pareto_front"] = front
        atomic_write_text(out_dir / "pareto_front.json", json.dumps(front, indent=2) + "\n")
    from sweeps.plots import save_study_plots

    written, skipped = save_study_plots(study, out_dir / "plots")
    summary["plots"] = {k: str(v) for k, v in written.items()}
    summary["plots_skipped"] = skipped
    return summary


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m sweeps.loss_sweep", description=__doc__.split("\n\n")[0] if __doc__ else None
    )
    parser.add_argument("--trials", type=int, default=None, help="finished trials the study should hold (loss: 20)")
    parser.add_argument("--workers", type=int, default=1, help="worker processes on the same storage (default 1)")
    parser.add_argument(
        "--storage", default=None, help="journal file path or SQLAlchemy URL (default: <out>/<study>.journal)"
    )
    parser.add_argument("--study", default=None, help="study name (default lfp-<search>[-latency])")
    parser.add_argument("--data", type=Path, default=None, help="format-v1 dataset (default: generate SimTown data)")
    parser.add_argument("--profile", choices=sorted(PROFILES), default="smoke", help="run sizes (default smoke)")
    parser.add_argument("--search", choices=SEARCHES, default="loss", help="loss weights or ablation variant")
    parser.add_argument("--multi-objective", action="store_true", help="DS proxy vs latency; save the Pareto front")
    parser.add_argument("--variant", choices=VARIANTS, default="D", help="variant trained in the loss search")
    parser.add_argument("--seeds", type=int, default=1, help="seeds per variant in the variant search")
    parser.add_argument("--spread", type=float, default=4.0, help="weights range over [w/spread, w*spread]")
    parser.add_argument("--out", type=Path, default=Path("results") / "sweeps", help="output folder")
    parser.add_argument("--sampler-seed", type=int, default=0, help="sampler seed (worker i adds i)")
    parser.add_argument("--no-wandb", action="store_true", help="CSV logging only")
    parser.add_argument("--worker-index", type=int, default=None, help=argparse.SUPPRESS)
    return parser


def _config(args: argparse.Namespace, data_dir: Path, storage: str, study: str) -> SweepConfig:
    return SweepConfig(
        study=study,
        storage=storage,
        data_dir=data_dir,
        out_dir=args.out,
        profile=get_profile(args.profile),
        search=args.search,
        variant=args.variant,
        seeds=args.seeds,
        spread=args.spread,
        multi_objective=args.multi_objective,
        use_wandb=not args.no_wandb,
        sampler_seed=args.sampler_seed,
    )


def _spawn_workers(argv: Sequence[str], args: argparse.Namespace, storage: str, data_dir: Path, study: str) -> int:
    base = [sys.executable, "-m", "sweeps.loss_sweep", *argv]
    base += ["--storage", storage, "--data", str(data_dir), "--study", study, "--out", str(args.out)]
    root = Path(__file__).resolve().parents[1]  # so that ``-m sweeps.loss_sweep`` imports in the children
    procs = [subprocess.Popen([*base, "--worker-index", str(i)], cwd=root) for i in range(args.workers)]
    codes = [p.wait() for p in procs]
    failed = [(i, c) for i, c in enumerate(codes) if c != 0]
    if failed:
        print(f"sweeps: workers {failed} (index, exit code) failed", file=sys.stderr)
    return 1 if failed else 0


def main(argv: Sequence[str] | None = None) -> int:
    """The command line; a user error (a bad value, a missing or corrupt file) is one line on stderr, exit 2."""
    from lfp_lightning.cli import run_command

    args = list(sys.argv[1:] if argv is None else argv)
    return run_command("loss_sweep", _main, args, prog="python -m sweeps.loss_sweep")


def _main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    if args.workers < 1:
        print(f"sweeps.loss_sweep: --workers: expected >= 1, got {args.workers}", file=sys.stderr)
        return 2
    if args.trials is not None and args.trials < 1:
        print(f"sweeps.loss_sweep: --trials: expected >= 1 finished trials, got {args.trials}", file=sys.stderr)
        return 2
    if not (math.isfinite(args.spread) and args.spread > 1.0):  # before any data is generated
        raise ValueError(f"--spread: expected a finite factor > 1, got {args.spread}")
    if args.seeds < 1:
        raise ValueError(f"--seeds: expected >= 1, got {args.seeds}")
    if args.trials is None and args.search == "loss":
        args.trials = 20
    study_name = args.study or f"lfp-{args.search}" + ("-latency" if args.multi_objective else "")
    args.out = args.out.resolve()
    storage = args.storage or str(args.out / f"{study_name}.journal")
    if is_journal_url(storage):
        storage = str(Path(storage.removeprefix("journal:")).expanduser().resolve())
    if args.workers > 1 and not is_journal_url(storage) and storage.startswith("sqlite"):
        print("sweeps: warning: SQLite locks under parallel writers; prefer the journal file or a server DB")
    from sweeps.data import ensure_dataset

    profile = get_profile(args.profile)
    data_dir = ensure_dataset(args.data, profile).resolve()
    config = _config(args, data_dir, storage, study_name)
    if args.worker_index is not None:
        ran = run_worker(config, args.trials, args.worker_index)
        print(f"sweeps: worker {args.worker_index} (pid {os.getpid()}) ran {ran} trials", flush=True)
        return 0
    code = 0
    if args.workers == 1:
        run_worker(config, args.trials)
    else:
        study = open_study(config)  # create it (and queue the baseline) once, before the workers race
        fail_dead_trials(study, max_retry=config.max_retry)
        if config.search == "loss":
            enqueue_paper_weights(study)
        code = _spawn_workers(argv, args, storage, data_dir, study_name)
    study = open_study(config)
    summary = write_summary(study, config.study_dir)
    print(json.dumps(summary, indent=2, default=str))
    return code


if __name__ == "__main__":
    raise SystemExit(main())
