"""Leaderboard-1.0 rules of ``closed_loop.scoring`` and ``closed_loop.scoring.results``, one test per rule.

Sources, branch ``leaderboard-1.0``: carla-simulator/leaderboard at 2165f5e (``leaderboard/utils/
statistics_manager.py``, ``leaderboard/scenarios/route_scenario.py``, ``leaderboard/scenarios/scenario_manager.py``)
and carla-simulator/scenario_runner at b9c342e (``srunner/scenariomanager/scenarioatomics/atomic_criteria.py``,
``srunner/scenariomanager/timer.py``, ``srunner/scenarios/basic_scenario.py``). Each stream is a few hand-made
ticks; the expected DS / RC / IS / status in each docstring are worked out from those lines, not from the code
under test.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from lfp_lightning.closed_loop.scoring.results import (
    global_record,
    infraction_rates,
    pooled_rates,
    results_document,
    route_record,
)
from lfp_lightning.closed_loop.scoring.scoring import (
    MAP_OBJECT_ID,
    CollisionKind,
    ContactEvent,
    Infraction,
    InfractionKind,
    RouteScore,
    RouteScorer,
    RouteStatus,
    StepObservation,
)

ROUTE = np.stack([np.arange(0.0, 101.0), np.zeros(101)], axis=1)  # 100 m along +x, points 1 m apart
VEHICLE = CollisionKind.VEHICLE


def tick(t: float, x: float, y: float = 0.0, speed: float = 10.0, **events) -> StepObservation:
    return StepObservation(t, (x, y), speed, **events)


def feed(scorer: RouteScorer, steps: list[StepObservation]) -> int:
    """Feed ``steps`` until the scorer ends the route; the number of ticks it scored."""
    for k, step in enumerate(steps):
        if scorer.update(step):
            return k + 1
    return len(steps)


def along(xs, y: float = 0.0, dt: float = 0.05, **events_at) -> list[StepObservation]:
    """One tick per x, ``dt`` apart; ``events_at[name] = {tick: value}``."""
    return [
        tick(k * dt, float(x), y, **{name: table[k] for name, table in events_at.items() if k in table})
        for k, x in enumerate(xs)
    ]


# --------------------------------------------------------------------------------------------- InRouteTest
def test_in_route_exactly_30_m_from_the_route_is_a_deviation():
    """atomic_criteria.py:1542-1544: the ego is on route only when the closest distance is ``< offroad_max``
    (30 m, route_scenario.py:534-537); 1560-1580: otherwise a ROUTE_DEVIATION that fails the test.

    Tick 2 at (0, 30): the closest of points 0..5 is point 0 at exactly 30 m → deviation. No point passed
    (RouteCompletionTest needs a positive dot product, 1654) → RC 0, DS 0, IS 1, "Failed - Agent deviated".
    At 29.99 m the route goes on."""
    scorer = RouteScorer("r", ROUTE)
    assert feed(scorer, [tick(0.0, 0.0), tick(0.05, 0.0, 29.99), tick(0.1, 0.0, 30.0)]) == 3
    score = scorer.finish()
    assert score.status == RouteStatus.DEVIATED and score.count(InfractionKind.ROUTE_DEVIATION) == 1
    assert (score.route_completion, score.penalty, score.driving_score) == (0.0, 1.0, 0.0)


@pytest.mark.parametrize("offset", [15.0, 20.0])
def test_in_route_driving_15_m_or_more_off_over_30_percent_of_the_route_is_a_deviation(offset):
    """atomic_criteria.py:1480-1482 (``offroad_min`` = 30 / 2 = 15 m), 1544 (safe only below 15 m),
    1547-1558 (advancing while not safe adds the advanced route length; more than ``MAX_ROUTE_PERCENTAGE``
    (30 %, 1469) of the route is a deviation).

    A parallel drift at y = offset, 1 m per tick from x = 0: from x = 1 on, each tick moves InRouteTest's index
    from x − 1 to x (closest point, distance = offset) and adds 1 m; at x = 31 the sum is 31 m of 100 > 30 %:
    deviation. RouteCompletionTest (window 2, 1646) has passed points 0..30 by then: RC 30, DS 30, IS 1."""
    scorer = RouteScorer("r", ROUTE)
    assert feed(scorer, along(np.arange(0.0, 101.0), y=offset)) == 32  # the tick at x = 31
    score = scorer.finish()
    assert score.status == RouteStatus.DEVIATED
    assert score.infractions[-1].position == (31.0, offset)
    assert score.route_completion == pytest.approx(30.0) and score.driving_score == pytest.approx(30.0)


def test_in_route_just_inside_15_m_never_deviates_and_exactly_30_percent_is_allowed():
    """atomic_criteria.py:1544 (14.99 m is safe: nothing is added) and 1555 (``> MAX_ROUTE_PERCENTAGE``:
    exactly 30 % is not a deviation).

    Stream A: y = 14.99 for x = 0..100: never a deviation (the stream ends, the route is not completed: 14.99 m
    from the end > 10 m, 1665). Stream B: y = 20 for x = 0..30 (30 m added, 30 % of 100), then back on the
    route, x = 31..102: no deviation; point 100 is passed at x = 101 (RC 100 > 99 within 10 m: completed,
    1665-1670) and the route ends on the next tick, x = 102 (1672-1673): Completed, DS 100."""
    drift = RouteScorer("a", ROUTE)
    assert feed(drift, along(np.arange(0.0, 101.0), y=14.99)) == 101 and not drift.done
    assert drift.finish().status == RouteStatus.FAILED
    back = RouteScorer("b", ROUTE)
    xs = np.arange(0.0, 103.0)
    steps = [tick(0.05 * k, float(x), 20.0 if x <= 30 else 0.0) for k, x in enumerate(xs)]
    assert feed(back, steps) == 103  # ends on the tick at x = 102
    score = back.finish()
    assert score.status == RouteStatus.COMPLETED and score.driving_score == 100.0 and score.infractions == []


# --------------------------------------------------------------------------------------------- Timeout
def test_timeout_is_the_integer_budget_over_the_dense_route_and_fires_when_strictly_greater():
    """route_scenario.py:51-52, 260-272: ``int(0.8 × L + 5)`` with L the dense route's length, summed with 3-D
    ``Location.distance``; timer.py:103, 107-126: the clock starts at the first tick and the TimeOut node
    succeeds when elapsed > timeout; statistics_manager.py:143-145: "Route timeout." and "Agent timed out".

    Route 0..50 m plus a point at 50.9: L = 50.9, 0.8 × 50.9 + 5 = 45.72 → 45 s. Ticks at t = 10, 55, 55.05
    (elapsed 0, 45, 45.05): the third ends it. The ego stands at x = 0 (speed 1 m/s: not blocked): RC 0, IS 1,
    DS 0, "Failed - Agent timed out". A route rising 40 m over 30 m has L = 50: 45 s."""
    route = np.concatenate([ROUTE[:51], [[50.9, 0.0]]])
    scorer = RouteScorer("r", route)
    assert scorer.timeout_s == 45.0
    assert feed(scorer, [tick(10.0, 0.0, speed=1.0), tick(55.0, 0.0, speed=1.0), tick(55.05, 0.0, speed=1.0)]) == 3
    score = scorer.finish()
    assert score.status == RouteStatus.TIMED_OUT and score.count(InfractionKind.ROUTE_TIMEOUT) == 1
    assert (score.route_completion, score.penalty, score.driving_score) == (0.0, 1.0, 0.0)
    assert RouteScorer("hill", [[0.0, 0.0, 0.0], [30.0, 0.0, 40.0]]).timeout_s == 45.0


# --------------------------------------------------------------------------------------------- RouteCompletionTest
def test_completion_is_reported_on_the_next_tick_and_that_tick_counts():
    """atomic_criteria.py:1665-1670: on the tick the ego is past the route with RC > 99 and within 10 m of the end,
    RC becomes 100 but the criterion still returns RUNNING; 1672-1673: it returns SUCCESS on the next tick, which
    ends the parallel criteria tree (basic_scenario.py:237-240, 250; scenario_manager.py:164-173). All other
    criteria tick in that last tick too, so a collision there counts (statistics_manager.py:159-161).

    0.5 m per tick: point 100 is passed at x = 100.5 (tick 201). Tick 202 (x = 101) touches a vehicle: counted,
    and the route ends there; tick 203 is not scored. RC 100, IS 0.6, DS 60, Completed."""
    scorer = RouteScorer("r", ROUTE)
    xs = np.arange(0.0, 102.0, 0.5)  # x = 0 .. 101.5, ticks 0 .. 203
    touch = (ContactEvent("v1", VEHICLE),)
    steps = along(xs, contacts={202: touch, 203: (ContactEvent("v2", VEHICLE),)})
    assert feed(scorer, steps[:202]) == 202 and scorer.completed and not scorer.done
    assert feed(scorer, steps[202:]) == 1
    score = scorer.finish()
    assert score.status == RouteStatus.COMPLETED and score.count(InfractionKind.COLLISION_VEHICLE) == 1
    assert score.route_completion == 100.0 and score.penalty == pytest.approx(0.6)
    assert score.driving_score == pytest.approx(60.0)


def test_completed_route_stays_completed_when_the_last_tick_times_out_or_deviates():
    """statistics_manager.py:143-145 lists the timeout, 171-173 the deviation, but 183-185 and 199-200 make a
    route whose ROUTE_COMPLETED event exists "Completed" with RC 100 whatever else happened; deviation and
    timeout carry no penalty.

    Completion at x = 100.5, t = 85 (elapsed 85 s: not > 85, the budget of this 100 m route); the next tick,
    t = 85.05, is 40 m to the side: timed out and deviated in the same tick, yet RC 100, IS 1, DS 100,
    Completed, with one "route_timeout" and one "route_dev" entry."""
    scorer = RouteScorer("r", ROUTE)
    xs = np.arange(0.0, 101.0, 0.5)
    steps = [tick(85.0 * k / (len(xs) - 1), float(x)) for k, x in enumerate(xs)] + [tick(85.05, 100.5, 40.0)]
    assert feed(scorer, steps) == len(steps)
    score = scorer.finish()
    assert score.status == RouteStatus.COMPLETED and score.driving_score == 100.0
    assert score.count(InfractionKind.ROUTE_TIMEOUT) == 1 and score.count(InfractionKind.ROUTE_DEVIATION) == 1


def test_when_several_end_the_route_in_one_tick_the_status_is_statistics_managers_last():
    """statistics_manager.py:143-145 sets "Agent timed out", then the events in route_scenario.py:553-559's
    criteria order: 171-173 "Agent deviated from the route", 179-181 "Agent got blocked"; the last one set wins.

    A: tick 2 at t = 85.05 (> 85 s) and 40 m off: timed out and deviated → "Failed - Agent deviated from the
    route". B: standing still 40 m off the route at t = 180.05 after a last valid tick at t = 0: deviated and
    blocked → "Failed - Agent got blocked". Both RC 0, DS 0."""
    a = RouteScorer("a", ROUTE)
    assert feed(a, [tick(0.0, 0.0), tick(85.05, 0.0, 40.0)]) == 2
    assert a.finish().status == RouteStatus.DEVIATED
    b = RouteScorer("b", ROUTE, timeout_s=1000.0)
    assert feed(b, [tick(0.0, 0.0), tick(180.05, 0.0, 40.0, speed=0.0)]) == 2
    score = b.finish()
    assert score.status == RouteStatus.BLOCKED and score.count(InfractionKind.ROUTE_DEVIATION) == 1
    assert score.driving_score == 0.0


# --------------------------------------------------------------------------------------------- RunningRedLightTest
def test_red_light_is_never_counted_twice_in_a_row():
    """atomic_criteria.py:1771-1772 (skip the light last counted), 1819 (it becomes the last one);
    statistics_manager.py:25, 167-169 (0.70 each).

    Light A at ticks 10 and 11 (one count), B at 20, A again at 30 (B was last: counts): 3 × 0.7 → IS 0.343;
    the drive completes at tick 201 and ends at tick 202: RC 100, DS 34.3, Completed."""
    scorer = RouteScorer("r", ROUTE)
    lights = {10: ("A",), 11: ("A",), 20: ("B",), 30: ("A",)}
    assert feed(scorer, along(np.arange(0.0, 102.0, 0.5), red_lights=lights)) == 203
    score = scorer.finish()
    assert score.count(InfractionKind.RED_LIGHT) == 3 and score.status == RouteStatus.COMPLETED
    assert score.penalty == pytest.approx(0.343) and score.driving_score == pytest.approx(34.3)


# --------------------------------------------------------------------------------------------- CollisionTest
def test_same_actor_is_ignored_until_more_than_5_s_after_its_count():
    """atomic_criteria.py:301 (``MAX_ID_TIME`` 5 s), 347-348 (forgotten when ``time − collision_time > 5``),
    376-377 (a contact with the last actor is ignored), 341-343 (places farther than 5 m forgotten).

    v1 at (0, t 0) counts; at (10, t 5.0) it is still the last actor (5 − 0 is not > 5): ignored; at (20, t 5.05)
    it counts again. Two vehicle collisions: IS 0.36. RC: points passed up to 2 then 4 (window 2): RC 4,
    DS 1.44; the stream ends before completion: "Failed"."""
    scorer = RouteScorer("r", ROUTE)
    touch = (ContactEvent("v1", VEHICLE),)
    feed(scorer, [tick(0.0, 0.0, contacts=touch), tick(5.0, 10.0, contacts=touch), tick(5.05, 20.0, contacts=touch)])
    score = scorer.finish()
    assert score.count(InfractionKind.COLLISION_VEHICLE) == 2 and score.penalty == pytest.approx(0.36)
    assert score.route_completion == pytest.approx(4.0) and score.driving_score == pytest.approx(1.44)
    assert score.status == RouteStatus.FAILED


def test_contact_within_3_m_of_a_counted_spot_is_ignored_and_spots_are_forgotten_beyond_5_m():
    """atomic_criteria.py:299-300 (3 m, 5 m), 393-400 (any actor within 3 m of a registered spot is ignored),
    335-345 (spots farther than 5 m are dropped each tick).

    v1 at x = 0 counts; p1 at x = 3.0 (3 m: ignored); the ego goes to x = 6 (spot 0 forgotten) and back to
    x = 3, where v2 counts. IS 0.36, no pedestrian collision."""
    scorer = RouteScorer("r", ROUTE)
    feed(
        scorer,
        [
            tick(0.0, 0.0, contacts=(ContactEvent("v1", VEHICLE),)),
            tick(0.05, 3.0, contacts=(ContactEvent("p1", CollisionKind.PEDESTRIAN),)),
            tick(0.1, 6.0),
            tick(0.15, 3.0, contacts=(ContactEvent("v2", VEHICLE),)),
        ],
    )
    score = scorer.finish()
    assert score.count(InfractionKind.COLLISION_VEHICLE) == 2 and score.count(InfractionKind.COLLISION_PEDESTRIAN) == 0
    assert score.penalty == pytest.approx(0.36)


def test_map_objects_are_never_the_last_actor_but_refresh_the_collision_time():
    """atomic_criteria.py:434-436: id 0 (map objects) is never stored as ``last_id``; 429: every counted collision
    sets ``collision_time``, which 347 compares with for the last actor.

    A: the map at x = 0 and again at x = 4 (4 m > 3 m from the spot): two layout collisions, 0.65² = 0.4225.
    B: v1 at t 0, the map at t 4 (x 10), v1 at t 6 (x 20): 6 − 4 is not > 5, v1 is still the last actor:
    ignored. 0.60 × 0.65 = 0.39."""
    wall = (ContactEvent(MAP_OBJECT_ID, CollisionKind.STATIC),)
    a = RouteScorer("a", ROUTE)
    feed(a, [tick(0.0, 0.0, contacts=wall), tick(0.05, 4.0, contacts=wall)])
    assert a.finish().count(InfractionKind.COLLISION_LAYOUT) == 2
    assert a.finish().penalty == pytest.approx(0.4225)
    b = RouteScorer("b", ROUTE)
    v1 = (ContactEvent("v1", VEHICLE),)
    feed(b, [tick(0.0, 0.0, contacts=v1), tick(4.0, 10.0, contacts=wall), tick(6.0, 20.0, contacts=v1)])
    score = b.finish()
    assert score.count(InfractionKind.COLLISION_VEHICLE) == 1 and score.count(InfractionKind.COLLISION_LAYOUT) == 1
    assert score.penalty == pytest.approx(0.39)


# --------------------------------------------------------------------------------------------- OutsideRouteLanesTest
def test_outside_lanes_has_its_own_index_three_points_ahead():
    """atomic_criteria.py:1054 (``WINDOWS_SIZE`` 3), 1105-1128 (points current+1 .. current+3 by dot product,
    each passed one adds the distance from the previous; off-lane distance when off now), 1213 and
    statistics_manager.py:163-165 (penalty × (1 − percentage / 100)).

    0.5 m per tick on the lanes to x = 10.5 (points 1..10 passed: 10 m), then three ticks off the lanes, 3 m
    each (x = 13.5, 16.5, 19.5): this test passes 3 points per tick (9 m off of 19 m), route completion only 2
    (RC 16). IS = 1 − 9/19 = 0.5263, DS = 16 × 10/19 = 8.42. (Counting route-completion progress instead
    would give 6 of 16 m, IS 0.625.)"""
    scorer = RouteScorer("r", ROUTE)
    xs = [*np.arange(0.0, 11.0, 0.5), 13.5, 16.5, 19.5]
    off = {k: True for k in range(len(xs) - 3, len(xs))}
    feed(scorer, along(xs, off_route_lanes=off))
    score = scorer.finish()
    assert score.route_completion == pytest.approx(16.0)
    assert score.outside_lanes_share == pytest.approx(9 / 19) and score.penalty == pytest.approx(10 / 19)
    assert score.driving_score == pytest.approx(16 * 10 / 19) and score.count(InfractionKind.OUTSIDE_ROUTE_LANES) == 1


def test_outside_lanes_adds_the_straight_line_between_passed_points():
    """atomic_criteria.py:1116-1124: when a point is passed, the distance added is ``current_index_location.
    distance(index_location)`` from the point last passed: a straight line when points in between are not.

    Route (0,0) → (1,0) → (1,2) → (2,2) → (20,2) (1 m points on the last leg; point 1 faces +y). At (1.5, −0.5),
    off the lanes, point 1 is not passed (its dot product is −0.5) but point 2 is: √5 m off. Then at (3.5, 2), on
    the lanes, points 3 and 4 are passed: +2 m. IS = 1 − √5 / (√5 + 2) = 0.4721 (along the route it would be
    1 − 3/5 = 0.4). Route completion passes points 2 then 4: RC = 100 × 5 / 22 m."""
    route = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 2.0], *[[x, 2.0] for x in range(2, 21)]])
    scorer = RouteScorer("r", route)
    feed(scorer, [tick(0.0, 0.0), tick(0.05, 1.5, -0.5, off_route_lanes=True), tick(0.1, 3.5, 2.0)])
    score = scorer.finish()
    root5 = math.sqrt(5.0)
    assert score.penalty == pytest.approx(1 - root5 / (root5 + 2))
    assert score.route_completion == pytest.approx(100 * 5 / 22)


# --------------------------------------------------------------------------------------------- Blocked
def test_blocked_counts_from_the_last_tick_at_or_above_0_1_mps():
    """atomic_criteria.py:469-483: below 0.1 m/s the time since ``_time_last_valid_state`` is checked (> 180 s
    fails, route_scenario.py:547-551); that time is set by every other tick — at or above 0.1 m/s, and the first
    tick, when it is still unset.

    A: 1 m/s at t 0, stopped from t 0.05: at t 180.0 (180 s since t 0) still running, at t 180.04 blocked.
    B: stopped from the first tick t 0, 0.1 m/s at t 100: at t 280.0 running, at t 280.01 blocked. Both RC 0,
    DS 0, "Failed - Agent got blocked"."""
    a = RouteScorer("a", ROUTE, timeout_s=1000.0)
    steps = [tick(0.0, 0.0, speed=1.0), tick(0.05, 0.0, speed=0.0), tick(180.0, 0.0, speed=0.0)]
    assert feed(a, [*steps, tick(180.04, 0.0, speed=0.0)]) == 4
    b = RouteScorer("b", ROUTE, timeout_s=1000.0)
    speeds = [(0.0, 0.0), (100.0, 0.1), (280.0, 0.0), (280.01, 0.0)]
    assert feed(b, [tick(t, 0.0, speed=v) for t, v in speeds]) == 4
    for score in (a.finish(), b.finish()):
        assert score.status == RouteStatus.BLOCKED and score.count(InfractionKind.VEHICLE_BLOCKED) == 1
        assert score.driving_score == 0.0


# --------------------------------------------------------------------------------------------- statistics_manager
def _score(route_id: str, status: RouteStatus, rc: float, penalty: float, length: float, **counts: int) -> RouteScore:
    infractions = [
        Infraction(InfractionKind(kind), 1.0, f"{kind} {k}", (0.0, 0.0)) for kind, n in counts.items() for k in range(n)
    ]
    return RouteScore(route_id, status, rc, penalty, length, 10.0, infractions)


def test_global_means_divide_by_the_routes_of_the_suite_and_missing_routes_are_not_eligible():
    """statistics_manager.py:219-223 and 251-252 (sums over the records / ``total_routes``), 257-263 (std over
    ``total_routes − 1``), 328-333 (fewer records than routes: "Finished with missing data", not eligible).

    Routes a (Completed, RC 100, IS 0.7: DS 70) and b (timed out, RC 50, IS 1: DS 50) of a suite of 3:
    DS (70 + 50) / 3 = 40, RC 50, IS 1.7 / 3; DS std √(((70 − 40)² + (50 − 40)²) / 2) = √500."""
    scores = [
        _score("a", RouteStatus.COMPLETED, 100.0, 0.7, 100.0, red_light=1),
        _score("b", RouteStatus.TIMED_OUT, 50.0, 1.0, 100.0, route_timeout=1),
    ]
    doc = results_document(scores, total_routes=3)
    record = doc["_checkpoint"]["global_record"]
    assert record["scores"]["score_composed"] == pytest.approx(40.0)
    assert record["scores"]["score_route"] == pytest.approx(50.0)
    assert record["scores"]["score_penalty"] == pytest.approx(1.7 / 3)
    assert record["scores_std_dev"]["score_composed"] == pytest.approx(math.sqrt(500.0))
    assert (doc["entry_status"], doc["eligible"], doc["_checkpoint"]["progress"]) == (
        "Finished with missing data",
        False,
        [2, 3],
    )
    assert record["status"] == "Failed" and record["meta"]["exceptions"] == [("b", 1, RouteStatus.TIMED_OUT.value)]


def test_entry_status_agent_errors_and_finished():
    """statistics_manager.py:322-342: with every route recorded, "Finished with agent errors" when a route's status
    contains "Agent" (still eligible), else "Finished"; 254-256: a suite of one route has "NaN" std."""
    done = _score("a", RouteStatus.COMPLETED, 100.0, 1.0, 100.0)
    failed = _score("b", RouteStatus.DEVIATED, 20.0, 1.0, 100.0, route_dev=1)
    doc = results_document([done, failed], total_routes=2)
    assert (doc["entry_status"], doc["eligible"]) == ("Finished with agent errors", True)
    one = results_document([done], total_routes=1)
    assert (one["entry_status"], one["eligible"]) == ("Finished", True)
    assert one["_checkpoint"]["global_record"]["scores_std_dev"]["score_composed"] == "NaN"


def test_infractions_per_km_sum_per_route_rates_and_skip_routes_without_completion():
    """statistics_manager.py:229-241: per key, the sum over routes of count / (RC / 100 × route_length / 1000),
    skipping routes with RC = 0.

    a: 1 red light, RC 100 of 100 m → 10 /km; b: 1 red light, RC 50 of 400 m → 5 /km; c: RC 0 with 3 vehicle
    collisions, skipped. Red 15 /km, vehicle 0 /km (the JSON "values" too). The project's pooled rate over
    0.1 + 0.2 + 0.001 km (c counts 1 m): 2 / 0.301 red, 3 / 0.301 vehicle."""
    scores = [
        _score("a", RouteStatus.COMPLETED, 100.0, 0.7, 100.0, red_light=1),
        _score("b", RouteStatus.TIMED_OUT, 50.0, 0.7, 400.0, red_light=1, route_timeout=1),
        _score("c", RouteStatus.BLOCKED, 0.0, 0.216, 400.0, collisions_vehicle=3, vehicle_blocked=1),
    ]
    rates = infraction_rates(scores)
    assert rates["red_light"] == pytest.approx(15.0) and rates["collisions_vehicle"] == 0.0
    assert rates["route_timeout"] == pytest.approx(5.0) and rates["vehicle_blocked"] == 0.0
    assert global_record(scores)["infractions"] == rates
    doc = results_document(scores)
    assert doc["values"][6] == "15.000" and doc["values"][4] == "0.000"  # red lights, vehicle collisions
    pooled = pooled_rates(scores)
    assert pooled["red_light"] == pytest.approx(2 / 0.301) and pooled["collisions_vehicle"] == pytest.approx(3 / 0.301)


def test_route_length_is_the_trajectory_length():
    """statistics_manager.py:63-76, 140: ``meta.route_length`` sums 3-D distances between the route's trajectory
    points (the XML waypoints), not the dense route, and 240 divides by it; the timeout still uses the dense
    route (route_scenario.py:260-272).

    Dense route 100 m, trajectory (0, 0, 0) → (30, 0, 40) = 50 m; a completed drive with one red light: route
    length 50, 1 / 0.05 km = 20 red lights per km, timeout int(85) = 85 s."""
    scorer = RouteScorer("r", ROUTE, trajectory=[[0.0, 0.0, 0.0], [30.0, 0.0, 40.0]])
    assert scorer.timeout_s == 85.0
    feed(scorer, along(np.arange(0.0, 102.0, 0.5), red_lights={10: ("x",)}))
    score = scorer.finish()
    assert score.status == RouteStatus.COMPLETED and score.route_length_m == pytest.approx(50.0)
    assert route_record(0, score)["meta"]["route_length"] == pytest.approx(50.0)
    assert global_record([score])["infractions"]["red_light"] == pytest.approx(20.0)
