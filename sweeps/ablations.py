"""Paper Table V on your data: the ablation variants (A–D and any registered one) × seeds, trained and tested.

``python -m sweeps.ablations [--profile smoke|cpu|full] [--seeds N] [--max-epochs E] [--data DIR]
[--drive short|long [--perception-period N] [--workers W]] [--out results]``

Every variant is trained with the same seeds on one dataset (generated once
for the profile when ``--data`` is not given), seed by seed: all variants'
seed 0, then seed 1, ... Each run is tested on the test split (SimTown: the
held-out town) with the weights at the end of training: lane-point L1 near,
far and in height (m), plan and existence F1, speed MAE (m/s) and signal
accuracy. Without ``--drive`` the last columns are the offline DS/RC/IS
*proxies* (``DrivingScoreProxy``, docs/metrics.md); with ``--drive SUITE``
each trained run is driven on that closed-loop suite (leaderboard scoring,
traffic seed = training seed) and the columns are its DS, RC and IS. Beside
the variants: the constant per-slot prior (``lfp baseline``, fitted on the
train split's labels; open loop, and driven like a network with ``--drive``),
and with ``--drive`` the SUMO driver and the route expert at each seed.
Written under ``--out`` (``<stem>`` is ``ablations_<profile>``):

* ``<stem>_runs.csv`` — one row per run, every test metric;
* ``<stem>.csv`` — per row (variant or reference): mean, sample std and n;
* ``<stem>.md`` — Table V's layout (ID, CLM, CQF, LFE, metrics as mean ± std);
* ``<stem>.png`` — grouped bars with std error bars;
* ``ablation_runs/<profile>/<variant>_seed<k>/`` — logs, lane plots,
  ``result.json``, ``model.ckpt`` when kept, and ``closed_loop_<suite>[_p<N>]/``
  when driven; ``ablation_runs/<profile>/references/`` — the prior and the
  reference rows' drives. A run whose ``result.json`` exists is not trained
  again (``--force`` retrains it) and driving resumes route by route, so an
  interrupted ablation goes on where it stopped.

Logging: CSV always, wandb offline by default (group ``ablations-<profile>``,
runs named ``<variant>-seed<k>``).
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import shutil
import statistics
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lfp_lightning.callbacks import (
    FusionWeightCallback,
    LanePlotCallback,
    LatencyCallback,
    LidarFeatureCountCallback,
)
from lfp_lightning.closed_loop.runner.evaluation import (
    REFERENCE_AGENTS,
    AgentSpec,
    EvaluationSetup,
    RouteSource,
    load_rig,
)
from lfp_lightning.closed_loop.runner.report import finished_summary, run_and_report
from lfp_lightning.closed_loop.runner.runner import RunnerConfig
from lfp_lightning.core.atomic import atomic_write, atomic_write_text
from lfp_lightning.core.folder_lock import hold_folder
from lfp_lightning.data import read_dataset_info
from lfp_lightning.training.baseline import ConstantPrior
from lfp_lightning.training.baseline import score as score_prior
from lfp_lightning.variants import PAPER_MODULES, VARIANTS, get_variant
from sweeps.data import ensure_dataset
from sweeps.loggers import finish_wandb, run_loggers
from sweeps.profiles import PROFILES, Profile, get_profile, with_budget
from sweeps.training import RunSpec, dataset_splits, train_and_evaluate

__all__ = [
    "TABLE_METRICS",
    "Column",
    "aggregate",
    "main",
    "plot_ablation",
    "render_markdown",
    "run_ablation",
    "run_dir_of",
    "run_one",
    "table_values",
]

# the paper's closed-loop numbers (CARLA Town05 Long), for reference only
PAPER_TABLE_V: dict[str, tuple[float, float, float]] = {
    "A": (17.4, 54.4, 0.46),
    "B": (50.2, 87.0, 0.57),
    "C": (78.3, 96.2, 0.81),
    "D": (91.1, 99.6, 0.92),
}


@dataclass(frozen=True)
class Column:
    """One metric column of the table: its key, header, display scale, decimals and direction."""

    key: str
    header: str
    scale: float
    decimals: int
    higher_is_better: bool


# held-out test split (``LFPModule``'s ``test_*`` values, docs/metrics.md)
OPEN_LOOP_COLUMNS: tuple[Column, ...] = (
    Column("lane_l1_near", "L1 near (m) ↓", 1.0, 2, False),
    Column("lane_l1_far", "L1 far (m) ↓", 1.0, 2, False),
    Column("lane_l1_z", "L1 z (m) ↓", 1.0, 3, False),
    Column("f1_plan", "plan F1 ↑", 1.0, 3, True),
    Column("f1_existence", "exist. F1 ↑", 1.0, 3, True),
    Column("speed_mae", "speed MAE (m/s) ↓", 1.0, 2, False),
    Column("signal_acc", "signal acc. ↑", 1.0, 3, True),
)
# offline DS/RC/IS proxies (``DrivingScoreProxy``): the table's last columns when the runs are not driven
PROXY_COLUMNS: tuple[Column, ...] = (
    Column("DS_proxy", "DS proxy (%) ↑", 100.0, 1, True),
    Column("RC_proxy", "RC proxy (%) ↑", 100.0, 1, True),
    Column("IS_proxy", "IS proxy ↑", 1.0, 2, True),
)
# closed loop (leaderboard scoring, ``--drive SUITE``): ``table_rows``' DS and RC (%) and IS
CLOSED_LOOP_COLUMNS: tuple[Column, ...] = (
    Column("DS", "DS ↑", 1.0, 1, True),
    Column("RC", "RC ↑", 1.0, 1, True),
    Column("IS", "IS ↑", 1.0, 2, True),
)
TABLE_METRICS: tuple[Column, ...] = OPEN_LOOP_COLUMNS + PROXY_COLUMNS


def table_columns(driven: bool) -> tuple[Column, ...]:
    """The table's columns: the open-loop ones, then the closed-loop scores (``driven``) or their proxies."""
    return OPEN_LOOP_COLUMNS + (CLOSED_LOOP_COLUMNS if driven else PROXY_COLUMNS)


def _number(value: Any) -> float:
    return math.nan if value is None else float(value)


def table_values(
    test_metrics: Mapping[str, float | None], closed_loop: Mapping[str, Any] | None = None
) -> dict[str, float]:
    """The table's metrics of one run: its ``test_*`` values and, when driven, its closed-loop DS, RC and IS.

    A metric with nothing to score (e.g. lane L1 when no predicted lane exists) is NaN (``None`` in JSON).
    """
    get = {k.removeprefix("test_"): _number(v) for k, v in test_metrics.items()}
    missing = [c.key for c in TABLE_METRICS if c.key not in get]
    if missing:
        raise ValueError(f"test metrics lack {missing}; got {sorted(test_metrics)}")
    values = {c.key: get[c.key] for c in TABLE_METRICS}
    if closed_loop is not None:
        values.update(closed_loop_values(closed_loop))
    return values


def closed_loop_values(row: Mapping[str, Any]) -> dict[str, float]:
    """DS, RC, IS of one closed-loop table row (``summary.json``'s ``rows``; ``ValueError`` if one is missing)."""
    missing = [c.key for c in CLOSED_LOOP_COLUMNS if c.key not in row]
    if missing:
        raise ValueError(f"closed-loop row {row.get('agent')!r} lacks {missing}")
    return {c.key: _number(row[c.key]) for c in CLOSED_LOOP_COLUMNS}


def _json_numbers(values: Mapping[str, float]) -> dict[str, float | None]:
    return {k: (v if math.isfinite(v) else None) for k, v in values.items()}


Summary = dict[str, dict[str, tuple[float, float, int]]]


def summarise(groups: Mapping[str, Sequence[Mapping[str, float]]]) -> Summary:
    """``{row: {metric: (mean, sample std or nan for one value, n)}}`` over each row's values (NaN left out)."""
    result: Summary = {}
    for name, rows in groups.items():
        stats = {}
        for key in dict.fromkeys(k for r in rows for k in r):
            xs = [r[key] for r in rows if key in r and math.isfinite(r[key])]
            mean = statistics.fmean(xs) if xs else math.nan
            std = statistics.stdev(xs) if len(xs) >= 2 else math.nan
            stats[key] = (mean, std, len(xs))
        result[name] = stats
    return result


def aggregate(runs: Sequence[Mapping[str, Any]]) -> Summary:
    """``summarise`` of the runs' table values, one row per variant (sorted)."""
    by_variant: dict[str, list[dict[str, float]]] = {}
    for run in runs:
        by_variant.setdefault(run["variant"], []).append(table_values(run["test"], run.get("closed_loop")))
    return summarise({v: by_variant[v] for v in sorted(by_variant)})


def _cell(stats: Mapping[str, tuple[float, float, int]], seeds: int, column: Column) -> str:
    """``mean ± std`` in display units; ``(n=k)`` when only k of the seeds had something to score."""
    mean, std, n = stats.get(column.key, (math.nan, math.nan, 0))
    if not math.isfinite(mean):
        return "n/a" if column.key in stats else "—"
    text = f"{mean * column.scale:.{column.decimals}f}"
    text += f" ± {std * column.scale:.{column.decimals}f}" if math.isfinite(std) else ""
    return text + (f" (n={n})" if n < seeds else "")


def render_markdown(
    summary: Summary,
    header: str,
    columns: Sequence[Column] = TABLE_METRICS,
    references: Summary | None = None,
) -> str:
    """Table V's layout in Markdown: one row per variant, then the ``references`` rows (no modules; ``—``
    where a reference has no such metric), then the paper's closed-loop numbers for reference."""
    mark = {True: "✓", False: "✗"}
    lines = [header, ""]
    head = ["ID", *PAPER_MODULES, *(c.header for c in columns), "seeds"]
    lines += ["| " + " | ".join(head) + " |", "|" + "|".join([":-:"] * len(head)) + "|"]
    rows = [(variant, stats, True) for variant, stats in summary.items()]
    rows += [(name, stats, False) for name, stats in (references or {}).items()]
    for name, stats, is_variant in rows:
        seeds = max((n for _, _, n in stats.values()), default=0)
        cells = [_cell(stats, seeds, c) for c in columns]
        if is_variant:
            keeps = get_variant(name).keeps
            row = [f"**{name}**" if name == "D" else name, *(mark[m in keeps] for m in PAPER_MODULES)]
        else:
            row = [name, *("—" for _ in PAPER_MODULES)]
        lines.append("| " + " | ".join([*row, *cells, str(seeds)]) + " |")
    lines += [
        "",
        "For reference, the paper's Table V (closed loop, CARLA Town05 Long):",
        "",
        "| ID | DS ↑ | RC ↑ | IS ↑ |",
        "|:-:|:-:|:-:|:-:|",
    ]
    lines += [f"| {v} | {ds} | {rc} | {is_} |" for v, (ds, rc, is_) in PAPER_TABLE_V.items()]
    return "\n".join(lines) + "\n"


def plot_ablation(
    summary: Summary, path: Path, columns: Sequence[Column] = TABLE_METRICS, references: Summary | None = None
) -> None:
    """Grouped bar plot: one panel per metric, one bar per variant (then per reference row), std error bars."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    rows = {**summary, **(references or {})}
    registered = list(VARIANTS)
    fig = Figure(figsize=(2.4 * len(columns), 3.4), dpi=100)
    FigureCanvasAgg(fig)
    colours = ["tab:gray", "tab:orange", "tab:purple", "tab:green"]
    others = ["tab:blue", "tab:cyan", "tab:olive", "tab:brown"]

    def colour(name: str) -> str:
        if name in summary:
            return colours[registered.index(name) % len(colours)]
        return others[list(references or {}).index(name) % len(others)]

    for i, column in enumerate(columns):
        ax = fig.add_subplot(1, len(columns), i + 1)
        shown = [n for n in rows if math.isfinite(rows[n].get(column.key, (math.nan,))[0])]
        means = [rows[n][column.key][0] * column.scale for n in shown]
        stds = [rows[n][column.key][1] * column.scale for n in shown]
        errors = [s if math.isfinite(s) else 0.0 for s in stds]
        ax.bar(range(len(shown)), means, yerr=errors, capsize=3, color=[colour(n) for n in shown])
        ax.set_xticks(range(len(shown)), [n if n in summary else n.split()[0] for n in shown], rotation=60)
        ax.set_title(column.header, fontsize=8)
        ax.tick_params(labelsize=7)
    fig.tight_layout()
    atomic_write(path, lambda handle: fig.savefig(handle, format="png"))


def _csv_text(rows: Sequence[Mapping[str, Any]]) -> str:
    columns: list[str] = []
    for row in rows:
        columns += [k for k in row if k not in columns]
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=columns, restval="")
    writer.writeheader()
    writer.writerows(rows)
    return buffer.getvalue()


def run_dir_of(out: Path, profile: Profile, variant: str, seed: int) -> Path:
    """Where run (variant, seed) of ``profile`` keeps its logs, ``result.json`` and ``model.ckpt``."""
    return out / "ablation_runs" / profile.name / f"{variant}_seed{seed}"


@dataclass(frozen=True)
class DriveSpec:
    """Closed-loop driving of every run once it is trained (``--drive SUITE``), and of the reference rows.

    Each run is driven on ``suite`` of the held-out town at the traffic seed equal to its training seed; the
    variants (and the constant prior) run their network every ``perception_period`` 20 Hz steps.
    """

    suite: str = "short"
    perception_period: int = 1
    workers: int = 1
    references: tuple[str, ...] = ("sumo", "expert")
    traffic: float = 10.0  # background vehicles per lane-km
    routes: int | None = None  # only the first N routes of the suite
    max_steps: int | None = None  # stop each route after this many steps
    device: str = "cpu"  # where the driven networks run

    def __post_init__(self) -> None:
        if self.suite not in ("short", "long"):
            raise ValueError(f"--drive: expected short or long, got {self.suite!r}")
        if self.perception_period < 1 or self.workers < 1:
            raise ValueError(
                f"--perception-period and --workers: expected >= 1, got {self.perception_period}, {self.workers}"
            )
        unknown = [r for r in self.references if r not in REFERENCE_AGENTS]
        if unknown:
            raise ValueError(f"--references: unknown {unknown}; known: {sorted(REFERENCE_AGENTS)}")

    @property
    def folder(self) -> str:
        """Name of the folder a run's closed-loop results go to."""
        every = self.perception_period
        return f"closed_loop_{self.suite}" + ("" if every == 1 else f"_p{every}")

    def setup(self, seed: int, data_dir: Path) -> EvaluationSetup:
        """The closed-loop setup at traffic seed ``seed`` with the dataset's sensor rig."""
        return EvaluationSetup(
            RouteSource(self.suite, None, self.routes),
            RunnerConfig(seed=seed, vehicles_per_lane_km=self.traffic, max_steps=self.max_steps),
            rig=str(data_dir),
        )

    def finished(self, names: Sequence[str], seed: int, data_dir: Path, out: Path) -> dict[str, Any] | None:
        """``{row name: table row}`` when ``out`` already scores every route for ``names`` in this setup, else
        None (files only: a run driven in an earlier session needs no checkpoint)."""
        summary = finished_summary(self.setup(seed, data_dir), names, out)
        return None if summary is None else {row["agent"]: row for row in summary["rows"]}

    def drive(self, rows: Sequence[AgentSpec], seed: int, data_dir: Path, out: Path, title: str) -> dict[str, Any]:
        """Drive ``rows`` (resuming what ``out`` already holds for the same setup); ``{row name: table row}``."""
        setup = self.setup(seed, data_dir)
        report = run_and_report(setup, rows, out, self.workers, title, load_rig(str(data_dir)), resume=True)
        return {row["agent"]: row for row in report["rows"]}


REFERENCE_NAMES = {"sumo": "SUMO driver", "expert": "route expert", "brake": "always brake", "prior": "constant prior"}


def run_one(
    variant: str,
    seed: int,
    profile: Profile,
    data_dir: Path,
    out: Path,
    use_wandb: bool,
    force: bool,
    save_checkpoint: bool = False,
    drive: DriveSpec | None = None,
) -> dict[str, Any]:
    """Train + test one (variant, seed), or load its earlier ``result.json``; with ``drive``, then drive it.

    With ``save_checkpoint`` (implied by ``drive``) the trained module is kept as ``model.ckpt`` in the run
    folder (written before ``result.json``); an earlier run without one is trained again, unless it has been
    driven to the end already. A driven run's closed-loop results go to ``<run folder>/<drive.folder>/``
    (resumed route by route) and its table row to the returned record's ``closed_loop``.
    """
    save_checkpoint = save_checkpoint or drive is not None
    run_dir = run_dir_of(out, profile, variant, seed)
    result_file = run_dir / "result.json"
    checkpoint = run_dir / "model.ckpt"
    driven = drive.finished([variant], seed, data_dir, run_dir / drive.folder) if drive is not None else None
    if result_file.is_file() and not force and (checkpoint.is_file() or not save_checkpoint or driven):
        record: dict[str, Any] = dict(json.loads(result_file.read_text()))
    else:
        record = _train_one(variant, seed, profile, data_dir, run_dir, use_wandb, save_checkpoint)
        if drive is not None:  # scores of an earlier checkpoint of this run must not be resumed
            shutil.rmtree(run_dir / drive.folder, ignore_errors=True)
            driven = None
    if drive is not None:
        if driven is None:
            period = drive.perception_period
            row = AgentSpec(variant, "lfp", checkpoint=str(checkpoint), device=drive.device, perception_period=period)
            title = (
                f"Closed loop: variant {variant}, seed {seed}, profile {profile.name}, suite {drive.suite}, "
                f"network every {drive.perception_period} step(s)"
            )
            driven = drive.drive([row], seed, data_dir, run_dir / drive.folder, title)
        record["closed_loop"] = driven[variant]
    return record


def _train_one(
    variant: str, seed: int, profile: Profile, data_dir: Path, run_dir: Path, use_wandb: bool, save_checkpoint: bool
) -> dict[str, Any]:
    """Train and test one run; write and return its ``result.json`` record."""
    checkpoint = run_dir / "model.ckpt"
    spec = RunSpec(variant, profile, data_dir, run_dir, seed, checkpoint=checkpoint if save_checkpoint else None)
    name = f"{variant}-seed{seed}"
    loggers = run_loggers(
        run_dir, group=f"ablations-{profile.name}", name=name, config=spec.config(), use_wandb=use_wandb
    )
    callbacks = [
        LatencyCallback(),
        LidarFeatureCountCallback(),
        FusionWeightCallback(),  # test_fusion_alpha[_slot<k>], test_fusion_beta in result.json
        LanePlotCallback(every_n_batches=10**9, out_dir=run_dir / "lane_plots"),  # the first batch of each epoch
    ]
    try:
        result = train_and_evaluate(spec, callbacks, loggers, test=True)
    finally:
        finish_wandb()
    record: dict[str, Any] = {
        "variant": variant,
        "seed": seed,
        "profile": profile.name,
        "seconds": round(result.seconds, 2),
        "val": _json_numbers(result.val),
        "test": _json_numbers(result.test),
    }
    table_values(record["test"])  # fail here, not at the end, if a metric is missing
    atomic_write_text(run_dir / "result.json", json.dumps(record, indent=2) + "\n")
    return record


def fitted_prior(data_dir: Path, folder: Path) -> tuple[Path, dict[str, float | None]]:
    """The constant per-slot prior of the dataset's train split (``lfp baseline``) and its ``test_*`` metrics,
    kept in ``folder`` as ``prior.npz`` and ``prior_test.json`` (made once; both depend on the data only)."""
    prior_file, metrics_file = folder / "prior.npz", folder / "prior_test.json"
    if not (prior_file.is_file() and metrics_file.is_file()):
        splits = dataset_splits(read_dataset_info(data_dir))
        prior = ConstantPrior.fit(data_dir, splits["train"])
        prior.save(prior_file)
        metrics = {f"test_{k}": v for k, v in score_prior(prior, data_dir, splits["test"]).items()}
        atomic_write_text(metrics_file, json.dumps(_json_numbers(metrics), indent=2) + "\n")
    return prior_file, dict(json.loads(metrics_file.read_text()))


def reference_values(
    profile: Profile, data_dir: Path, out: Path, seed: int, drive: DriveSpec | None
) -> dict[str, dict[str, float]]:
    """The reference rows' table values at ``seed``: the constant prior's open-loop metrics (the same at every
    seed) and, with ``drive``, the closed-loop DS/RC/IS of the prior and of ``drive.references`` at that
    traffic seed (driven once, into ``<out>/ablation_runs/<profile>/references/seed<k>_<drive.folder>/``)."""
    folder = out / "ablation_runs" / profile.name / "references"
    prior_file, prior_test = fitted_prior(data_dir, folder)
    prior_open = table_values(prior_test)
    if drive is None:
        return {REFERENCE_NAMES["prior"]: prior_open}
    specs = [AgentSpec(kind, kind) for kind in drive.references]
    specs.append(AgentSpec("prior", "prior", checkpoint=str(prior_file), perception_period=drive.perception_period))
    title = f"Closed loop: reference rows, seed {seed}, suite {drive.suite}"
    table_dir = folder / f"seed{seed}_{drive.folder}"
    rows = drive.finished([s.name for s in specs], seed, data_dir, table_dir)
    rows = rows or drive.drive(specs, seed, data_dir, table_dir, title)
    values = {REFERENCE_NAMES[s.name]: closed_loop_values(rows[s.name]) for s in specs}
    values[REFERENCE_NAMES["prior"]].update(prior_open)
    return values


def run_ablation(
    profile: Profile,
    data_dir: Path,
    out: Path,
    seeds: int,
    variants: Sequence[str] | None = None,
    use_wandb: bool = True,
    force: bool = False,
    save_checkpoints: bool = False,
    drive: DriveSpec | None = None,
    stem: str = "ablations",
) -> dict[str, Any]:
    """All runs of ``variants`` (default: every registered one), seed by seed (every variant's seed 0 and that
    seed's reference rows first, so an interrupted ablation has whole seeds), optionally driven; then the CSVs,
    the Markdown table and the bar plot (``<out>/<stem>{_runs.csv,.csv,.md,.png}``); returns the summary and
    paths."""
    variants = list(VARIANTS) if variants is None else list(variants)
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown or seeds < 1:
        raise ValueError(f"variants must be among {list(VARIANTS)} and seeds >= 1; got {list(variants)}, {seeds}")
    start = time.perf_counter()
    runs = []
    reference_rows: dict[str, list[dict[str, float]]] = {}
    for seed in range(seeds):
        for variant in variants:
            record = run_one(variant, seed, profile, data_dir, out, use_wandb, force, save_checkpoints, drive)
            values = table_values(record["test"], record.get("closed_loop"))
            print(f"ablations: {variant} seed {seed}: {values} ({record['seconds']} s)", flush=True)
            runs.append(record)
        for name, values in reference_values(profile, data_dir, out, seed, drive).items():
            reference_rows.setdefault(name, []).append(values)
    runs.sort(key=lambda r: (variants.index(r["variant"]), r["seed"]))
    summary = aggregate(runs)
    references = summarise(reference_rows)
    columns = table_columns(drive is not None)
    run_rows = [
        {
            "variant": r["variant"],
            "seed": r["seed"],
            "seconds": r["seconds"],
            **table_values(r["test"], r.get("closed_loop")),
            **r["test"],
        }
        for r in runs
    ]
    table_rows = []
    for name, stats in {**summary, **references}.items():
        keeps = get_variant(name).keeps if name in summary else ()
        row: dict[str, Any] = {"row": name, **{m: (m in keeps) if name in summary else "" for m in PAPER_MODULES}}
        for column in columns:
            mean, std, n = stats.get(column.key, (math.nan, math.nan, 0))
            row.update({f"{column.key}_mean": mean, f"{column.key}_std": std, f"{column.key}_n": n})
        table_rows.append(row)
    files = {
        "runs_csv": out / f"{stem}_runs.csv",
        "csv": out / f"{stem}.csv",
        "markdown": out / f"{stem}.md",
        "plot": out / f"{stem}.png",
    }
    atomic_write_text(files["runs_csv"], _csv_text(run_rows))
    atomic_write_text(files["csv"], _csv_text(table_rows))
    driven = (
        f"Closed loop: the `{drive.suite}` suite of the held-out town, traffic seed = training seed, "
        f"networks every {drive.perception_period} of the 20 Hz steps; DS and RC in %."
        if drive is not None
        else "DS/RC/IS are the offline proxies of the test split (DS and RC in %), not closed-loop scores."
    )
    header = (
        f"# Ablation (paper Table V), profile `{profile.name}` ({profile.max_epochs} epochs a run), "
        f"{seeds} seed(s), data `{data_dir}`\n\n"
        "Mean ± sample std over seeds. Open loop: the test split (held-out town). " + driven + " "
        "CLM ✗: random lane priors; CQF ✗: equal-weight fusion; LFE ✗: camera only. "
        "n/a: nothing to score (e.g. no predicted lane exists). The constant prior (`lfp baseline`, fitted on the "
        "train split's labels) has one set of open-loop values, shown beside each seed's drive."
    )
    atomic_write_text(files["markdown"], render_markdown(summary, header, columns, references))
    plot_ablation(summary, files["plot"], columns, references)
    return {
        "summary": summary,
        "references": references,
        "files": files,
        "seconds": time.perf_counter() - start,
        "runs": runs,
    }


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m sweeps.ablations", description="Paper Table V: the variants")
    parser.add_argument("--profile", choices=sorted(PROFILES), default="smoke", help="run sizes (default smoke)")
    parser.add_argument("--seeds", type=int, default=None, help="seeds per variant (default: the profile's)")
    parser.add_argument("--max-epochs", type=int, default=None,
                        help="epochs a run (default: the profile's); runs go to <profile>-e<N>/")  # fmt: skip
    parser.add_argument("--data", type=Path, default=None, help="format-v1 dataset (default: generate SimTown data)")
    parser.add_argument("--out", type=Path, default=Path("results"), help="output folder (default results/)")
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS, help="variants to run")
    parser.add_argument("--no-wandb", action="store_true", help="CSV logging only")
    parser.add_argument("--force", action="store_true", help="redo runs that already have a result.json")
    parser.add_argument("--save-checkpoints", action="store_true", help="keep each run's model.ckpt (closed loop)")
    parser.add_argument(
        "--drive",
        choices=("short", "long"),
        default=None,
        help="drive every run closed loop on this suite once trained (implies --save-checkpoints)",
    )
    parser.add_argument(
        "--perception-period",
        type=int,
        default=1,
        metavar="N",
        help="with --drive: the networks run every N 20 Hz steps (default 1)",
    )
    parser.add_argument("--workers", type=int, default=1, help="with --drive: routes driven in parallel")
    parser.add_argument(
        "--references",
        nargs="*",
        default=["sumo", "expert"],
        choices=sorted(REFERENCE_AGENTS),
        help="with --drive: reference rows driven at each seed (the constant prior always is)",
    )
    parser.add_argument("--routes", type=int, default=None, help="with --drive: only the first N routes")
    parser.add_argument("--max-steps", type=int, default=None, help="with --drive: stop a route after N steps")
    parser.add_argument("--traffic", type=float, default=10.0, help="with --drive: background vehicles per lane-km")
    parser.add_argument("--device", default="cpu", help="with --drive: torch device of the driven networks")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """The command line; a user error (a bad value, a missing or corrupt file) is one line on stderr, exit 2."""
    from lfp_lightning.cli import run_command

    args = list(sys.argv[1:] if argv is None else argv)
    return run_command("ablations", _main, args, prog="python -m sweeps.ablations")


def _main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    base = get_profile(args.profile)
    seeds = args.seeds if args.seeds is not None else base.seeds
    if seeds < 1:  # before any data is generated
        print(f"sweeps.ablations: --seeds: expected >= 1, got {seeds}", file=sys.stderr)
        return 2
    profile = with_budget(base, args.max_epochs)
    drive = None
    if args.drive is not None:  # checked before any data is generated
        drive = DriveSpec(
            args.drive, args.perception_period, args.workers, tuple(args.references), args.traffic, args.routes,
            args.max_steps, args.device,
        )  # fmt: skip
    with hold_folder(args.out, "python -m sweeps.ablations"):  # one sweep per output folder
        data_dir = ensure_dataset(args.data, base)
        report = run_ablation(
            profile,
            data_dir,
            args.out,
            seeds,
            args.variants,
            not args.no_wandb,
            args.force,
            args.save_checkpoints,
            drive,
            stem=f"ablations_{base.name}",
        )
        print(report["files"]["markdown"].read_text())
        print(f"ablations: wrote {', '.join(str(p) for p in report['files'].values())} in {report['seconds']:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
