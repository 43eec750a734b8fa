"""The metric table ``lfp test`` prints and its JSON file (written atomically)."""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TextIO

import torch

from lfp_lightning.core.atomic import atomic_write_text

__all__ = ["format_comparison_table", "format_metric_table", "report_metrics", "write_metrics_json"]


def _as_float(name: str, value: Any) -> float:
    if isinstance(value, torch.Tensor):
        if value.numel() != 1:
            raise ValueError(f"metric {name!r}: expected a scalar, got a tensor of shape {list(value.shape)}")
        return float(value.item())
    try:
        return float(value)
    except (TypeError, ValueError) as err:
        raise ValueError(f"metric {name!r}: expected a number, got {type(value).__name__}") from err


def format_metric_table(results: Mapping[str, Any], title: str = "metrics") -> str:
    """A two-column text table (name, value with 4 decimals; NaN as ``n/a``), in the order given."""
    rows = [(name, _as_float(name, value)) for name, value in results.items()]
    width = max([len(title), len("metric"), *(len(name) for name, _ in rows)])
    cells = [f"{value:.4f}" if math.isfinite(value) else "n/a" for _, value in rows]
    value_width = max([len("value"), *(len(c) for c in cells)])
    rule = "-" * (width + value_width + 3)
    lines = [title, rule, f"{'metric':<{width}}   {'value':>{value_width}}", rule]
    lines += [f"{name:<{width}}   {cell:>{value_width}}" for (name, _), cell in zip(rows, cells, strict=True)]
    lines.append(rule)
    return "\n".join(lines)


def format_comparison_table(columns: Mapping[str, Mapping[str, Any]], title: str = "metrics") -> str:
    """One row per metric (in the first column's order, then any new names), one column per named result set;
    4 decimals, ``n/a`` for NaN or a metric a column lacks."""
    names: list[str] = []
    for results in columns.values():
        names += [name for name in results if name not in names]
    cells = {
        column: [
            f"{v:.4f}" if name in results and math.isfinite(v := _as_float(name, results[name])) else "n/a"
            for name in names
        ]
        for column, results in columns.items()
    }
    width = max([len("metric"), *(len(n) for n in names)])
    widths = {c: max([len(c), *(len(x) for x in cells[c])]) for c in columns}
    header = f"{'metric':<{width}}" + "".join(f"   {c:>{widths[c]}}" for c in columns)
    rule = "-" * max(len(header), len(title))
    lines = [title, rule, header, rule]
    for k, name in enumerate(names):
        lines.append(f"{name:<{width}}" + "".join(f"   {cells[c][k]:>{widths[c]}}" for c in columns))
    lines.append(rule)
    return "\n".join(lines)


def write_metrics_json(results: Mapping[str, Any], path: str | Path, extra: Mapping[str, Any] | None = None) -> Path:
    """Write ``{"metrics": {name: value}, **extra}`` to ``path`` atomically (temp file + ``os.replace``).

    NaN and inf become ``null`` so the file is strict JSON.
    """
    target = Path(path)
    metrics = {name: _as_float(name, value) for name, value in results.items()}
    payload = {"metrics": {k: (v if math.isfinite(v) else None) for k, v in metrics.items()}, **(extra or {})}
    atomic_write_text(target, json.dumps(payload, indent=2, allow_nan=False) + "\n")
    return target


def report_metrics(
    results: Mapping[str, Any],
    json_path: str | Path | None = None,
    title: str = "metrics",
    stream: TextIO | None = None,
    extra: Mapping[str, Any] | None = None,
) -> str:
    """Print the table to ``stream`` (default stdout); write the JSON when ``json_path`` is given. Returns the table."""
    table = format_metric_table(results, title)
    print(table, file=stream or sys.stdout)
    if json_path is not None:
        write_metrics_json(results, json_path, extra)
    return table
