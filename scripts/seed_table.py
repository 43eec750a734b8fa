"""Closed-loop rows over traffic seeds: mean ± spread of each agent's DS, RC, IS and infractions per km.

Reads the ``summary.json`` of each ``lfp evaluate --out`` folder given (one per seed, the same rows in each) and
writes one Markdown table: per agent the mean over seeds and, after ±, the sample standard deviation over the
seeds' route-mean values (not the per-route spread ``lfp evaluate`` prints).

    python scripts/seed_table.py results/cpu3/closed_loop_short_seed{0,1,2} --title "..." --out FILE.md
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

from lfp_lightning.core.atomic import atomic_write_text

COLUMNS = ("DS", "RC", "IS", "Ped/km", "Veh/km", "Red/km", "Off-lane/km", "Dev/km", "Timeout/km", "Blocked/km")


def seed_rows(folders: list[Path]) -> dict[str, dict[str, list[float]]]:
    """``{agent: {column: [value per seed]}}`` in the order the first folder lists its agents."""
    rows: dict[str, dict[str, list[float]]] = {}
    for folder in folders:
        summary = json.loads((folder / "summary.json").read_text())
        for row in summary["rows"]:
            values = rows.setdefault(row["agent"], {c: [] for c in (*COLUMNS, "routes")})
            for column in (*COLUMNS, "routes"):
                value = row.get(column)
                values[column].append(float("nan") if value is None else float(value))
    return rows


def table(rows: dict[str, dict[str, list[float]]], seeds: int) -> str:
    head = "| Agent | seeds | " + " | ".join(COLUMNS) + " | routes/seed |"
    lines = [head, "|" + "---|" * (len(COLUMNS) + 3)]
    for agent, values in rows.items():
        cells = []
        for column in COLUMNS:
            series = values[column]
            mean = statistics.fmean(series)
            spread = statistics.stdev(series) if len(series) > 1 else float("nan")
            digits = 3 if column == "IS" else (1 if column in ("DS", "RC") else 2)
            cells.append(f"{mean:.{digits}f} ± {spread:.{digits}f}" if len(series) > 1 else f"{mean:.{digits}f}")
        routes = "/".join(str(int(v)) for v in values["routes"])
        lines.append(f"| {agent} | {len(values['DS'])} of {seeds} | " + " | ".join(cells) + f" | {routes} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("folders", nargs="+", type=Path, help="lfp evaluate --out folders, one per seed")
    parser.add_argument("--title", default="Closed loop over traffic seeds")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    rows = seed_rows(args.folders)
    names = ", ".join(str(f) for f in args.folders)
    text = (f"# {args.title}\n\n{table(rows, len(args.folders))}\nMean ± sample standard deviation over the "
            f"seeds' suite means. Sources: {names}.\n")  # fmt: skip
    atomic_write_text(args.out, text)
    print(text)


if __name__ == "__main__":
    main()
