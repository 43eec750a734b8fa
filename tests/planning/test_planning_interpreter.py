"""DoubleEdgeInterpreter on hand-made scenes: the path is continuous, ordered and ends near the target."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lfp_lightning.core.polyline import project_to_polyline
from lfp_lightning.core.structures import Signal
from lfp_lightning.planning import DoubleEdgeInterpreter, PlannedPath
from planning_helpers import Scene, edges, lane_change_scene, left_turn_scene, segment, straight, straight_scene


def _plan(scene: Scene, **kwargs) -> PlannedPath:
    target = torch.as_tensor(scene.target, dtype=torch.float32)[None]
    (plan,) = DoubleEdgeInterpreter()(scene.output(**kwargs), target)
    return plan


def _midpoints(scene: Scene) -> np.ndarray:
    both = scene.plan[:, 0] & scene.plan[:, 1]
    return (0.5 * (scene.points[:, 0] + scene.points[:, 1]))[both]


def _station_spacing(scene: Scene) -> float:
    return float(np.linalg.norm(np.diff(scene.points[:, 0], axis=1), axis=-1).max())


def _check_path(scene: Scene, path: np.ndarray, max_step: float) -> None:
    assert path.shape[0] >= 3
    steps = np.linalg.norm(np.diff(path[:, :2], axis=0), axis=1)
    assert steps.max() <= max_step, f"path jumps {steps.max():.2f} m"
    assert steps.min() > 1e-3, "path repeats a point"
    # ordered: progress along the intended route strictly increases
    _, progress = project_to_polyline(path, scene.route)
    assert (np.diff(progress) > 0).all(), progress
    # starts at the ego, ends near the target
    assert np.linalg.norm(path[0, :2]) <= _station_spacing(scene)
    assert np.linalg.norm(path[-1, :2] - scene.target) < 1.0
    # every path point is a Plan_path midpoint (paper Sec. III-E)
    mids = _midpoints(scene)
    assert np.abs(path[:, None, :] - mids[None]).max(-1).min(1).max() < 1e-5


def test_straight_scene():
    scene = straight_scene()
    plan = _plan(scene)
    path = plan.path.numpy()
    _check_path(scene, path, max_step=1.01 * _station_spacing(scene))
    assert np.abs(path[:, 1]).max() < 1e-4  # stays on the ego lane
    assert plan.speed == pytest.approx(8.0) and plan.signal == Signal.GREEN
    assert plan.occupied.shape == (path.shape[0],) and not plan.occupied.any()


@pytest.mark.parametrize("spurious_branch", [False, True])
def test_left_turn_at_junction(spurious_branch):
    scene = left_turn_scene(flag_straight_branch=spurious_branch)
    path = _plan(scene).path.numpy()
    _check_path(scene, path, max_step=1.01 * _station_spacing(scene))
    assert path[:, 1].max() > 35.0  # it really turned north
    dist, _ = project_to_polyline(path, scene.route)
    assert dist.max() < 0.05


def test_lane_change():
    scene = lane_change_scene()
    path = _plan(scene).path.numpy()
    lane_change_step = np.hypot(3.5, _station_spacing(scene))
    _check_path(scene, path, max_step=1.01 * lane_change_step)
    assert (np.diff(path[:, 0]) > 0).all()
    assert path[0, 1] == pytest.approx(0.0, abs=1e-4) and path[-1, 1] == pytest.approx(3.5, abs=1e-4)
    assert np.sum(np.abs(np.diff(path[:, 1])) > 1.0) == 1  # exactly one lateral move


def test_result_does_not_depend_on_lane_slot_order():
    scene = left_turn_scene(flag_straight_branch=True)
    order = np.array([3, 0, 4, 1, 2])
    shuffled = Scene(scene.points[order], scene.plan[order], scene.route, scene.target)
    assert torch.equal(_plan(scene).path, _plan(shuffled).path)


def test_reversed_station_order_gives_the_same_path():
    scene = left_turn_scene()
    reversed_scene = Scene(scene.points[:, :, ::-1].copy(), scene.plan[:, :, ::-1].copy(), scene.route, scene.target)
    assert torch.allclose(_plan(scene).path, _plan(reversed_scene).path)


def test_needs_both_plan_flags_and_an_existing_lane():
    scene = straight_scene()
    left_only = scene.plan.copy()
    left_only[1, 1] = False
    assert _plan(Scene(scene.points, left_only, scene.route, scene.target)).num_points == 0
    assert _plan(scene, exist=np.array([True, False])).num_points == 0
    empty = _plan(Scene(scene.points, np.zeros_like(scene.plan), scene.route, scene.target))
    assert empty.path.shape == (0, 3) and empty.occupied.shape == (0,)


def test_occupancy_follows_the_path_points():
    scene = straight_scene()
    occ = np.zeros(scene.plan.shape, bool)
    occ[1, 1, 6] = True  # right edge, station 6 of the ego lane
    plan = _plan(scene, occ=occ)
    station_6 = 0.5 * (scene.points[1, 0, 6] + scene.points[1, 1, 6])
    hit = np.linalg.norm(plan.path.numpy() - station_6, axis=1) < 1e-4
    assert hit.sum() == 1 and torch.equal(plan.occupied, torch.as_tensor(hit))


@pytest.mark.parametrize("threshold, occupied", [(0.5, True), (0.7, True), (0.75, False), (0.9, False)])
def test_occupancy_threshold_is_a_probability_cut(threshold, occupied):
    scene = straight_scene()
    out = scene.output()
    out.lanes.occ[0, 1, 1, 6] = float(np.log(0.73 / 0.27))  # probability 0.73 at station 6 of the ego lane
    target = torch.as_tensor(scene.target, dtype=torch.float32)[None]
    (plan,) = DoubleEdgeInterpreter(occupancy_threshold=threshold)(out, target)
    assert bool(plan.occupied.any()) is occupied


@pytest.mark.parametrize("threshold", [0.0, 1.0, -0.2, 1.5])
def test_occupancy_threshold_outside_0_1_is_refused(threshold):
    with pytest.raises(ValueError, match="occupancy_threshold is a probability"):
        DoubleEdgeInterpreter(occupancy_threshold=threshold)


def test_batch_and_bad_input():
    scene = straight_scene()
    out = scene.output()
    interpreter = DoubleEdgeInterpreter()
    assert len(interpreter(out)) == 1
    with pytest.raises(ValueError, match="target_point"):
        interpreter(out, torch.zeros(2, 2))
    with pytest.raises(ValueError, match="join_distance"):
        DoubleEdgeInterpreter(join_distance=0.0)


@pytest.mark.parametrize("target", [(25.0, 40.0), (55.0, 0.0)])
def test_target_point_picks_the_branch(target):
    scene = left_turn_scene(flag_straight_branch=True)
    scene = Scene(scene.points, scene.plan, scene.route, np.asarray(target))
    path = _plan(scene).path.numpy()
    assert np.linalg.norm(path[-1, :2] - scene.target) < 1.0


def test_missed_flags_under_the_ego_fall_back_to_the_ego_lane():
    """Only the neighbour lane's far stations are flagged: the path starts on the lane under the ego instead."""
    scene = straight_scene()
    plan = scene.plan.copy()
    plan[1] = False  # the ego lane (slot 1) lost its flags
    plan[0, :, 6:] = True  # spurious flags on the neighbour, 3.5 m to the left, far ahead
    path = _plan(Scene(scene.points, plan, scene.route, scene.target)).path.numpy()
    assert np.linalg.norm(path[0, :2]) <= _station_spacing(scene)
    assert np.abs(path[path[:, 0] <= 20.0, 1]).max() < 1e-4  # on the ego lane up to where the flags begin
    strict = DoubleEdgeInterpreter(ego_lane_distance=0.0)
    target = torch.as_tensor(scene.target, dtype=torch.float32)[None]
    (literal,) = strict(Scene(scene.points, plan, scene.route, scene.target).output(), target)
    assert literal.path[0, 1] == pytest.approx(3.5, abs=1e-4)  # the literal reading starts 3.5 m to the side


def test_a_chunk_running_back_against_the_path_is_not_joined():
    # ego lane planned to x = 30; a spurious neighbour lane beside its end (x 20..36, 3.5 m left): oriented to
    # start near the path end, it would run from x = 36 back to 20 and fold the path onto itself
    ego = edges(straight(-5, 30, 0.0), 10)
    back = edges(segment((20.0, 3.5), (36.0, 3.5)), 10)
    scene = Scene(np.stack([ego, back]), np.ones((2, 2, 10), bool), straight(-5, 30, 0.0), np.array([30.0, 0.0]))
    path = _plan(scene).path.numpy()
    assert (np.diff(path[:, 0]) > 0).all() and path[:, 0].max() <= 30.0 + 1e-4
