"""Run the rows of a closed-loop table and write what ``lfp evaluate`` (and ``sweeps.closed_loop``) report.

Under ``out``: ``<row>.json`` per row (the leaderboard-shaped results file,
rewritten atomically after each of its routes, so an interrupted run keeps
what it scored), ``table.md`` (``table.markdown_table``) and ``summary.json``
(the table rows, the route ids, workers and wall time), and ``setup.json`` (the routes, the runner configuration,
the rig and the rows, so that ``--resume`` only keeps results of the same setup; a resumed run's table also shows
the rows earlier runs drove there). Progress: one tqdm bar
per running route, one line per finished route.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from tqdm import tqdm

from lfp_lightning.closed_loop.runner.evaluation import AgentSpec, EvaluationSetup, evaluate, route_ids, skipped_routes
from lfp_lightning.closed_loop.scoring.results import read_results, results_document, write_results
from lfp_lightning.closed_loop.scoring.score_types import RouteScore
from lfp_lightning.closed_loop.scoring.table import markdown_table, table_rows
from lfp_lightning.core.atomic import atomic_write_text
from lfp_lightning.core.folder_lock import hold_folder
from lfp_lightning.core.progress import is_terminal
from lfp_lightning.data.rig import SensorRig

__all__ = ["ProgressBars", "finished_summary", "run_and_report"]


class ProgressBars:
    """One tqdm bar per running route (a screen line per worker) on a terminal; ``evaluate``'s ``on_progress``.
    Elsewhere none: each finished route's result line is the progress."""

    def __init__(self, labels: dict[tuple[str, int], str]) -> None:
        self.labels = labels
        self.bars: dict[tuple[str, int], Any] = {}
        self.slots: dict[tuple[str, int], int] = {}
        self.live = is_terminal()

    def __call__(self, event: str, key: tuple[str, int], steps: int) -> None:
        if not self.live:  # a log file: the line each finished route prints is the progress
            return
        if event == "start":
            slot = min(set(range(len(self.slots) + 1)) - set(self.slots.values()))
            self.slots[key] = slot
            self.bars[key] = tqdm(desc=self.labels[key], unit="step", leave=False, position=slot)
        elif event == "steps" and key in self.bars:
            bar = self.bars[key]
            bar.update(steps - bar.n)
        elif event == "end" and key in self.bars:
            self.bars.pop(key).close()
            self.slots.pop(key)


def _setup_record(setup: EvaluationSetup, rows: Sequence[AgentSpec]) -> dict[str, Any]:
    """``{"setup": ..., "rows": {name: spec}}`` as plain JSON data: what decides a route's score (so not the
    videos folder, nor how many routes of the suite are asked for: routes are matched by id)."""
    fields = dataclasses.asdict(setup)
    fields.pop("record_dir")
    fields["routes"].pop("limit")
    record = {"setup": fields, "rows": {r.name: _row_record(r) for r in rows}}
    return dict(json.loads(json.dumps(record)))


def _row_record(row: AgentSpec) -> dict[str, Any]:
    """A row's fields; ``perception_period`` only when it is not 1 and ``occupancy_threshold`` only when it is not
    0.5, so that records written before those fields existed still match rows that use the defaults."""
    fields = dataclasses.asdict(row)
    if fields["perception_period"] == 1:
        del fields["perception_period"]
    if fields["occupancy_threshold"] == 0.5:
        del fields["occupancy_threshold"]
    return fields


def _resume(
    out: Path, setup: EvaluationSetup, rows: Sequence[AgentSpec], ids: list[str]
) -> tuple[dict[str, Any], dict[str, dict[int, RouteScore]]]:
    """The merged ``setup.json`` record and the scores in ``out`` of the same setup and rows, by route index."""
    current = _setup_record(setup, rows)
    path = out / "setup.json"
    if not path.is_file():
        return current, {}
    earlier = json.loads(path.read_text())
    if earlier.get("setup") != current["setup"]:
        raise ValueError(f"--resume: {out} holds results of another setup ({earlier.get('setup')}); use another --out")
    scores: dict[str, dict[int, RouteScore]] = {}
    for row in rows:
        results = out / f"{row.name}.json"
        if results.is_file() and earlier["rows"].get(row.name) == current["rows"][row.name]:
            for score in read_results(results):
                if score.route_id in ids:
                    scores.setdefault(row.name, {})[ids.index(score.route_id)] = score
    return {"setup": current["setup"], "rows": {**earlier["rows"], **current["rows"]}}, scores


def _earlier_rows(
    out: Path, record: dict[str, Any], rows: Sequence[AgentSpec], ids: list[str]
) -> tuple[dict[str, list[RouteScore]], dict[str, str]]:
    """Scores and descriptions of the rows an earlier run of the same setup drove in ``out`` (``record``, the
    merged ``setup.json``) that this run does not name, for those that scored every route of ``ids``: a folder's
    table then shows every row driven in it, however many runs it took."""
    current = {row.name for row in rows}
    scores: dict[str, list[RouteScore]] = {}
    descriptions: dict[str, str] = {}
    for name, fields in record["rows"].items():
        path = out / f"{name}.json"
        if name in current or not path.is_file():
            continue
        by_id = {score.route_id: score for score in read_results(path)}
        if all(route_id in by_id for route_id in ids):
            scores[name] = [by_id[route_id] for route_id in ids]
            descriptions[name] = AgentSpec(**fields).description
    return scores, descriptions


def finished_summary(setup: EvaluationSetup, names: Sequence[str], out: Path) -> dict[str, Any] | None:
    """``out``'s ``summary.json`` when it scores every route of ``setup`` for each row in ``names``, driven with
    the same setup (``setup.json``); else None. Reads files only, so it works when a row's checkpoint is gone;
    it does not compare the rows' fields (a folder per row specification keeps them apart)."""
    try:
        record = json.loads((out / "setup.json").read_text())
        summary = json.loads((out / "summary.json").read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(record, dict) or not isinstance(summary, dict):
        return None
    if record.get("setup") != _setup_record(setup, [])["setup"]:
        return None
    ids = route_ids(setup)
    scored = {row.get("agent"): row.get("routes") for row in summary.get("rows", []) if isinstance(row, dict)}
    if summary.get("routes") != ids or any(scored.get(name) != len(ids) for name in names):
        return None
    return dict(summary)


def _earlier_wall_s(out: Path) -> float:
    """Wall time (s) of the earlier runs in ``out`` that finished (their ``summary.json``); 0 if none."""
    try:
        wall = json.loads((out / "summary.json").read_text()).get("wall_s", 0.0)
    except (OSError, ValueError, AttributeError):
        return 0.0
    return float(wall) if isinstance(wall, (int, float)) and math.isfinite(wall) and wall >= 0 else 0.0


def run_and_report(
    setup: EvaluationSetup,
    rows: Sequence[AgentSpec],
    out: Path,
    workers: int,
    title: str,
    rig: SensorRig,
    resume: bool = False,
) -> dict[str, Any]:
    """Evaluate ``rows`` on ``setup``'s routes with ``workers`` processes; write the files; return the summary
    (``rows``, ``routes``, ``workers``, ``wall_s``) plus ``text``, the Markdown printed and written.

    With ``resume``, routes already scored in ``out`` by the same setup and row are kept, not driven again.
    ``out`` is locked while it runs (``lfp_lightning.core.folder_lock``): a second evaluation into it is refused."""
    with hold_folder(out, "lfp evaluate"):
        return _run_and_report(setup, rows, out, workers, title, rig, resume)


def _run_and_report(
    setup: EvaluationSetup,
    rows: Sequence[AgentSpec],
    out: Path,
    workers: int,
    title: str,
    rig: SensorRig,
    resume: bool,
) -> dict[str, Any]:
    """``run_and_report`` once ``out`` is locked."""
    ids = route_ids(setup)
    skipped = skipped_routes(setup)
    for route_id, reason in skipped.items():
        tqdm.write(f"skipped route {route_id}: {reason}")
    out.mkdir(parents=True, exist_ok=True)
    record, kept = _resume(out, setup, rows, ids) if resume else (_setup_record(setup, rows), {})
    earlier_wall = _earlier_wall_s(out) if resume else 0.0
    atomic_write_text(out / "setup.json", json.dumps(record, indent=2))
    done: dict[str, dict[int, RouteScore]] = {row.name: dict(kept.get(row.name, {})) for row in rows}
    sensors = {row.name: [str(s.get("id")) for s in row.make_agent(rig).sensors()] for row in rows}

    def on_done(row: AgentSpec, index: int, score: RouteScore) -> None:
        done[row.name][index] = score
        ordered = [done[row.name][i] for i in sorted(done[row.name])]
        write_results(out / f"{row.name}.json", results_document(ordered, len(ids), sensors[row.name]))
        tqdm.write(
            f"{row.name} {ids[index]}: {score.status.value}  DS {score.driving_score:.1f}  "
            f"RC {score.route_completion:.1f}  IS {score.penalty:.3f}  ({score.meta['steps']} steps, "
            f"{score.meta['steps_per_second']:.1f} steps/s)"
        )

    labels = {(row.name, i): f"{row.name} {rid}" for row in rows for i, rid in enumerate(ids)}
    started = time.perf_counter()
    if any(kept.values()):
        tqdm.write(f"resuming: {sum(len(v) for v in kept.values())} route(s) already scored in {out}")
    results = evaluate(setup, rows, len(ids), workers, on_done=on_done, on_progress=ProgressBars(labels), finished=kept)
    wall = earlier_wall + time.perf_counter() - started  # a resumed run adds the wall of the runs before it
    earlier, descriptions = _earlier_rows(out, record, rows, ids) if resume else ({}, {})
    merged = {**earlier, **results}
    ordered = {name: merged[name] for name in record["rows"] if name in merged}
    table = table_rows(ordered, {**descriptions, **{row.name: row.description for row in rows}})
    text = f"# {title}\n\n{markdown_table(table)}\nWall time {wall:.1f} s with {workers} worker(s).\n"
    if skipped:
        text += f"Skipped {len(skipped)} route(s) this network cannot rebuild: {', '.join(skipped)}.\n"
    atomic_write_text(out / "table.md", text)
    finite = [{k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in r.items()} for r in table]
    summary: dict[str, Any] = {
        "title": title,
        "routes": ids,
        "skipped_routes": skipped,
        "workers": workers,
        "wall_s": wall,
        "rows": finite,
    }
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2))
    return {**summary, "text": text}
