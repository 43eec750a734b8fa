"""The closed-loop comparison table: one row per agent, leaderboard columns (paper Table I layout).

DS, RC (percent) and IS are means over routes (``results.global_record``), with the
sample standard deviation of DS over routes; infraction columns are this project's
pooled rate, all infractions of a kind over all kilometres driven
(``results.pooled_rates``; the results JSON holds leaderboard 1.0's sum of per-route
rates instead, ``results.infraction_rates``); ``Routes`` counts those scored;
``Steps/s`` is closed-loop steps per second of loop wall time (sensor
rendering, the agent, SUMO and scoring; no SUMO warm-up).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from lfp_lightning.closed_loop.scoring.results import global_record, pooled_rates
from lfp_lightning.closed_loop.scoring.score_types import InfractionKind, RouteScore

__all__ = ["markdown_table", "steps_per_second", "table_rows"]

_INFRACTION_COLUMNS = {
    "Ped/km": InfractionKind.COLLISION_PEDESTRIAN,
    "Veh/km": InfractionKind.COLLISION_VEHICLE,
    "Red/km": InfractionKind.RED_LIGHT,
    "Off-lane/km": InfractionKind.OUTSIDE_ROUTE_LANES,
    "Dev/km": InfractionKind.ROUTE_DEVIATION,
    "Timeout/km": InfractionKind.ROUTE_TIMEOUT,
    "Blocked/km": InfractionKind.VEHICLE_BLOCKED,
}


_RATE_NOTE = (
    "Per-km columns: this project's pooled rate (infractions over all km driven); the results JSON gives "
    "leaderboard 1.0's sum of per-route rates."
)


def table_rows(results: Mapping[str, Sequence[RouteScore]], descriptions: Mapping[str, str]) -> list[dict[str, Any]]:
    """One dict per agent with ``agent``, ``description``, ``DS``, ``DS_std``, ``RC``, ``IS``, infraction rates,
    ``routes`` and ``steps_per_second`` (rows without scores are left out)."""
    rows = []
    for name, scores in results.items():
        if not scores:
            continue
        record = global_record(scores)
        std = record["scores_std_dev"]["score_composed"]
        row: dict[str, Any] = {
            "agent": name,
            "description": descriptions.get(name, ""),
            "DS": record["scores"]["score_composed"],
            "DS_std": std if isinstance(std, float) else math.nan,
            "RC": record["scores"]["score_route"],
            "IS": record["scores"]["score_penalty"],
        }
        rates = pooled_rates(scores)
        row.update({column: rates[kind.value] for column, kind in _INFRACTION_COLUMNS.items()})
        row["routes"] = len(scores)
        row["steps_per_second"] = steps_per_second(scores)
        rows.append(row)
    return rows


def steps_per_second(scores: Sequence[RouteScore]) -> float:
    """Closed-loop steps per second of loop wall time, pooled over routes (NaN without steps)."""
    steps = sum(int(s.meta.get("steps", 0)) for s in scores)
    seconds = sum(float(s.meta["steps"]) / float(s.meta["steps_per_second"]) for s in scores if s.meta.get("steps"))
    return steps / seconds if seconds > 0 else math.nan


def _number(value: float, digits: int) -> str:
    return "—" if not math.isfinite(value) else f"{value:.{digits}f}"


def markdown_table(rows: Sequence[Mapping[str, Any]]) -> str:
    """The rows as a Markdown table (DS as ``mean ± std``), with a note on the per-km columns."""
    head = ["Agent", "DS", "RC", "IS", *_INFRACTION_COLUMNS, "Routes", "Steps/s", "What"]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] * len(head)) + "|"]
    for row in rows:
        ds = _number(row["DS"], 2) + ("" if not math.isfinite(row["DS_std"]) else f" ± {row['DS_std']:.1f}")
        cells = [
            str(row["agent"]),
            ds,
            _number(row["RC"], 2),
            _number(row["IS"], 3),
            *[_number(row[c], 2) for c in _INFRACTION_COLUMNS],
            str(row["routes"]),
            _number(row["steps_per_second"], 1),
            str(row["description"]),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", _RATE_NOTE]
    return "\n".join(lines) + "\n"
