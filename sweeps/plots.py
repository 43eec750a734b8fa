"""Optuna's plots of a study as PNG files (``optuna.visualization.matplotlib``).

``save_study_plots(study, out_dir)`` writes, where the study allows them:

* ``history.png`` — optimisation history (first objective for multi-objective);
* ``importances.png`` — hyper-parameter importances (needs ≥2 completed
  trials and ≥2 varied parameters);
* ``parallel_coordinate.png`` — parallel coordinates of parameters vs value;
* ``intermediate_values.png`` — the reported validation curves (pruning);
* ``pareto_front.png`` — for multi-objective studies.

It returns ``{name: path}`` for the files written and ``{name: reason}`` for
each plot it skipped (too few trials, nothing varied), so nothing is skipped
silently. Files are written atomically.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import optuna
from optuna.trial import TrialState
from optuna.visualization import matplotlib as optuna_plots

from lfp_lightning.core.atomic import atomic_write

__all__ = ["save_study_plots"]


def _save(ax: Any, path: Path) -> None:
    figure = ax.figure if hasattr(ax, "figure") else ax.flat[0].figure
    figure.set_size_inches(9, 6)
    figure.tight_layout()
    try:
        atomic_write(path, lambda handle: figure.savefig(handle, dpi=100, format="png"))
    finally:
        import matplotlib.pyplot as plt

        plt.close(figure)


def save_study_plots(study: optuna.Study, out_dir: str | os.PathLike[str]) -> tuple[dict[str, Path], dict[str, str]]:
    """Write the study's plots under ``out_dir``; return (written paths, skipped reasons)."""
    out = Path(out_dir)
    complete = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    multi = len(study.directions) > 1
    names = study.metric_names or [f"objective {i}" for i in range(len(study.directions))]
    varied = {name for t in complete for name in t.params if len({str(u.params.get(name)) for u in complete}) > 1}
    with_reports = [t for t in study.get_trials(deepcopy=False) if t.intermediate_values]

    first: Callable[[optuna.trial.FrozenTrial], float] | None = (lambda t: t.values[0]) if multi else None
    plots: dict[str, tuple[Callable[[], Any], str | None]] = {
        "history": (
            lambda: optuna_plots.plot_optimization_history(study, target=first, target_name=names[0]),
            None if complete else "no completed trial",
        ),
        "importances": (
            lambda: optuna_plots.plot_param_importances(study, target=first, target_name=names[0]),
            None if len(complete) >= 2 and len(varied) >= 2 else "needs ≥2 completed trials and ≥2 varied parameters",
        ),
        "parallel_coordinate": (
            lambda: optuna_plots.plot_parallel_coordinate(study, target=first, target_name=names[0]),
            None if len(complete) >= 2 and varied else "needs ≥2 completed trials with a varied parameter",
        ),
        "intermediate_values": (
            lambda: optuna_plots.plot_intermediate_values(study),
            None if with_reports and not multi else "no intermediate values reported",
        ),
    }
    if multi:
        plots["pareto_front"] = (
            lambda: optuna_plots.plot_pareto_front(study, target_names=names),
            None if complete else "no completed trial",
        )
    written: dict[str, Path] = {}
    skipped: dict[str, str] = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        for name, (draw, reason) in plots.items():
            if reason is not None:
                skipped[name] = reason
                continue
            path = out / f"{name}.png"
            _save(draw(), path)
            written[name] = path
    return written, skipped
