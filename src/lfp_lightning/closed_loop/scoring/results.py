"""Leaderboard-1.0 results file: a global record plus one record per route.

Shape of ``carla-simulator/leaderboard`` 1.0 checkpoints::

    {"_checkpoint": {"global_record": {...}, "progress": [done, total], "records": [...]},
     "entry_status": "Finished", "eligible": true, "labels": [...], "values": [...], "sensors": [...]}

A route record holds ``index``, ``route_id``, ``status``, ``infractions``
(lists of messages per key), ``scores`` (``score_route`` = RC %,
``score_penalty`` in [0, 1], ``score_composed`` = DS %) and ``meta``
(``route_length``: the length of the route's trajectory, ``duration_game``,
``duration_system``). The global record follows ``compute_global_statistics``
and ``save_global_record`` of ``leaderboard/utils/statistics_manager.py``
(branch ``leaderboard-1.0``, read at 2165f5e; lines 208-265 and 286-344):

* scores: sums over the recorded routes divided by the number of routes of
  the suite (``total_routes``), so a missing route counts as 0; the standard
  deviation sums the recorded routes' squared differences over
  ``total_routes − 1`` ("NaN" for a suite of one route);
* infractions per km: for each key, the sum over routes of that route's count
  / (RC / 100 × ``route_length`` / 1000 km), routes with RC = 0 left out
  (240-241). This sum of per-route rates over-weights short routes; the
  project's pooled rate (all counts over all km driven, ``pooled_rates``) is
  what ``table.md`` shows;
* ``status`` "Failed" when a route is not "Completed" (the route's
  ``(route_id, index, status)`` listed in ``meta.exceptions``); ``meta`` sums
  ``total_length``, ``duration_game`` and ``duration_system``;
* ``entry_status``: "Finished with missing data" and ``eligible`` false when
  fewer routes are recorded than the suite has; else "Finished with agent
  errors" when a route's status names the agent ("Failed - Agent ...")
  (eligible), else "Finished". A document written while routes are still
  running says "Finished with missing data" too.
"""

from __future__ import annotations

import json
import math
import os
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from lfp_lightning.closed_loop.scoring.score_types import Infraction, InfractionKind, RouteScore, RouteStatus
from lfp_lightning.core.atomic import atomic_write_text

__all__ = [
    "entry_status",
    "global_record",
    "infraction_rates",
    "pooled_rates",
    "read_results",
    "results_document",
    "route_record",
    "score_from_record",
    "summary",
    "write_results",
]

LABELS = [
    "Avg. driving score",
    "Avg. route completion",
    "Avg. infraction penalty",
    "Collisions with pedestrians",
    "Collisions with vehicles",
    "Collisions with layout",
    "Red lights infractions",
    "Stop sign infractions",
    "Off-road infractions",
    "Route deviations",
    "Route timeouts",
    "Agent blocked",
]
_VALUE_KEYS = [
    InfractionKind.COLLISION_PEDESTRIAN,
    InfractionKind.COLLISION_VEHICLE,
    InfractionKind.COLLISION_LAYOUT,
    InfractionKind.RED_LIGHT,
    InfractionKind.STOP_SIGN,
    InfractionKind.OUTSIDE_ROUTE_LANES,
    InfractionKind.ROUTE_DEVIATION,
    InfractionKind.ROUTE_TIMEOUT,
    InfractionKind.VEHICLE_BLOCKED,
]


def route_record(index: int, score: RouteScore) -> dict[str, Any]:
    """The leaderboard record of one route."""
    infractions: dict[str, list[str]] = {kind.value: [] for kind in InfractionKind}
    for infraction in score.infractions:
        infractions[infraction.kind.value].append(infraction.message)
    meta = {
        "route_length": score.route_length_m,
        "duration_game": score.duration_s,
        "outside_lanes_share": score.outside_lanes_share,
        **score.meta,
    }
    return {
        "index": index,
        "route_id": score.route_id,
        "status": score.status.value,
        "infractions": infractions,
        "scores": {
            "score_route": score.route_completion,
            "score_penalty": score.penalty,
            "score_composed": score.driving_score,
        },
        "meta": meta,
    }


_WHERE = re.compile(r"at \(x=(?P<x>[-0-9.eE+]+), y=(?P<y>[-0-9.eE+]+)\), time=(?P<t>[-0-9.eE+]+)")


def score_from_record(record: dict[str, Any]) -> RouteScore:
    """The ``RouteScore`` of a route record written by ``route_record`` (to resume an interrupted evaluation).

    Scores, status, counts and messages come back exactly; an infraction's time and position are parsed from its
    message (NaN where a message carries none)."""
    try:
        infractions = []
        for key, messages in record["infractions"].items():
            kind = InfractionKind(key)
            for message in messages:
                where = _WHERE.search(message)
                x, y, t = (float(where[k]) for k in ("x", "y", "t")) if where else (math.nan,) * 3
                infractions.append(Infraction(kind, t, message, (x, y)))
        meta = dict(record["meta"])
        length, duration = float(meta.pop("route_length")), float(meta.pop("duration_game"))
        share = float(meta.pop("outside_lanes_share", 0.0))
        return RouteScore(
            route_id=str(record["route_id"]),
            status=RouteStatus(record["status"]),
            route_completion=float(record["scores"]["score_route"]),
            penalty=float(record["scores"]["score_penalty"]),
            route_length_m=length,
            duration_s=duration,
            infractions=sorted(infractions, key=lambda i: i.time_s if math.isfinite(i.time_s) else math.inf),
            outside_lanes_share=share,
            meta=meta,
        )
    except (KeyError, TypeError, ValueError) as err:
        raise ValueError(f"route record {record.get('route_id', '?')!r}: not a results record ({err})") from err


def read_results(path: str | os.PathLike[str]) -> list[RouteScore]:
    """The route scores of a results file (``results_document``), in record order."""
    try:
        document = json.loads(Path(path).read_text())
        records = document["_checkpoint"]["records"]
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise ValueError(f"{path}: not a leaderboard results file ({err})") from err
    return [score_from_record(r) for r in records]


def _total(scores: Sequence[RouteScore], total_routes: int | None) -> int:
    total = len(scores) if total_routes is None else total_routes
    if total < len(scores) or total < 1:
        raise ValueError(f"total_routes: expected at least the {len(scores)} route(s) scored and 1, got {total}")
    return total


def summary(scores: Sequence[RouteScore], total_routes: int | None = None) -> dict[str, float]:
    """``{"DS", "RC", "IS"}``: sums over the routes scored / ``total_routes`` (default: those scored), as
    statistics_manager.py:251-252 (DS, RC in percent; IS in [0, 1])."""
    if not scores:
        raise ValueError("summary: no route scores")
    n = _total(scores, total_routes)
    return {
        "DS": sum(s.driving_score for s in scores) / n,
        "RC": sum(s.route_completion for s in scores) / n,
        "IS": sum(s.penalty for s in scores) / n,
    }


def infraction_rates(scores: Sequence[RouteScore]) -> dict[str, float]:
    """Infractions per km by leaderboard 1.0's rule: per key, the sum over routes with RC > 0 of the route's
    count / (RC / 100 × route length / 1000) (statistics_manager.py:229-241)."""
    rates = {kind.value: 0.0 for kind in InfractionKind}
    for score in scores:
        if score.route_completion == 0:
            continue
        km = score.route_completion / 100 * score.route_length_m / 1000.0
        for kind in InfractionKind:
            rates[kind.value] += score.count(kind) / km
    return rates


def pooled_rates(scores: Sequence[RouteScore]) -> dict[str, float]:
    """This project's infractions per km: all counts of a key over all km driven (RC × length summed over
    routes, at least 1 m per route), which does not over-weight short routes as ``infraction_rates`` does."""
    km = sum(max(s.route_completion / 100.0 * s.route_length_m / 1000.0, 0.001) for s in scores)
    return {kind.value: sum(s.count(kind) for s in scores) / km for kind in InfractionKind}


def global_record(scores: Sequence[RouteScore], total_routes: int | None = None) -> dict[str, Any]:
    """The leaderboard's global record of ``scores`` in a suite of ``total_routes`` (default: those scored)."""
    total = _total(scores, total_routes)
    means = summary(scores, total)
    mean = {"score_route": means["RC"], "score_penalty": means["IS"], "score_composed": means["DS"]}
    values = {
        "score_route": [s.route_completion for s in scores],
        "score_penalty": [s.penalty for s in scores],
        "score_composed": [s.driving_score for s in scores],
    }
    if total > 1:
        std: dict[str, Any] = {
            k: math.sqrt(sum((v - mean[k]) ** 2 for v in vs) / (total - 1)) for k, vs in values.items()
        }
    else:
        std = dict.fromkeys(values, "NaN")
    meta: dict[str, Any] = {
        "total_length": sum(s.route_length_m for s in scores),
        "duration_game": sum(s.duration_s for s in scores),
        "duration_system": sum(float(s.meta.get("duration_system", 0.0)) for s in scores),
    }
    failed = [(s.route_id, i, s.status.value) for i, s in enumerate(scores) if s.status != RouteStatus.COMPLETED]
    if failed:
        meta["exceptions"] = failed
    return {
        "index": -1,
        "route_id": -1,
        "status": "Failed" if failed else "Completed",
        "infractions": infraction_rates(scores),
        "scores": mean,
        "scores_std_dev": std,
        "meta": meta,
    }


def entry_status(scores: Sequence[RouteScore], total_routes: int) -> tuple[str, bool]:
    """``(entry_status, eligible)`` as statistics_manager.py:322-339 sets them."""
    if len(scores) != total_routes:
        return "Finished with missing data", False
    if any("Agent" in s.status.value for s in scores):
        return "Finished with agent errors", True
    return "Finished", True


def results_document(
    scores: Sequence[RouteScore], total_routes: int | None = None, sensors: Sequence[str] = ()
) -> dict[str, Any]:
    """The whole results file (see module docstring) of ``scores`` in a suite of ``total_routes``."""
    total = _total(scores, total_routes)
    record = global_record(scores, total)
    values = [
        f"{record['scores']['score_composed']:.3f}",
        f"{record['scores']['score_route']:.3f}",
        f"{record['scores']['score_penalty']:.3f}",
        *[f"{record['infractions'][k.value]:.3f}" for k in _VALUE_KEYS],
    ]
    status, eligible = entry_status(scores, total)
    return {
        "_checkpoint": {
            "global_record": record,
            "progress": [len(scores), total],
            "records": [route_record(i, s) for i, s in enumerate(scores)],
        },
        "entry_status": status,
        "eligible": eligible,
        "labels": LABELS,
        "values": values,
        "sensors": list(sensors),
    }


def write_results(path: str | os.PathLike[str], document: dict[str, Any]) -> Path:
    """Write ``document`` as JSON atomically (temp file in the same folder + ``os.replace``)."""
    out = Path(path)
    atomic_write_text(out, json.dumps(document, indent=2))
    return out
