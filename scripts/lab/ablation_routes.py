"""Per-route view of a driven ablation (``sweeps.ablations --drive``): why the variants' DS differ.

    python scripts/lab/ablation_routes.py results/ablation_runs/cpu-e4 [--suite short] [--period 4] [--out FILE.md]

Reads each ``<variant>_seed<k>/closed_loop_<suite>[_p<N>]/<variant>.json`` and the reference rows of
``references/seed<k>_closed_loop_<suite>[_p<N>]/`` and writes Markdown: how each row's routes ended (status
counts), the paired per-route DS differences between variants (same route, same traffic seed: mean ± standard
error over the pairs, and how many pairs each side won), and the mean fusion weight α per lane slot that each
variant used on the test split (``result.json``'s ``test_fusion_alpha_slot<k>``; α is the LiDAR query's share).
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import re
import statistics
import sys
from collections import Counter
from pathlib import Path

from lfp_lightning.closed_loop.scoring.results import read_results
from lfp_lightning.closed_loop.scoring.score_types import RouteScore, RouteStatus
from lfp_lightning.core.atomic import atomic_write_text

RUN = re.compile(r"^(?P<variant>[A-Za-z0-9]+)_seed(?P<seed>\d+)$")


def folder_name(suite: str, period: int) -> str:
    return f"closed_loop_{suite}" + ("" if period == 1 else f"_p{period}")


def read_rows(root: Path, suite: str, period: int) -> dict[str, dict[int, list[RouteScore]]]:
    """``{row: {seed: scores in route order}}`` for every variant run and reference row found under ``root``."""
    rows: dict[str, dict[int, list[RouteScore]]] = {}
    folder = folder_name(suite, period)
    for run in sorted(root.iterdir()):
        match = RUN.match(run.name)
        results = run / folder / f"{match['variant']}.json" if match else None
        if match and results is not None and results.is_file():
            rows.setdefault(match["variant"], {})[int(match["seed"])] = read_results(results)
    for table in sorted((root / "references").glob(f"seed*_{folder}")):
        seed = int(table.name.split("_")[0].removeprefix("seed"))
        for results in sorted(table.glob("*.json")):
            if results.name not in ("setup.json", "summary.json"):
                rows.setdefault(results.stem, {})[seed] = read_results(results)
    return rows


def status_table(rows: dict[str, dict[int, list[RouteScore]]]) -> list[str]:
    statuses = [s.value for s in RouteStatus]
    labels = [s.removeprefix("Failed - Agent ") for s in statuses]
    lines = ["| row | seeds | routes | mean DS | " + " | ".join(labels) + " |", "|" + "---|" * (4 + len(statuses))]
    for name, by_seed in rows.items():
        scores = [s for seed in sorted(by_seed) for s in by_seed[seed]]
        counts = Counter(s.status.value for s in scores)
        mean = statistics.fmean(s.driving_score for s in scores)
        cells = [name, str(len(by_seed)), str(len(scores)), f"{mean:.1f}", *(str(counts[k]) for k in statuses)]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def paired_table(rows: dict[str, dict[int, list[RouteScore]]], variants: list[str]) -> list[str]:
    lines = ["| pair | pairs | mean ΔDS ± s.e. | first better | second better | equal |", "|---|---|---|---|---|---|"]
    for first, second in itertools.combinations(variants, 2):
        diffs = []
        for seed in sorted(set(rows[first]) & set(rows[second])):
            by_route = {s.route_id: s.driving_score for s in rows[second][seed]}
            diffs += [s.driving_score - by_route[s.route_id] for s in rows[first][seed] if s.route_id in by_route]
        if not diffs:
            continue
        sem = statistics.stdev(diffs) / math.sqrt(len(diffs)) if len(diffs) > 1 else math.nan
        wins = (sum(d > 0 for d in diffs), sum(d < 0 for d in diffs), sum(d == 0 for d in diffs))
        cells = [f"{first} − {second}", str(len(diffs)), f"{statistics.fmean(diffs):+.1f} ± {sem:.1f}", *map(str, wins)]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def fusion_table(root: Path, variants: list[str]) -> list[str]:
    values: dict[str, list[dict[str, float]]] = {}
    for variant in variants:
        for result in sorted(root.glob(f"{variant}_seed*/result.json")):
            test = json.loads(result.read_text())["test"]
            alphas = {k: v for k, v in test.items() if k.startswith("test_fusion_alpha_slot") and v is not None}
            if alphas:
                values.setdefault(variant, []).append(alphas)
    if not values:
        return ["(no run recorded its fusion weights)"]
    slots = sorted({k for runs in values.values() for r in runs for k in r}, key=lambda k: int(k.rsplit("slot", 1)[1]))
    lines = ["| variant | runs | " + " | ".join(f"α slot {k.rsplit('slot', 1)[1]}" for k in slots) + " |"]
    lines.append("|" + "---|" * (2 + len(slots)))
    for variant, runs in values.items():
        means = [statistics.fmean(r[k] for r in runs if k in r) for k in slots]
        lines.append(f"| {variant} | {len(runs)} | " + " | ".join(f"{m:.3f}" for m in means) + " |")
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("root", type=Path, help="ablation_runs/<profile> folder of a driven ablation")
    parser.add_argument("--suite", default="short")
    parser.add_argument("--period", type=int, default=4, help="the drives' perception period")
    parser.add_argument("--out", type=Path, default=None, help="write the Markdown here (atomic) as well")
    args = parser.parse_args(argv)
    if not args.root.is_dir():
        parser.error(f"{args.root}: not a folder")
    rows = read_rows(args.root, args.suite, args.period)
    variants = sorted(name for name in rows if (args.root / f"{name}_seed{min(rows[name])}").is_dir())
    if not variants:
        print(f"{args.root}: no driven run ({folder_name(args.suite, args.period)}/) found", file=sys.stderr)
        return 2
    text = "\n".join(
        [
            f"# Per-route view of {args.root} (suite {args.suite}, period {args.period})",
            "",
            "## How the routes ended",
            "",
            *status_table(rows),
            "",
            "## Paired per-route DS differences (same route, same traffic seed)",
            "",
            *paired_table(rows, variants[::-1]),
            "",
            "## Mean fusion weight α per lane slot on the test split (nearest slot first)",
            "",
            *fusion_table(args.root, variants),
            "",
        ]
    )
    print(text)
    if args.out is not None:
        atomic_write_text(args.out, text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
