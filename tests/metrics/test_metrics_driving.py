"""DrivingScoreProxy against a plain-loop reference, plus edge cases and hand-checked frames.

Both the metric and the reference take the paths from ``DoubleEdgeInterpreter``
(tested in ``test_planning_interpreter.py``); everything after that — sampling,
distances, lane areas (as triangles instead of ray casting), events, penalties
and averaging — is recomputed here with Python loops.
"""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest
import torch

from lfp_lightning.core.structures import LFPBatch, Signal
from lfp_lightning.metrics import DrivingScoreProxy
from lfp_lightning.planning import DoubleEdgeInterpreter
from metrics_helpers import make_output, road_pair

KEYS = ("RC_proxy", "IS_proxy", "DS_proxy", "rate_collision_vehicle", "rate_collision_pedestrian",
        "rate_red_light", "rate_off_lane", "off_lane_share")  # fmt: skip


def _samples(path, spacing):
    pts = [tuple(p[:2]) for p in path]
    if len(pts) <= 1:
        return pts
    lengths = [math.dist(pts[k], pts[k + 1]) for k in range(len(pts) - 1)]
    total = sum(lengths)
    if total == 0:
        return pts[:1]
    out, s = [], 0.0
    while s < total:
        out.append(_at(pts, lengths, s))
        s = len(out) * spacing
    out.append(pts[-1])
    return out


def _at(pts, lengths, s):
    for k, length in enumerate(lengths):
        if s <= length or k == len(lengths) - 1:
            t = 0.0 if length == 0 else min(s / length, 1.0)
            return (pts[k][0] + t * (pts[k + 1][0] - pts[k][0]), pts[k][1] + t * (pts[k + 1][1] - pts[k][1]))
        s -= length
    raise AssertionError


def _nearest(q, line):
    """(distance, arc length) of the nearest point of polyline ``line`` to ``q``, by a loop over segments."""
    pts = [tuple(p[:2]) for p in line]
    if len(pts) == 1:
        return math.dist(q, pts[0]), 0.0
    best, arc, walked = math.inf, 0.0, 0.0
    for a, b in itertools.pairwise(pts):
        length = math.dist(a, b)
        t = 0.0
        if length > 0:
            t = ((q[0] - a[0]) * (b[0] - a[0]) + (q[1] - a[1]) * (b[1] - a[1])) / length**2
            t = min(max(t, 0.0), 1.0)
        d = math.dist(q, (a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])))
        if d < best:
            best, arc = d, walked + t * length
        walked += length
    return best, arc


def _in_triangle(q, a, b, c):
    def cross(o, u, v):
        return (u[0] - o[0]) * (v[1] - o[1]) - (u[1] - o[1]) * (v[0] - o[0])

    s = [cross(a, b, q), cross(b, c, q), cross(c, a, q)]
    return all(x >= 0 for x in s) or all(x <= 0 for x in s)


def _on_lane(q, left, right, margin):
    for j in range(len(left) - 1):
        quad = (left[j], left[j + 1], right[j + 1], right[j])
        if _in_triangle(q, quad[0], quad[1], quad[2]) or _in_triangle(q, quad[0], quad[2], quad[3]):
            return True
    outline = [*left, *right[::-1], left[0]]
    return _nearest(q, np.array(outline))[0] <= margin


def reference(batches, moving=0.5, tol=1.0, radius=1.0, ttc=1.0, spacing=0.25, margin=0.25):
    interpreter = DoubleEdgeInterpreter()
    rows = []
    for output, batch in batches:
        o, lab = output.lanes, batch.labels
        g = lab.lanes
        for b in range(output.batch_size):
            tp = batch.sensors.target_point[b]
            gt_path = interpreter.plan_path(g.points[b], g.plan[b], g.valid[b], target_point=tp)[0].double().numpy()
            if len(gt_path) == 0:
                continue
            path = interpreter.plan_path(o.points[b], o.plan[b] > 0, o.exist[b] > 0, target_point=tp)[0]
            path = path.double().numpy()
            v = float(output.speed[b])
            is_moving = v > moving
            red = int(lab.signal[b]) == Signal.RED and is_moving and float(lab.target_speed[b]) <= moving
            if len(path) == 0:
                rows.append((0.0, False, False, red, 0.0))
                continue
            gs = _samples(gt_path, spacing)
            rc = sum(_nearest(q, path)[0] <= tol for q in gs) / len(gs)
            ego_arc = _nearest((0.0, 0.0), path)[1]
            hits = {1: False, 2: False}
            pts = g.points[b].double().numpy()
            agents = lab.occ_agent[b].numpy()
            for lane in range(pts.shape[0]):
                for j in range(pts.shape[2]):
                    if not g.valid[b, lane]:
                        continue
                    mid = tuple(0.5 * (pts[lane, 0, j, :2] + pts[lane, 1, j, :2]))
                    d, s = _nearest(mid, path)
                    for kind in (1, 2):
                        if kind in agents[lane, :, j] and is_moving and d <= radius and 0 <= s - ego_arc <= v * ttc:
                            hits[kind] = True
            ps = _samples(path, spacing)
            lanes = [k for k in range(pts.shape[0]) if g.valid[b, k] and g.direction[b, k]]
            off = 0
            for q in ps:
                left_right = [([tuple(p[:2]) for p in pts[k, 0]], [tuple(p[:2]) for p in pts[k, 1]]) for k in lanes]
                off += not any(_on_lane(q, le, ri, margin) for le, ri in left_right)
            rows.append((rc, hits[1], hits[2], red, off / len(ps)))
    if not rows:
        return {k: float("nan") for k in KEYS}
    out = dict.fromkeys(KEYS, 0.0)
    for rc, veh, ped, red, share in rows:
        penalty = (1 - share) * (0.6 if veh else 1) * (0.5 if ped else 1) * (0.7 if red else 1)
        for key, value in zip(KEYS, (rc, penalty, rc * penalty, veh, ped, red, share > 0, share), strict=True):
            out[key] += float(value) / len(rows)
    return out


def _metric(batches, **kwargs):
    metric = DrivingScoreProxy(**kwargs)
    for output, batch in batches:
        metric.update(output, batch)
    return {k: float(v) for k, v in metric.compute().items()}


def assert_same(actual, expected):
    assert set(actual) == set(expected)
    for key, value in expected.items():
        if math.isnan(value):
            assert math.isnan(actual[key]), key
        else:
            assert actual[key] == pytest.approx(value, abs=1e-6), (key, actual[key], value)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_against_reference_on_random_roads(seed):
    batches = [road_pair(seed * 10 + k, batch=4) for k in range(3)]
    result = _metric(batches)
    assert_same(result, reference(batches))
    assert 0 < result["RC_proxy"] <= 1 and 0 < result["DS_proxy"] <= result["RC_proxy"]


def test_random_roads_exercise_every_event():
    batches = [road_pair(k, batch=4) for k in range(12)]
    result = _metric(batches)
    for key in ("rate_collision_vehicle", "rate_collision_pedestrian", "rate_red_light", "rate_off_lane"):
        assert 0 < result[key] < 1, key
    assert 0 < result["RC_proxy"] < 1 and 0 < result["IS_proxy"] < 1


def _perfect(batch: LFPBatch, speed):
    g = batch.labels.lanes

    def logit(x):
        return torch.where(x, 4.0, -4.0)

    return make_output(g.points, logit(g.occ), logit(g.plan), logit(g.intersection), logit(g.direction),
                       logit(g.valid), speed, torch.zeros(batch.batch_size, 4))  # fmt: skip


def test_ground_truth_as_prediction_completes_the_route_on_lane():
    _, batch = road_pair(3, batch=6)
    result = _metric([(_perfect(batch, batch.labels.target_speed), batch)])
    assert result["RC_proxy"] == 1.0 and result["off_lane_share"] == 0.0 and result["rate_red_light"] == 0.0
    standing = _metric([(_perfect(batch, torch.zeros(6)), batch)])
    assert standing["IS_proxy"] == 1.0 and standing["DS_proxy"] == 1.0


def test_red_light_and_collision_are_penalised():
    _, batch = road_pair(4, batch=1)
    labels = batch.labels
    clear = dataclasses.replace(
        labels,
        signal=torch.tensor([int(Signal.RED)]),
        target_speed=torch.tensor([0.0]),
        occ_agent=torch.zeros_like(labels.occ_agent),
        lanes=dataclasses.replace(labels.lanes, occ=torch.zeros_like(labels.lanes.occ)),
    )
    clear_batch = LFPBatch(batch.sensors, clear)
    moving = _metric([(_perfect(clear_batch, torch.tensor([8.0])), clear_batch)])
    assert moving["rate_red_light"] == 1.0 and moving["IS_proxy"] == pytest.approx(0.7)
    stopped = _metric([(_perfect(clear_batch, torch.tensor([0.0])), clear_batch)])
    assert stopped["rate_red_light"] == 0.0 and stopped["IS_proxy"] == 1.0
    # a pedestrian on the route 5 m ahead: a hit at 8 m/s (TTC 0.6 s), not at 2 m/s (TTC 2.5 s)
    g = clear.lanes
    stations = 0.5 * (g.points[0, 0, 0] + g.points[0, 1, 0])
    j = int(torch.argmin((stations[:, 0] - 5.0).abs()))
    agents = torch.zeros_like(clear.occ_agent)
    agents[0, 0, :, j] = 2
    walker = dataclasses.replace(clear, signal=torch.tensor([int(Signal.GREEN)]), occ_agent=agents,
                                 lanes=dataclasses.replace(g, occ=agents > 0))  # fmt: skip
    walker_batch = LFPBatch(batch.sensors, walker)
    fast = _metric([(_perfect(walker_batch, torch.tensor([8.0])), walker_batch)])
    slow = _metric([(_perfect(walker_batch, torch.tensor([2.0])), walker_batch)])
    assert float(stations[j, 0]) < 8.0
    assert fast["rate_collision_pedestrian"] == 1.0 and fast["IS_proxy"] == pytest.approx(0.5)
    assert slow["rate_collision_pedestrian"] == 0.0 and slow["rate_collision_vehicle"] == 0.0


def test_shifted_path_is_off_lane_and_uncovered():
    _, batch = road_pair(5, batch=1)
    perfect = _perfect(batch, torch.tensor([0.0]))
    shifted = dataclasses.replace(
        perfect, lanes=dataclasses.replace(perfect.lanes, points=perfect.lanes.points + torch.tensor([0.0, 30.0, 0.0]))
    )
    result = _metric([(shifted, batch)])
    assert result["RC_proxy"] == 0.0 and result["off_lane_share"] == 1.0
    assert result["IS_proxy"] == 0.0 and result["DS_proxy"] == 0.0  # all of the path off lane: 1 − 1


def test_edge_cases_match_reference():
    output, batch = road_pair(6, batch=3)
    labels = batch.labels
    no_gt = LFPBatch(batch.sensors, dataclasses.replace(
        labels, lanes=dataclasses.replace(labels.lanes, valid=torch.zeros_like(labels.lanes.valid))))  # fmt: skip
    result = _metric([(output, no_gt)])
    assert all(math.isnan(v) for v in result.values())
    no_pred = dataclasses.replace(
        output, lanes=dataclasses.replace(output.lanes, exist=torch.full_like(output.lanes.exist, -1.0))
    )
    result = _metric([(no_pred, batch)])
    assert result["RC_proxy"] == 0.0 and result["DS_proxy"] == 0.0 and result["off_lane_share"] == 0.0
    assert_same(result, reference([(no_pred, batch)]))
    one = road_pair(7, batch=2, n_lanes=1)
    assert_same(_metric([one]), reference([one]))


def test_bad_arguments():
    with pytest.raises(ValueError, match="coverage_tolerance"):
        DrivingScoreProxy(coverage_tolerance=0)
