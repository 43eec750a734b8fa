"""Leaderboard-1.0 scoring on hand-made trajectories, against hand-computed DS / RC / IS."""

from __future__ import annotations

import json

import numpy as np
import pytest

from lfp_lightning.closed_loop.scoring.results import read_results, results_document, summary, write_results
from lfp_lightning.closed_loop.scoring.scoring import (
    CollisionKind,
    ContactEvent,
    InfractionKind,
    RouteScorer,
    RouteStatus,
    StepObservation,
    route_timeout_s,
)

DT = 0.05
ROUTE = np.stack([np.arange(0.0, 101.0), np.zeros(101)], axis=1)  # 100 m along +x, 1 m apart


def drive(scorer: RouteScorer, xs, ys=None, speed=10.0, t0=0.0, **events_at):
    """Feed one observation per position; ``events_at[name] = {step index: value}``."""
    ys = np.zeros(len(xs)) if ys is None else ys
    t = t0
    for k, (x, y) in enumerate(zip(xs, ys, strict=True)):
        t = t0 + k * DT
        fields = {name: table[k] for name, table in events_at.items() if k in table}
        if scorer.update(StepObservation(t, (float(x), float(y)), speed, **fields)):
            break
    return t


def straight(start=0.0, end=101.0, step=0.5):
    return np.arange(start, end, step)


def test_clean_drive_completes_with_full_score():
    scorer = RouteScorer("r", ROUTE)
    drive(scorer, straight())
    score = scorer.finish()
    assert score.status == RouteStatus.COMPLETED
    assert score.route_completion == 100.0 and score.penalty == 1.0 and score.driving_score == 100.0
    assert score.infractions == []


@pytest.mark.parametrize(
    ("event", "value", "kind", "coefficient"),
    [
        ("contacts", (ContactEvent("p1", CollisionKind.PEDESTRIAN),), InfractionKind.COLLISION_PEDESTRIAN, 0.50),
        ("contacts", (ContactEvent("v1", CollisionKind.VEHICLE),), InfractionKind.COLLISION_VEHICLE, 0.60),
        ("contacts", (ContactEvent("s1", CollisionKind.STATIC),), InfractionKind.COLLISION_LAYOUT, 0.65),
        ("red_lights", ("tls7:3",), InfractionKind.RED_LIGHT, 0.70),
        ("stop_signs", ("stop2",), InfractionKind.STOP_SIGN, 0.80),
    ],
)
def test_each_infraction_fires_once_with_its_coefficient(event, value, kind, coefficient):
    scorer = RouteScorer("r", ROUTE)
    drive(scorer, straight(), **{event: {40: value}})
    score = scorer.finish()
    assert score.count(kind) == 1
    assert len(score.infractions) == 1
    assert score.penalty == pytest.approx(coefficient)
    assert score.driving_score == pytest.approx(100.0 * coefficient)
    assert score.status == RouteStatus.COMPLETED


def test_penalties_multiply():
    scorer = RouteScorer("r", ROUTE)
    vehicle = (ContactEvent("v1", CollisionKind.VEHICLE),)
    drive(scorer, straight(), contacts={20: vehicle}, red_lights={100: ("a",), 150: ("b",)})
    assert scorer.finish().penalty == pytest.approx(0.6 * 0.7 * 0.7)


def test_touching_the_same_actor_for_two_seconds_counts_once():
    scorer = RouteScorer("r", ROUTE)
    touch = (ContactEvent("v1", CollisionKind.VEHICLE),)
    drive(scorer, straight(), contacts={k: touch for k in range(40, 80)})  # 2 s, 20 m of contact
    assert scorer.finish().count(InfractionKind.COLLISION_VEHICLE) == 1


def test_same_actor_counts_again_after_five_seconds_and_five_metres():
    scorer = RouteScorer("r", ROUTE)
    touch = (ContactEvent("v1", CollisionKind.VEHICLE),)
    # steps 0.5 m / 0.05 s apart: step 20 (x=10, t=1 s) and step 140 (x=70, t=7 s)
    drive(scorer, straight(), contacts={20: touch, 90: touch, 140: touch})
    score = scorer.finish()
    assert score.count(InfractionKind.COLLISION_VEHICLE) == 2  # step 90 is within 5 s of step 20
    assert score.penalty == pytest.approx(0.36)


def test_another_actor_within_three_metres_of_a_counted_collision_is_ignored():
    scorer = RouteScorer("r", ROUTE)
    xs = np.concatenate([np.full(10, 30.0), np.full(10, 32.0), np.full(10, 34.0), straight(34.5)])
    contacts = {
        0: (ContactEvent("v1", CollisionKind.VEHICLE),),
        12: (ContactEvent("v2", CollisionKind.VEHICLE),),  # 2 m from the first: ignored
        25: (ContactEvent("p3", CollisionKind.PEDESTRIAN),),  # 4 m away: counted
    }
    drive(scorer, xs, contacts=contacts)
    score = scorer.finish()
    assert score.count(InfractionKind.COLLISION_VEHICLE) == 1
    assert score.count(InfractionKind.COLLISION_PEDESTRIAN) == 1
    assert score.penalty == pytest.approx(0.6 * 0.5)


def test_off_route_lanes_scales_the_penalty_by_the_share_of_distance():
    scorer = RouteScorer("r", ROUTE)
    xs = straight()
    off = {k: True for k, x in enumerate(xs) if 20.0 < x <= 45.0}  # passes route points 20..44: 25 m of 100
    drive(scorer, xs, off_route_lanes=off)
    score = scorer.finish()
    assert score.outside_lanes_share == pytest.approx(0.25)
    assert score.penalty == pytest.approx(0.75)
    assert score.driving_score == pytest.approx(75.0)
    assert score.count(InfractionKind.OUTSIDE_ROUTE_LANES) == 1


def test_off_lane_share_is_relative_to_completed_route():
    scorer = RouteScorer("r", ROUTE)
    xs = np.concatenate([straight(0.0, 40.2), np.full(2000, 40.2)])
    off = {k: True for k, x in enumerate(xs[:81]) if x > 30.0}  # points 30..39 passed off-lane: 10 of 40 m
    drive(scorer, xs, speed=0.0, off_route_lanes=off)
    score = scorer.finish()
    assert score.route_completion == pytest.approx(40.0)
    assert score.penalty == pytest.approx(0.75)


def test_timeout_ends_the_route_and_keeps_partial_completion():
    scorer = RouteScorer("r", ROUTE)
    assert scorer.timeout_s == pytest.approx(0.8 * 100.0 + 5.0)
    xs = np.concatenate([straight(0.0, 50.2), np.full(4000, 50.2)])
    t = drive(scorer, xs, speed=0.0)
    score = scorer.finish()
    assert score.status == RouteStatus.TIMED_OUT
    assert t == pytest.approx(85.0 + DT)  # the first tick with more than 85 s elapsed (timer.py:103)
    assert score.route_completion == pytest.approx(50.0)
    assert score.count(InfractionKind.ROUTE_TIMEOUT) == 1
    assert score.penalty == 1.0 and score.driving_score == pytest.approx(50.0)


def test_blocked_ends_the_route_after_180_s_below_0_1_mps():
    scorer = RouteScorer("r", ROUTE, timeout_s=1000.0)
    t = drive(scorer, np.full(5000, 0.0), speed=0.05)
    score = scorer.finish()
    assert score.status == RouteStatus.BLOCKED
    assert 180.0 < t <= 180.0 + 2 * DT
    assert score.route_completion == 0.0 and score.count(InfractionKind.VEHICLE_BLOCKED) == 1


def test_moving_resets_the_blocked_timer():
    scorer = RouteScorer("r", ROUTE, timeout_s=1000.0)
    speeds = np.where(np.arange(5000) == 3000, 1.0, 0.05)  # a blip of motion at 150 s
    for k, v in enumerate(speeds[:4000]):
        if scorer.update(StepObservation(k * DT, (0.0, 0.0), float(v))):
            break
    assert scorer.status == RouteStatus.RUNNING  # 50 s since the blip < 180 s


def test_deviation_over_30_m_ends_the_route():
    scorer = RouteScorer("r", ROUTE)
    xs = np.concatenate([straight(0.0, 60.6), np.full(10, 60.5)])
    ys = np.concatenate([np.zeros(len(straight(0.0, 60.6))), np.linspace(5.0, 40.0, 10)])
    drive(scorer, xs, ys)
    score = scorer.finish()
    assert score.status == RouteStatus.DEVIATED
    assert score.count(InfractionKind.ROUTE_DEVIATION) == 1
    assert score.route_completion == pytest.approx(60.0)
    # the first step beyond 30 m ends it: y = 5 + 35 * k / 9 > 30 first at k = 7 (y = 32.2)
    assert score.infractions[-1].position[1] == pytest.approx(5.0 + 35.0 * 7 / 9)


def test_route_completion_advances_at_most_the_window_per_step():
    scorer = RouteScorer("r", ROUTE)
    drive(scorer, [0.5, 95.5, 95.5])  # a jump ahead passes only the next 2 points, and is a deviation
    assert scorer.route_completion == pytest.approx(2.0)
    assert scorer.status == RouteStatus.DEVIATED


def test_results_document_and_global_means(tmp_path):
    a = RouteScorer("a", ROUTE)
    drive(a, straight(), red_lights={10: ("x",)})
    b = RouteScorer("b", ROUTE)
    drive(b, np.concatenate([straight(0.0, 50.2), np.full(4000, 50.2)]), speed=0.0)
    scores = [a.finish(), b.finish()]
    means = summary(scores)
    assert means["DS"] == pytest.approx((70.0 + 50.0) / 2)
    assert means["RC"] == pytest.approx((100.0 + 50.0) / 2)
    assert means["IS"] == pytest.approx((0.7 + 1.0) / 2)
    doc = results_document(scores, total_routes=2, sensors=["gps"])
    path = write_results(tmp_path / "out" / "results.json", doc)
    loaded = json.loads(path.read_text())
    record = loaded["_checkpoint"]["global_record"]
    assert record["scores"]["score_composed"] == pytest.approx(60.0)
    assert record["status"] == "Failed"
    assert loaded["_checkpoint"]["progress"] == [2, 2] and loaded["entry_status"] == "Finished with agent errors"
    routes = loaded["_checkpoint"]["records"]
    assert [r["status"] for r in routes] == ["Completed", "Failed - Agent timed out"]
    assert len(routes[0]["infractions"]["red_light"]) == 1 and routes[1]["infractions"]["route_timeout"]
    # statistics_manager.py:240-241: the sum of per-route rates, 1 red light over route a's 0.1 km
    assert record["infractions"]["red_light"] == pytest.approx(1 / 0.1)
    assert not list((tmp_path / "out").glob("*.tmp"))

    again = read_results(path)  # what --resume reads back
    assert [(s.route_id, s.status, s.route_completion, s.penalty, s.driving_score) for s in again] == [
        (s.route_id, s.status, s.route_completion, s.penalty, s.driving_score) for s in scores
    ]
    for old, new in zip(scores, again, strict=True):
        assert [(i.kind, i.message) for i in new.infractions] == [(i.kind, i.message) for i in old.infractions]
        assert [i.time_s for i in new.infractions] == pytest.approx([i.time_s for i in old.infractions], abs=0.01)
    assert results_document(again, 2, ["gps"]) == doc
    with pytest.raises(ValueError, match="not a leaderboard results file"):
        read_results(tmp_path / "missing.json")


def test_bad_inputs_raise():
    with pytest.raises(ValueError, match="route_points"):
        RouteScorer("r", np.zeros((1, 2)))
    scorer = RouteScorer("r", ROUTE)
    with pytest.raises(ValueError, match="position"):
        scorer.update(StepObservation(0.0, (float("nan"), 0.0), 0.0))
    with pytest.raises(ValueError, match="summary"):
        summary([])
    with pytest.raises(ValueError, match="total_routes"):
        summary([scorer.finish()], total_routes=0)
    assert route_timeout_s(1000.0) == 805.0 and route_timeout_s(99.9) == 84.0  # int(84.92)
