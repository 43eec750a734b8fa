"""``PlanLateralError`` and the along/across split of ``LanePointL1``, against closed-form answers."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch

from lfp_lightning.core.structures import LFPBatch
from lfp_lightning.metrics import LanePointL1, PlanLateralError, default_metrics
from metrics_helpers import make_labels, make_output, sensors
from planning_helpers import arc, edges, straight

P = 10


def _frame(gt_centre: np.ndarray, pred_centre: np.ndarray | None, target=(30.0, 0.0)) -> tuple:
    """One-lane GT and prediction, both fully planned; ``pred_centre=None`` predicts no lane."""
    gt = edges(gt_centre, P)[None, None]
    labels = make_labels(gt, np.zeros((1, 1, 2, P)), np.ones((1, 1, 2, P), bool), [[False]], [[True]], [[True]],
                         [5.0], [0])  # fmt: skip
    pred_points = gt if pred_centre is None else edges(pred_centre, P)[None, None]
    exist = [[-5.0 if pred_centre is None else 5.0]]
    output = make_output(pred_points, np.full((1, 1, 2, P), -5.0), np.full((1, 1, 2, P), 5.0), [[-5.0]], [[5.0]],
                         exist, [5.0], [[5.0, 0, 0, 0]])  # fmt: skip
    return output, LFPBatch(sensors(1, np.array([target])), labels)


def test_a_parallel_shift_is_the_lateral_error_at_every_distance() -> None:
    metric = PlanLateralError()
    metric.update(*_frame(straight(-2.0, 34.0, 0.0), straight(-2.0, 34.0, 0.7)))
    values = metric.compute()
    for d in (5, 10, 20):
        assert float(values[f"plan_lat_{d}m"]) == pytest.approx(0.7, abs=1e-5)
    assert float(values["plan_missing"]) == 0.0


def test_a_missed_turn_is_scored_against_the_heading_line_and_counted_missing() -> None:
    # GT turns left on a circle of radius 15 m through the ego; the model predicts no lane at all
    turn = arc((0.0, 15.0), 15.0, -math.pi / 2, 0.4, n=200)
    metric = PlanLateralError(distances=(5.0, 10.0))
    metric.update(*_frame(turn, None, target=(10.0, 10.0)))
    values = metric.compute()
    stations = edges(turn, P).mean(axis=0)  # GT path: the chords between the station midpoints on the circle
    for d in (5.0, 10.0):  # the GT point d metres along those chords; its distance to the x axis is its y
        walked = 0.0
        for start, end in itertools.pairwise(stations):
            step = float(np.linalg.norm(end[:2] - start[:2]))
            if walked + step >= d:
                expected = start[1] + (d - walked) / step * (end[1] - start[1])
                break
            walked += step
        assert float(values[f"plan_lat_{d:g}m"]) == pytest.approx(expected, abs=1e-4)
        assert expected == pytest.approx(15.0 - 15.0 * math.cos(d / 15.0), abs=0.1)  # near the circle itself
    assert float(values["plan_missing"]) == 1.0


def test_distances_the_gt_path_does_not_reach_are_not_scored() -> None:
    metric = PlanLateralError(distances=(5.0, 30.0))
    metric.update(*_frame(straight(-1.0, 12.0, 0.0), straight(-1.0, 12.0, 0.5)))
    values = metric.compute()
    assert float(values["plan_lat_5m"]) == pytest.approx(0.5, abs=1e-5)
    assert math.isnan(float(values["plan_lat_30m"]))


def test_bad_distances_are_rejected() -> None:
    for bad in ((), (0.0,), (-5.0,), (float("nan"),)):
        with pytest.raises(ValueError, match="distances"):
            PlanLateralError(distances=bad)


def test_along_and_across_split_a_slid_and_a_shifted_lane() -> None:
    centre = straight(0.0, 36.0, 0.0)
    slid = LanePointL1()
    slid.update(*_frame(centre, straight(2.0, 38.0, 0.0)))  # every point 2 m further along the lane
    shifted = LanePointL1()
    shifted.update(*_frame(centre, straight(0.0, 36.0, -0.5)))
    a, b = slid.compute(), shifted.compute()
    assert float(a["lane_l1_along"]) == pytest.approx(2.0, abs=1e-4) and float(a["lane_l1_across"]) < 1e-4
    assert float(b["lane_l1_across"]) == pytest.approx(0.5, abs=1e-4) and float(b["lane_l1_along"]) < 1e-4


def test_default_metrics_include_the_planning_error() -> None:
    metrics = default_metrics()
    metrics.update(*_frame(straight(-2.0, 34.0, 0.0), straight(-2.0, 34.0, 0.25)))
    values = {k: float(v) for k, v in metrics.compute().items()}
    assert values["plan_lat_10m"] == pytest.approx(0.25, abs=1e-5)
    assert torch.isfinite(torch.tensor(values["lane_l1_across"]))
