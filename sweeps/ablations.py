"""Paper Table V on your data: the ablation variants (A–D and any registered one) × seeds, trained and tested.

``python -m sweeps.ablations [--profile smoke|full] [--seeds N] [--data DIR] [--out results]``

Each (variant, seed) is trained on the train split, then tested on the test
split (SimTown: the held-out town) with the weights at the end of training.
The offline metrics stand in for the paper's closed-loop ones: DS/RC/IS
*proxies* (``DrivingScoreProxy``, docs/metrics.md), lane-point L1 (m) and
attribute F1 (mean F1 of intersection, direction, occupancy and plan).
Written under ``--out``:

* ``ablations_runs.csv`` — one row per run, every test metric;
* ``ablations.csv`` — per variant: mean and sample std over seeds;
* ``ablations.md`` — Table V's layout (ID, CLM, CQF, LFE, metrics as
  mean ± std; DS and RC in %, as in the paper);
* ``ablations.png`` — grouped bars with std error bars;
* ``ablation_runs/<profile>/<variant>_seed<k>/`` — logs, lane plots and
  ``result.json``. A run whose ``result.json`` exists is not redone
  (``--force`` redoes it), so an interrupted ablation resumes.

Logging: CSV always, wandb offline by default (group ``ablations-<profile>``,
runs named ``<variant>-seed<k>``).
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import statistics
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lfp_lightning.atomic import atomic_write, atomic_write_text
from lfp_lightning.callbacks import LanePlotCallback, LatencyCallback, LidarFeatureCountCallback
from lfp_lightning.variants import PAPER_MODULES, VARIANTS, get_variant
from sweeps.data import ensure_dataset
from sweeps.loggers import finish_wandb, run_loggers
from sweeps.profiles import PROFILES, Profile, get_profile, with_budget
from sweeps.training import RunSpec, train_and_evaluate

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

ATTRIBUTES = ("f1_intersection", "f1_direction", "f1_occupancy", "f1_plan")


@dataclass(frozen=True)
class Column:
    """One metric column of the table: its key, header, display scale, decimals and direction."""

    key: str
    header: str
    scale: float
    decimals: int
    higher_is_better: bool


TABLE_METRICS: tuple[Column, ...] = (
    Column("DS_proxy", "DS proxy (%) ↑", 100.0, 1, True),
    Column("RC_proxy", "RC proxy (%) ↑", 100.0, 1, True),
    Column("IS_proxy", "IS proxy ↑", 1.0, 2, True),
    Column("lane_l1", "lane L1 (m) ↓", 1.0, 2, False),
    Column("attribute_f1", "attr. F1 ↑", 1.0, 2, True),
)


def table_values(test_metrics: Mapping[str, float | None]) -> dict[str, float]:
    """The table's metrics from one run's ``test_*`` values (attribute F1 = mean of the four F1s).

    A metric with nothing to score (e.g. lane L1 when no predicted lane exists) is NaN (``None`` in JSON);
    the attribute F1 is then the mean of the F1s that are defined.
    """
    get = {k.removeprefix("test_"): math.nan if v is None else float(v) for k, v in test_metrics.items()}
    missing = [k for k in ("DS_proxy", "RC_proxy", "IS_proxy", "lane_l1", *ATTRIBUTES) if k not in get]
    if missing:
        raise ValueError(f"test metrics lack {missing}; got {sorted(test_metrics)}")
    values = {c.key: get[c.key] for c in TABLE_METRICS if c.key != "attribute_f1"}
    f1s = [get[a] for a in ATTRIBUTES if math.isfinite(get[a])]
    values["attribute_f1"] = statistics.fmean(f1s) if f1s else math.nan
    return values


def _json_numbers(values: Mapping[str, float]) -> dict[str, float | None]:
    return {k: (v if math.isfinite(v) else None) for k, v in values.items()}


def aggregate(runs: Sequence[Mapping[str, Any]]) -> dict[str, dict[str, tuple[float, float, int]]]:
    """``{variant: {metric: (mean, sample std or nan for one seed, n)}}`` over the runs' table values."""
    by_variant: dict[str, list[dict[str, float]]] = {}
    for run in runs:
        by_variant.setdefault(run["variant"], []).append(table_values(run["test"]))
    result: dict[str, dict[str, tuple[float, float, int]]] = {}
    for variant in sorted(by_variant):
        rows = by_variant[variant]
        stats = {}
        for column in TABLE_METRICS:
            xs = [r[column.key] for r in rows if math.isfinite(r[column.key])]
            mean = statistics.fmean(xs) if xs else math.nan
            std = statistics.stdev(xs) if len(xs) >= 2 else math.nan
            stats[column.key] = (mean, std, len(xs))
        result[variant] = stats
    return result


def _cell(mean: float, std: float, n: int, seeds: int, column: Column) -> str:
    """``mean ± std`` in display units; ``(n=k)`` when only k of the seeds had something to score."""
    if not math.isfinite(mean):
        return "n/a"
    text = f"{mean * column.scale:.{column.decimals}f}"
    text += f" ± {std * column.scale:.{column.decimals}f}" if math.isfinite(std) else ""
    return text + (f" (n={n})" if n < seeds else "")


def render_markdown(summary: Mapping[str, Mapping[str, tuple[float, float, int]]], header: str) -> str:
    """Table V's layout in Markdown, plus the paper's closed-loop numbers for reference."""
    mark = {True: "✓", False: "✗"}
    lines = [header, ""]
    head = ["ID", *PAPER_MODULES, *(c.header for c in TABLE_METRICS), "seeds"]
    lines += ["| " + " | ".join(head) + " |", "|" + "|".join([":-:"] * len(head)) + "|"]
    for variant, stats in summary.items():
        keeps = get_variant(variant).keeps
        seeds = max(n for _, _, n in stats.values())
        cells = [_cell(*stats[c.key], seeds, c) for c in TABLE_METRICS]
        row = [f"**{variant}**" if variant == "D" else variant, *(mark[m in keeps] for m in PAPER_MODULES)]
        lines.append("| " + " | ".join([*row, *cells, str(seeds)]) + " |")
    lines += [
        "",
        "For reference, the paper's Table V (closed loop, CARLA Town05 Long; not comparable with the offline proxies):",
        "",
        "| ID | DS ↑ | RC ↑ | IS ↑ |",
        "|:-:|:-:|:-:|:-:|",
    ]
    lines += [f"| {v} | {ds} | {rc} | {is_} |" for v, (ds, rc, is_) in PAPER_TABLE_V.items()]
    return "\n".join(lines) + "\n"


def plot_ablation(summary: Mapping[str, Mapping[str, tuple[float, float, int]]], path: Path) -> None:
    """Grouped bar plot: one panel per metric, one bar per variant, std error bars."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    variants, registered = list(summary), list(VARIANTS)
    fig = Figure(figsize=(2.6 * len(TABLE_METRICS), 3.2), dpi=100)
    FigureCanvasAgg(fig)
    colours = ["tab:gray", "tab:orange", "tab:purple", "tab:green"]
    for i, column in enumerate(TABLE_METRICS):
        ax = fig.add_subplot(1, len(TABLE_METRICS), i + 1)
        means = [summary[v][column.key][0] * column.scale for v in variants]
        stds = [summary[v][column.key][1] * column.scale for v in variants]
        errors = [s if math.isfinite(s) else 0.0 for s in stds]
        ax.bar(variants, [m if math.isfinite(m) else 0.0 for m in means], yerr=errors, capsize=3,
               color=[colours[registered.index(v) % len(colours)] for v in variants])  # fmt: skip
        ax.set_title(column.header, fontsize=9)
        ax.tick_params(labelsize=8)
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


def run_one(
    variant: str,
    seed: int,
    profile: Profile,
    data_dir: Path,
    out: Path,
    use_wandb: bool,
    force: bool,
    save_checkpoint: bool = False,
) -> dict[str, Any]:
    """Train + test one (variant, seed), or load its earlier ``result.json``.

    With ``save_checkpoint`` the trained module is kept as ``model.ckpt`` in the run folder (written before
    ``result.json``); an earlier run without one is trained again.
    """
    run_dir = run_dir_of(out, profile, variant, seed)
    result_file = run_dir / "result.json"
    checkpoint = run_dir / "model.ckpt"
    if result_file.is_file() and not force and (checkpoint.is_file() or not save_checkpoint):
        return dict(json.loads(result_file.read_text()))
    spec = RunSpec(variant, profile, data_dir, run_dir, seed, checkpoint=checkpoint if save_checkpoint else None)
    name = f"{variant}-seed{seed}"
    loggers = run_loggers(
        run_dir, group=f"ablations-{profile.name}", name=name, config=spec.config(), use_wandb=use_wandb
    )
    callbacks = [
        LatencyCallback(),
        LidarFeatureCountCallback(),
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
    atomic_write_text(result_file, json.dumps(record, indent=2) + "\n")
    return record


def run_ablation(
    profile: Profile,
    data_dir: Path,
    out: Path,
    seeds: int,
    variants: Sequence[str] | None = None,
    use_wandb: bool = True,
    force: bool = False,
    save_checkpoints: bool = False,
) -> dict[str, Any]:
    """All runs of ``variants`` (default: every registered one), then the CSVs, Markdown table and bar plot;
    returns the summary and file paths."""
    variants = list(VARIANTS) if variants is None else list(variants)
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown or seeds < 1:
        raise ValueError(f"variants must be among {list(VARIANTS)} and seeds >= 1; got {list(variants)}, {seeds}")
    start = time.perf_counter()
    runs = []
    for variant in variants:
        for seed in range(seeds):
            record = run_one(variant, seed, profile, data_dir, out, use_wandb, force, save_checkpoints)
            print(
                f"ablations: {variant} seed {seed}: {table_values(record['test'])} ({record['seconds']} s)", flush=True
            )
            runs.append(record)
    summary = aggregate(runs)
    run_rows = [
        {"variant": r["variant"], "seed": r["seed"], "seconds": r["seconds"], **table_values(r["test"]), **r["test"]}
        for r in runs
    ]
    table_rows = []
    for variant, stats in summary.items():
        keeps = get_variant(variant).keeps
        row: dict[str, Any] = {"variant": variant, **{m: m in keeps for m in PAPER_MODULES}}
        for column in TABLE_METRICS:
            mean, std, n = stats[column.key]
            row.update({f"{column.key}_mean": mean, f"{column.key}_std": std, "n_seeds": n})
        table_rows.append(row)
    files = {
        "runs_csv": out / "ablations_runs.csv",
        "csv": out / "ablations.csv",
        "markdown": out / "ablations.md",
        "plot": out / "ablations.png",
    }
    atomic_write_text(files["runs_csv"], _csv_text(run_rows))
    atomic_write_text(files["csv"], _csv_text(table_rows))
    header = (
        f"# Ablation (paper Table V), profile `{profile.name}`, {seeds} seed(s), data `{data_dir}`\n\n"
        "Offline test-split proxies (mean ± sample std over seeds), not closed-loop scores. "
        "CLM ✗: random lane priors; CQF ✗: equal-weight fusion; LFE ✗: camera only. "
        "n/a: nothing to score (e.g. no predicted lane exists, so no lane pair for L1/F1)."
    )
    atomic_write_text(files["markdown"], render_markdown(summary, header))
    plot_ablation(summary, files["plot"])
    return {"summary": summary, "files": files, "seconds": time.perf_counter() - start, "runs": runs}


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
    data_dir = ensure_dataset(args.data, base)
    report = run_ablation(
        profile, data_dir, args.out, seeds, args.variants, not args.no_wandb, args.force, args.save_checkpoints
    )
    print((args.out / "ablations.md").read_text())
    print(f"ablations: wrote {', '.join(str(p) for p in report['files'].values())} in {report['seconds']:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
