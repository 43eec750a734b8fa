"""Hand-made lane scenes for the interpreter, controller and driving-proxy tests.

Lanes are centre lines turned into double edges with ``centerline_to_edges``
(stations at equal arc length, edge 0 left, edge 1 right, metres, ego frame).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from lfp_lightning.core.lanes import centerline_to_edges
from lfp_lightning.core.structures import DoubleEdgeLogits, LFPOutput, Signal
from lfp_lightning.planning import VehicleState

LOGIT = 6.0


def world_to_ego_frame(state: VehicleState, points: np.ndarray, origin_x: float = 0.0) -> np.ndarray:
    """World points ``[K, 2|3]`` in the ego frame (x forward, y left) as ``[K, 3]``, its origin ``origin_x`` m ahead
    of the rear axle (``state``'s reference point)."""
    dx, dy = points[:, 0] - state.x, points[:, 1] - state.y
    cos, sin = math.cos(state.yaw), math.sin(state.yaw)
    z = points[:, 2] if points.shape[1] == 3 else np.zeros(len(points))
    return np.stack([cos * dx + sin * dy - origin_x, -sin * dx + cos * dy, z], axis=1)


def straight(x0: float, x1: float, y: float, n: int = 50) -> np.ndarray:
    """Centre line ``[n, 3]`` from ``(x0, y)`` to ``(x1, y)``."""
    x = np.linspace(x0, x1, n)
    return np.stack([x, np.full(n, y), np.zeros(n)], axis=1)


def segment(a: tuple[float, float], b: tuple[float, float], n: int = 50) -> np.ndarray:
    t = np.linspace(0.0, 1.0, n)[:, None]
    xy = (1 - t) * np.asarray(a) + t * np.asarray(b)
    return np.concatenate([xy, np.zeros((n, 1))], axis=1)


def arc(centre: tuple[float, float], radius: float, a0: float, a1: float, n: int = 50) -> np.ndarray:
    """Circular centre line ``[n, 3]`` from angle ``a0`` to ``a1`` (radians, counter-clockwise positive)."""
    a = np.linspace(a0, a1, n)
    return np.stack([centre[0] + radius * np.cos(a), centre[1] + radius * np.sin(a), np.zeros(n)], axis=1)


def edges(centre: np.ndarray, p: int, width: float = 3.5) -> np.ndarray:
    """Double edge ``[2, P, 3]`` of a centre line."""
    left, right = centerline_to_edges(centre, width, p)
    return np.stack([left, right]).astype(np.float32)


@dataclass
class Scene:
    """Lanes ``[N_d, 2, P, 3]`` with plan ``[N_d, 2, P]`` flags and the route's centre line for checks."""

    points: np.ndarray
    plan: np.ndarray
    route: np.ndarray  # [M, 3] the intended path (centre line), ego frame
    target: np.ndarray  # [2]

    def output(
        self,
        exist: np.ndarray | None = None,
        occ: np.ndarray | None = None,
        speed: float = 8.0,
        signal: Signal = Signal.GREEN,
    ) -> LFPOutput:
        """The scene as a confident prediction (logits ±6) of batch size 1."""
        n, _, p, _ = self.points.shape
        exist = np.ones(n, bool) if exist is None else exist
        occ = np.zeros((n, 2, p), bool) if occ is None else occ

        def logit(flag: np.ndarray) -> torch.Tensor:
            return torch.as_tensor(np.where(flag, LOGIT, -LOGIT), dtype=torch.float32)[None]

        lanes = DoubleEdgeLogits(
            points=torch.as_tensor(self.points)[None],
            occ=logit(occ),
            plan=logit(self.plan),
            intersection=logit(np.zeros(n, bool)),
            direction=logit(np.ones(n, bool)),
            exist=logit(exist),
        )
        signal_logits = torch.full((1, len(Signal)), -LOGIT)
        signal_logits[0, int(signal)] = LOGIT
        return LFPOutput(
            lanes=lanes,
            lane_prior=lanes.points.reshape(1, n, 2 * p, 3).clone(),
            lane_weight=torch.full((1, n), 0.5),
            speed=torch.tensor([speed]),
            signal=signal_logits,
        )


def stack_scene(lanes: list[np.ndarray], plans: list[np.ndarray], route: np.ndarray, target) -> Scene:
    return Scene(np.stack(lanes), np.stack(plans), route, np.asarray(target, dtype=np.float64))


def straight_scene(p: int = 10) -> Scene:
    """Ego lane ``y = 0`` from x = -10 to 50 m (planned) and a neighbour at y = 3.5 m (not planned)."""
    ego, other = edges(straight(-10, 50, 0.0), p), edges(straight(-10, 50, 3.5), p)
    plan = np.ones((2, p), bool)
    return stack_scene([other, ego], [~plan, plan], straight(-10, 50, 0.0), (50.0, 0.0))


def left_turn_scene(p: int = 10, flag_straight_branch: bool = False) -> Scene:
    """Junction: approach ``y = 0`` to x = 15, a left-turn connector (radius 10 m) to (25, 10), exit north to y = 40.

    A straight-through connector and its exit also exist; they are planned only
    with ``flag_straight_branch`` (a spurious branch the target point must reject).
    """
    approach = straight(-10, 15, 0.0)
    turn = arc((15.0, 10.0), 10.0, -np.pi / 2, 0.0)
    exit_north = segment((25.0, 10.0), (25.0, 40.0))
    through = segment((15.0, 0.0), (35.0, 0.0))
    exit_east = segment((35.0, 0.0), (55.0, 0.0))
    # the straight branch sits in a lower slot than the turn, so only the target point can pick the turn
    lanes = [edges(c, p) for c in (exit_east, through, turn, approach, exit_north)]
    on = np.ones((2, p), bool)
    branch = on if flag_straight_branch else ~on
    plans = [branch, branch, on, on, on]
    route = np.concatenate([approach, turn[1:], exit_north[1:]])
    return stack_scene(lanes, plans, route, (25.0, 40.0))


def lane_change_scene(p: int = 16) -> Scene:
    """Two parallel lanes (y = 0 and y = 3.5 m); the plan leaves the ego lane after x ≈ 20 m, the left lane
    is planned from x ≈ 15 m on (the overlap of a lane change)."""
    a, b = edges(straight(-10, 60, 0.0), p), edges(straight(-10, 60, 3.5), p)
    x = a[0, :, 0]
    plan_a = np.broadcast_to(x <= 20.0, (2, p)).copy()
    plan_b = np.broadcast_to(x >= 15.0, (2, p)).copy()
    route = np.concatenate([straight(-10, 20, 0.0), segment((25.0, 3.5), (60.0, 3.5))])
    return stack_scene([b, a], [plan_b, plan_a], route, (60.0, 3.5))
