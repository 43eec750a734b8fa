"""Closed-loop runner: scripted agents drive SimTown routes through SUMO and get leaderboard scores."""

from __future__ import annotations

import numpy as np
import pytest

from lfp_lightning.closed_loop.runner.ego_motion import SumoDriverMotion
from lfp_lightning.closed_loop.runner.expert import AlwaysBrakeAgent, RouteExpertAgent, SumoPassengerAgent
from lfp_lightning.closed_loop.runner.runner import ClosedLoopRunner, RunnerConfig, boxes_overlap
from lfp_lightning.closed_loop.scoring.scoring import InfractionKind, RouteStatus
from lfp_lightning.core.structures import Signal

EMPTY = RunnerConfig(seed=0, warmup_s=1.0, vehicles_per_lane_km=0.0, pedestrians_per_km=0.0)


def test_boxes_overlap_separating_axes():
    square = np.array([[1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0]])
    assert boxes_overlap(square, square + np.array([1.5, 0.0]))
    assert not boxes_overlap(square, square + np.array([2.1, 0.0]))
    diamond = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]]) + np.array([1.8, 1.8])
    assert not boxes_overlap(square, diamond)  # bounding boxes overlap, the shapes do not (corner: 1.6 > 1)
    assert boxes_overlap(square, diamond - [0.4, 0.4])  # corner (1, 1) inside: 0.4 + 0.4 <= 1


def test_expert_completes_a_short_route(eval_town, short_suite):
    route = short_suite[0]
    runner = ClosedLoopRunner(eval_town, config=EMPTY)
    score = runner.run_route(route, RouteExpertAgent())
    assert score.status == RouteStatus.COMPLETED, score.infractions
    assert score.route_completion > 90.0 and score.driving_score >= 90.0
    assert score.duration_s < 0.8 * route.length_m + 5.0
    assert runner.work_dir.is_dir() and not (runner.work_dir / route.route_id).exists()  # SUMO files removed
    runner.close()
    assert not runner.work_dir.exists()


def test_always_braking_gets_no_completion_and_times_out(eval_town, short_suite):
    route = short_suite[1]
    score = ClosedLoopRunner(eval_town, config=EMPTY).run_route(route, AlwaysBrakeAgent())
    assert score.route_completion < 2.0
    assert score.status == RouteStatus.TIMED_OUT  # int(0.8 s/m x ~70 m + 5 s) comes before 180 s of blocking
    # the first step with more than int(0.8 L + 5) s elapsed, L the dense route (route_scenario.py:272, timer.py:103);
    # SUMO's clock minus the start time is a float sum, so that step may read T plus a rounding error
    budget = int(0.8 * score.meta["dense_route_length"] + 5.0)
    assert score.meta["timeout"] == budget and budget < score.duration_s <= budget + 0.05 + 1e-6


class _Reckless(RouteExpertAgent):
    """Follows the route and sees neither lights nor actors."""

    def _signal(self, speed: float) -> Signal:
        return Signal.NONE

    def _occupied(self, path_world):
        return np.zeros(len(path_world), dtype=bool)


class _RamsABlocker(_Reckless):
    def attach_world(self, view):
        super().attach_world(view)
        route = view.route
        api = view.api
        api.vehicle.add(
            "blocker",
            f"lfp_{route.route_id}",
            typeID="ego_type",
            depart="now",
            departLane=str(int(route.segments[0].lane_id.rsplit("_", 1)[1])),
            departPos=f"{route.start_pos_m + 20.0:.2f}",
            departSpeed="0",
        )
        api.vehicle.setSpeedMode("blocker", 0)
        api.vehicle.setSpeed("blocker", 0.0)


def test_driving_through_a_standing_car_is_one_vehicle_collision(eval_town, short_suite):
    route = next(r for r in short_suite if r.segments[0].end_m > 30.0)  # a straight start of at least 30 m
    score = ClosedLoopRunner(eval_town, config=EMPTY).run_route(route, _RamsABlocker())
    assert score.count(InfractionKind.COLLISION_VEHICLE) == 1, score.infractions
    assert score.penalty == pytest.approx(0.6)


class _RunsTheRed(_Reckless):
    def attach_world(self, view):
        super().attach_world(view)
        for stop in view.route.stop_lines:
            state = view.api.trafficlight.getRedYellowGreenState(stop.tls_id)
            view.api.trafficlight.setRedYellowGreenState(stop.tls_id, "r" * len(state))


def test_crossing_a_red_stop_line_is_a_red_light_infraction(eval_town, short_suite):
    route = next(r for r in short_suite if len(r.stop_lines) == 1)
    score = ClosedLoopRunner(eval_town, config=EMPTY).run_route(route, _RunsTheRed())
    assert score.count(InfractionKind.RED_LIGHT) == 1, score.infractions
    assert score.status == RouteStatus.COMPLETED
    assert score.penalty == pytest.approx(0.7)


def test_the_expert_waits_at_the_same_red_light(eval_town, short_suite):
    route = next(r for r in short_suite if len(r.stop_lines) == 1)

    class Expert(RouteExpertAgent):
        def attach_world(self, view):
            super().attach_world(view)
            for stop in view.route.stop_lines:
                state = view.api.trafficlight.getRedYellowGreenState(stop.tls_id)
                view.api.trafficlight.setRedYellowGreenState(stop.tls_id, "r" * len(state))

    config = RunnerConfig(seed=0, warmup_s=1.0, vehicles_per_lane_km=0.0, pedestrians_per_km=0.0, max_steps=600)
    score = ClosedLoopRunner(eval_town, config=config).run_route(route, Expert())
    assert score.count(InfractionKind.RED_LIGHT) == 0
    assert 0.0 < score.route_completion < 100.0


@pytest.mark.slow
def test_expert_in_traffic_on_short_routes(eval_town, short_suite):
    runner = ClosedLoopRunner(eval_town, config=RunnerConfig(seed=0))
    scores = [runner.run_route(r, RouteExpertAgent(), i) for i, r in enumerate(short_suite[:6])]
    mean_ds = np.mean([s.driving_score for s in scores])
    assert mean_ds >= 75.0, [(s.status.value, s.driving_score) for s in scores]


def test_same_seed_same_closed_loop_run(eval_town, short_suite):
    config = RunnerConfig(seed=3, warmup_s=2.0, max_steps=120)
    runs = [ClosedLoopRunner(eval_town, config=config).run_route(short_suite[2], RouteExpertAgent()) for _ in range(2)]
    a, b = runs
    assert a.route_completion == b.route_completion and a.duration_s == b.duration_s
    assert [i.message for i in a.infractions] == [i.message for i in b.infractions]
    assert a.meta["steps"] == b.meta["steps"] == 120
    assert a.meta["final_position"] == b.meta["final_position"] and a.meta["final_speed"] > 0


class _DrivesOnTheLeft(_Reckless):
    """Follows the route shifted 8 m to its left: across the centre line, against the traffic."""

    def set_global_plan(self, global_plan_gps, global_plan_world_coord):
        super().set_global_plan(global_plan_gps, global_plan_world_coord)
        heading = np.gradient(self.route, axis=0)
        left = np.stack([-heading[:, 1], heading[:, 0]], axis=1) / np.linalg.norm(heading, axis=1, keepdims=True)
        self.route = self.route + 8.0 * left


def test_driving_outside_the_route_lanes_scales_the_penalty(eval_town, short_suite):
    route = short_suite[0]
    expert = ClosedLoopRunner(eval_town, config=EMPTY).run_route(route, RouteExpertAgent())
    assert expert.outside_lanes_share == 0.0
    score = ClosedLoopRunner(eval_town, config=EMPTY).run_route(route, _DrivesOnTheLeft())
    assert score.outside_lanes_share > 0.5
    assert score.count(InfractionKind.OUTSIDE_ROUTE_LANES) == 1
    assert score.penalty == pytest.approx(1.0 - score.outside_lanes_share)


def test_sumo_driver_completes_a_short_route_and_ignores_the_agents_controls(eval_town, short_suite):
    route = short_suite[0]
    runner = ClosedLoopRunner(eval_town, config=EMPTY)
    score = runner.run_route(route, SumoPassengerAgent(), motion=SumoDriverMotion(runner.vehicle))
    assert score.status == RouteStatus.COMPLETED, score.infractions  # the passenger always brakes: SUMO drove
    assert score.driving_score >= 90.0
    assert score.duration_s < 0.8 * route.length_m + 5.0


def test_expert_rejects_bad_settings_and_plans():
    with pytest.raises(ValueError, match="comfortable_decel must be > 0"):
        RouteExpertAgent(comfortable_decel=0.0)
    with pytest.raises(ValueError, match="max_lateral_accel must be > 0"):
        RouteExpertAgent(max_lateral_accel=-1.0)
    with pytest.raises(ValueError, match="need >= 2 world route points, got 0"):
        RouteExpertAgent().set_global_plan([], [])
