"""LanePointL1 and AttributeF1 against plain-loop references (brute-force matching) and on edge cases."""

from __future__ import annotations

import math
from collections import defaultdict

import numpy as np
import pytest
import torch

from lfp_lightning.core.structures import LFPBatch
from lfp_lightning.metrics import AttributeF1, LanePointL1
from metrics_helpers import random_pair, reference_matching, to_numpy

L1_KEYS = ("lane_l1", "lane_l1_x", "lane_l1_y", "lane_l1_z", "lane_l1_near", "lane_l1_far", "lane_l1_along",
           "lane_l1_across")  # fmt: skip
F1_NAMES = ("intersection", "direction", "occupancy", "plan", "existence")


def reference_l1(batches, near=20.0):
    """Pooled mean L1 over all batches, by loops over matched pairs and points."""
    total, count = defaultdict(float), defaultdict(int)
    for output, batch in batches:
        data = to_numpy(output, batch)
        for b, i, j in reference_matching(data["pred_points"], data["gt_points"], data["gt_valid"], data["exist"]):
            if data["exist"][b, i] <= 0:
                continue
            for edge in range(2):
                for k in range(data["gt_points"].shape[3]):
                    g, p = data["gt_points"][b, j, edge, k], data["pred_points"][b, i, edge, k]
                    d = [abs(p[a] - g[a]) for a in range(3)]
                    keys = ["lane_l1", "lane_l1_near" if math.hypot(g[0], g[1]) < near else "lane_l1_far"]
                    for key in keys:
                        total[key] += sum(d)
                        count[key] += 1
                    for a, key in enumerate(("lane_l1_x", "lane_l1_y", "lane_l1_z")):
                        total[key] += d[a]
                        count[key] += 1
                    line = data["gt_points"][b, j, edge]  # tangent: neighbour to neighbour (one-sided at the ends)
                    lo, hi = max(k - 1, 0), min(k + 1, line.shape[0] - 1)
                    tx, ty = line[hi][0] - line[lo][0], line[hi][1] - line[lo][1]
                    norm = max(math.hypot(tx, ty), 1e-9)
                    ex, ey = p[0] - g[0], p[1] - g[1]
                    for key, value in (("lane_l1_along", (ex * tx + ey * ty) / norm),
                                       ("lane_l1_across", (-ex * ty + ey * tx) / norm)):  # fmt: skip
                        total[key] += abs(value)
                        count[key] += 1
    return {key: total[key] / count[key] if count[key] else float("nan") for key in L1_KEYS}


def reference_f1(batches):
    """Pooled F1 per attribute, by loops over matched pairs, lanes and points."""
    counts = {name: np.zeros(3) for name in F1_NAMES}  # tp, fp, fn

    def add(name, p, t):
        counts[name] += [p and t, p and not t, t and not p]

    for output, batch in batches:
        o, g = output.lanes, batch.labels.lanes
        data = to_numpy(output, batch)
        tp = 0
        for b, i, j in reference_matching(data["pred_points"], data["gt_points"], data["gt_valid"], data["exist"]):
            if o.exist[b, i] <= 0:
                continue
            tp += 1
            add("intersection", bool(o.intersection[b, i] > 0), bool(g.intersection[b, j]))
            add("direction", bool(o.direction[b, i] > 0), bool(g.direction[b, j]))
            for e in range(2):
                for k in range(g.points.shape[3]):
                    add("occupancy", bool(o.occ[b, i, e, k] > 0), bool(g.occ[b, j, e, k]))
                    add("plan", bool(o.plan[b, i, e, k] > 0), bool(g.plan[b, j, e, k]))
        n_exist = sum(1 for v in o.exist.flatten().tolist() if v > 0)
        counts["existence"] += [tp, n_exist - tp, int(sum(g.valid.flatten().tolist())) - tp]
    out = {}
    for name, (tp, fp, fn) in counts.items():
        out[f"f1_{name}"] = 2 * tp / (2 * tp + fp + fn) if (2 * tp + fp + fn) else float("nan")
    return out


def _run(metric, batches):
    for output, batch in batches:
        metric.update(output, batch)
    return {k: float(v) for k, v in metric.compute().items()}


def assert_same(actual: dict, expected: dict):
    assert actual.keys() == expected.keys()
    for key, value in expected.items():
        if math.isnan(value):
            assert math.isnan(actual[key]), f"{key}: {actual[key]} (expected NaN)"
        else:
            assert actual[key] == pytest.approx(value, rel=1e-5, abs=1e-6), key


def _check(batches):
    assert_same(_run(LanePointL1(), batches), reference_l1(batches))
    assert_same(_run(AttributeF1(), batches), reference_f1(batches))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_against_reference_on_random_batches(seed):
    batches = [random_pair(seed * 10 + k, batch=3) for k in range(3)]
    _check(batches)
    l1 = _run(LanePointL1(), batches)
    assert 0 < l1["lane_l1"] < 100 and l1["lane_l1"] == pytest.approx(
        l1["lane_l1_x"] + l1["lane_l1_y"] + l1["lane_l1_z"]
    )


def test_more_predictions_than_gt_and_the_reverse():
    _check([random_pair(5, batch=2, n_pred=2, n_gt=4)])
    _check([random_pair(6, batch=2, n_pred=5, n_gt=2)])


def _with(batch: LFPBatch, **lane_fields) -> LFPBatch:
    import dataclasses

    labels = batch.labels
    lanes = dataclasses.replace(labels.lanes, **lane_fields)
    occ = lane_fields.get("occ")
    occ_agent = labels.occ_agent if occ is None else labels.occ_agent * occ
    return LFPBatch(batch.sensors, dataclasses.replace(labels, lanes=lanes, occ_agent=occ_agent))


def test_no_gt_lanes():
    output, batch = random_pair(7)
    labels = batch.labels
    empty = _with(batch, valid=torch.zeros_like(labels.lanes.valid), points=torch.zeros_like(labels.lanes.points))
    l1 = _run(LanePointL1(), [(output, empty)])
    assert all(math.isnan(v) for v in l1.values())
    f1 = _run(AttributeF1(), [(output, empty)])
    assert all(math.isnan(f1[f"f1_{n}"]) for n in F1_NAMES[:4])
    assert f1["f1_existence"] == 0.0  # every existing prediction is a false positive
    _check([(output, empty)])


def test_all_points_invalid_junk_is_ignored():
    """Invalid slots full of junk coordinates and flags score exactly like no lanes at all."""
    output, batch = random_pair(8)
    labels = batch.labels
    invalid = _with(batch, valid=torch.zeros_like(labels.lanes.valid))
    empty = _with(batch, valid=torch.zeros_like(labels.lanes.valid), points=torch.zeros_like(labels.lanes.points),
                  occ=torch.zeros_like(labels.lanes.occ), plan=torch.zeros_like(labels.lanes.plan))  # fmt: skip
    for metric in (LanePointL1, AttributeF1):
        a, b = _run(metric(), [(output, invalid)]), _run(metric(), [(output, empty)])
        assert a.keys() == b.keys()
        assert all((math.isnan(a[k]) and math.isnan(b[k])) or a[k] == b[k] for k in a)


def test_no_predicted_lanes():
    output, batch = random_pair(9)
    output.lanes.exist = -1.0 - output.lanes.exist.abs()
    l1 = _run(LanePointL1(), [(output, batch)])
    assert all(math.isnan(v) for v in l1.values())
    f1 = _run(AttributeF1(), [(output, batch)])
    assert batch.labels.lanes.valid.any()
    assert f1["f1_existence"] == 0.0  # every GT lane is missed
    _check([(output, batch)])


def test_one_lane_exact_values():
    output, batch = random_pair(10, batch=1, n_pred=1, n_gt=1, p=2)
    batch.labels.lanes.valid[:] = True
    output.lanes.exist[:] = 2.0
    gt = batch.labels.lanes.points
    output.lanes.points = gt + torch.tensor([0.5, -0.25, 0.125])
    l1 = _run(LanePointL1(), [(output, batch)])
    assert l1["lane_l1"] == pytest.approx(0.875) and l1["lane_l1_y"] == pytest.approx(0.25)
    near = gt[..., :2].norm(dim=-1) < 20
    assert math.isnan(l1["lane_l1_near"]) == (not near.any()) and math.isnan(l1["lane_l1_far"]) == bool(near.all())
    output.lanes.plan = torch.where(batch.labels.lanes.plan, 1.0, -1.0)
    output.lanes.occ = torch.where(batch.labels.lanes.occ, -1.0, 1.0)  # every occupancy call wrong
    f1 = _run(AttributeF1(), [(output, batch)])
    assert f1["f1_existence"] == 1.0 and f1["f1_occupancy"] == 0.0
    assert batch.labels.lanes.plan.any()
    assert f1["f1_plan"] == 1.0
    _check([(output, batch)])


def test_missing_labels_and_shape_mismatch_raise():
    output, batch = random_pair(11)
    with pytest.raises(ValueError, match="labels is None"):
        LanePointL1().update(output, LFPBatch(batch.sensors, None))
    small, small_batch = random_pair(11, p=4)
    with pytest.raises(ValueError, match="2, P, 3"):
        AttributeF1().update(small, batch)
    del small_batch
