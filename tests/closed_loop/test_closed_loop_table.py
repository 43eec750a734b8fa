"""The comparison table: means, spread, per-km rates and pooled speed, checked against numpy on made-up scores."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lfp_lightning.closed_loop.scoring.scoring import Infraction, InfractionKind, RouteScore, RouteStatus
from lfp_lightning.closed_loop.scoring.table import markdown_table, table_rows


def _score(rc: float, penalty: float, length: float, steps: int, rate: float, red: int = 0) -> RouteScore:
    infractions = [Infraction(InfractionKind.RED_LIGHT, 1.0, "red", (0.0, 0.0)) for _ in range(red)]
    meta = {"steps": steps, "steps_per_second": rate}
    return RouteScore("r", RouteStatus.COMPLETED, rc, penalty, length, 10.0, infractions, meta=meta)


def test_rows_match_numpy() -> None:
    scores = [_score(100.0, 0.7, 200.0, 400, 20.0, red=1), _score(50.0, 1.0, 100.0, 100, 10.0)]
    (row,) = table_rows({"D": scores}, {"D": "variant D"})
    ds = np.array([70.0, 50.0])
    assert row["DS"] == pytest.approx(ds.mean()) and row["DS_std"] == pytest.approx(ds.std(ddof=1))
    assert row["RC"] == pytest.approx(75.0) and row["IS"] == pytest.approx(0.85)
    assert row["Red/km"] == pytest.approx(1 / (0.2 + 0.05))  # one red light over the 250 m driven
    assert row["steps_per_second"] == pytest.approx(500 / (400 / 20.0 + 100 / 10.0))  # pooled, not averaged
    text = markdown_table([row])
    assert "| D | 60.00 ± 14.1 | 75.00 | 0.850 |" in text and "variant D" in text


def test_one_route_has_no_spread_and_empty_rows_are_left_out() -> None:
    rows = table_rows({"sumo": [_score(100.0, 1.0, 70.0, 150, 150.0)], "none": []}, {})
    assert [r["agent"] for r in rows] == ["sumo"]
    assert math.isnan(rows[0]["DS_std"])
    assert "| sumo | 100.00 |" in markdown_table(rows)
