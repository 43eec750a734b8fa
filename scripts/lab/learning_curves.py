"""Learning curves of training runs against wall-clock minutes, from their CSVLogger ``metrics.csv`` files.

    python scripts/lab/learning_curves.py --run NAME=RUN_DIR [--run ...] --out docs/figures/training_cpu.png \
        [--csv results/cpu/learning_curves.csv] [--previous results/cpu/learning_curve.csv]

``RUN_DIR`` is a ``default_root_dir`` of ``configs/cpu.yaml`` (its ``logs/version_*/metrics.csv`` are read in
order, so a resumed run continues its curve). Plotted per validation epoch: lane-point L1 (m), plan F1 and the
planned path's lateral error 10 m ahead (m), against the ``wall_minutes`` the ``WallClockCallback`` logged.
``--previous`` adds the runs of a CSV this script wrote before (their run folders need not exist any more),
plotted and written first.
"""

from __future__ import annotations

import argparse
import csv
import io
import math
from pathlib import Path

PANELS = (
    ("val_lane_l1", "lane-point L1 (m)"),
    ("val_f1_plan", "plan F1"),
    ("val_plan_lat_10m", "path error at 10 m (m)"),
)
COLUMNS = ("epoch", "step", "wall_minutes", *(key for key, _ in PANELS), "val_lane_l1_near", "val_signal_acc")


def read_run(folder: Path) -> list[dict[str, float]]:
    """Validation rows (one per epoch) of every ``metrics.csv`` under ``folder/logs``, in version order."""
    rows: list[dict[str, float]] = []
    files = sorted((folder / "logs").glob("version_*/metrics.csv"), key=lambda p: int(p.parent.name.split("_")[1]))
    for path in files:
        for row in csv.DictReader(path.open()):
            if row.get("wall_minutes"):
                rows.append({key: float(row[key]) if row.get(key) else math.nan for key in COLUMNS})
    return rows


def read_previous(path: Path) -> dict[str, list[dict[str, float]]]:
    """The runs of a CSV written by ``--csv``: name -> rows, in file order."""
    runs: dict[str, list[dict[str, float]]] = {}
    for row in csv.DictReader(path.open()):
        runs.setdefault(row["run"], []).append({key: float(row[key]) for key in COLUMNS})
    return runs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--run", action="append", required=True, metavar="NAME=DIR")
    parser.add_argument("--out", type=Path, required=True, help="PNG to write")
    parser.add_argument("--csv", type=Path, help="also write the plotted values here")
    parser.add_argument("--previous", type=Path, help="a CSV of earlier runs written by --csv, plotted first")
    args = parser.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from lfp_lightning.core.atomic import atomic_write, atomic_write_text

    runs = read_previous(args.previous) if args.previous else {}
    for spec in args.run:
        name, _, folder = spec.partition("=")
        runs[name] = read_run(Path(folder))
    figure, axes = plt.subplots(1, len(PANELS), figsize=(5 * len(PANELS), 3.6))
    for axis, (key, label) in zip(axes, PANELS, strict=True):
        for name, rows in runs.items():
            axis.plot([r["wall_minutes"] for r in rows], [r[key] for r in rows], marker="o", label=name)
        axis.set_xlabel("training wall-clock (min, 2 CPU cores)")
        axis.set_ylabel(label)
        axis.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    figure.tight_layout()
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=110)
    atomic_write(args.out, lambda handle: handle.write(buffer.getvalue()))
    if args.csv:
        lines = [",".join(("run", *COLUMNS))]
        lines += [",".join((name, *(f"{r[c]:.6g}" for c in COLUMNS))) for name, rows in runs.items() for r in rows]
        atomic_write_text(args.csv, "\n".join(lines) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
