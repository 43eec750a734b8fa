"""Offline driving-score proxy (docs/metrics.md), on the template of CARLA leaderboard 1.0 and NAVSIM's PDMS.

For each labelled frame both the predicted and the ground-truth double-edge
go through the same ``DoubleEdgeInterpreter`` the agent drives with (GT:
``valid`` lanes and GT plan flags), giving a predicted path and the GT
planned path (to the edge of the BEV range), both towards the frame's target
point. Then, per frame:

* ``RC_proxy`` — the GT path is sampled every ``sample_spacing`` m (plus its
  end); the share of samples within ``coverage_tolerance`` m (horizontal) of
  the predicted polyline. An empty predicted path covers nothing.
* ``IS_proxy`` — the product of leaderboard-1.0 penalties for predicted events:

  - collision, 0.60 with a vehicle / 0.50 with a pedestrian (each at most
    once per frame): the ego is *moving* (predicted speed ``v`` >
    ``moving_speed``) and a GT-occupied location — the midpoint of a valid GT
    lane's station whose left or right ``occ`` flag is set, its kind from
    ``occ_agent`` — lies within ``collision_radius`` m of the predicted path,
    ahead of the ego and within ``v · collision_ttc`` m of path (a time to
    collision under ``collision_ttc`` s at the predicted speed, as NAVSIM's
    TTC rule). Without this horizon an expert following a lead vehicle at a
    normal gap would be penalised on every frame.
  - red light, 0.70: ``labels.signal == Signal.RED``, the ego is moving and
    the expert stops (``labels.target_speed <= moving_speed``). The signal
    label names the light governing the lane *ahead*, at any distance; the
    expert's stop marks the frames where that light binds, so approaching a
    distant red light at the expert's speed is not an infraction.
  - off-lane / wrong direction, ``1 − share``, the closed loop's factor
    (``closed_loop.scoring``: leaderboard 1.0's ``OutsideRouteLanesTest``
    multiplies the penalty by 1 − the share of the driven distance spent off
    the route's lanes): ``share`` is the
    fraction of predicted-path samples (every ``sample_spacing`` m) outside
    every valid GT lane that runs with the ego (``direction``); a lane's area
    is the polygon of its left edge and reversed right edge, and a sample
    within ``lane_margin`` m of that polygon's outline still counts as on the
    lane (the first and last stations' midpoints lie on the outline itself).
    Scored whether or not the ego moves (the path itself is the plan).
* ``DS_proxy = RC_proxy · IS_proxy``.

Averages are over frames that have a non-empty GT planned path (the others
have no route to score and are skipped); each penalty's event rate is the
share of those frames with the event (``rate_off_lane``: share > 0), and
``off_lane_share`` is the mean share. All are NaN when no frame was scored.
Distances are horizontal (x, y), metres, ego frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor
from torchmetrics import Metric

from lfp_lightning.core.infractions import PENALTIES, InfractionKind
from lfp_lightning.core.polyline import project_to_polyline, sample_by_spacing
from lfp_lightning.core.structures import Agent, LFPBatch, LFPOutput, Signal
from lfp_lightning.metrics._inputs import interpreted_paths, labels_for
from lfp_lightning.planning.interpreter import DoubleEdgeInterpreter

__all__ = ["DrivingScoreProxy", "FrameDrivingScore"]


_KEYS = ("RC_proxy", "IS_proxy", "DS_proxy", "rate_collision_vehicle", "rate_collision_pedestrian",
         "rate_red_light", "rate_off_lane", "off_lane_share")  # fmt: skip


@dataclass(frozen=True)
class FrameDrivingScore:
    """The proxy's parts for one frame (see the module docstring)."""

    route_completion: float
    collision_vehicle: bool
    collision_pedestrian: bool
    red_light: bool
    off_lane_share: float

    @property
    def infraction_score(self) -> float:
        score = 1.0 - self.off_lane_share
        score *= PENALTIES[InfractionKind.COLLISION_VEHICLE] if self.collision_vehicle else 1.0
        score *= PENALTIES[InfractionKind.COLLISION_PEDESTRIAN] if self.collision_pedestrian else 1.0
        score *= PENALTIES[InfractionKind.RED_LIGHT] if self.red_light else 1.0
        return score

    @property
    def driving_score(self) -> float:
        return self.route_completion * self.infraction_score


def points_in_polygon(points: NDArray[np.float64], polygon: NDArray[np.float64]) -> NDArray[np.bool_]:
    """Even-odd ray casting: which of ``points [S, 2]`` lie inside ``polygon [V, 2]`` (closed implicitly)."""
    x, y = points[:, :1], points[:, 1:2]
    x1, y1 = polygon[None, :, 0], polygon[None, :, 1]
    x2, y2 = np.roll(polygon[:, 0], -1)[None], np.roll(polygon[:, 1], -1)[None]
    straddles = (y1 > y) != (y2 > y)
    dy = np.where(straddles, y2 - y1, 1.0)
    x_cross = x1 + (y - y1) * (x2 - x1) / dy
    return ((straddles & (x < x_cross)).sum(axis=1) % 2) == 1


class DrivingScoreProxy(Metric):
    """Per-frame RC/IS/DS proxy averaged over frames. ``compute()`` → ``{"RC_proxy", "IS_proxy", "DS_proxy",
    "rate_collision_vehicle", "rate_collision_pedestrian", "rate_red_light", "rate_off_lane", "off_lane_share"}``.

    Args:
        interpreter: builds both paths (default ``DoubleEdgeInterpreter()``).
        coverage_tolerance: m, a GT path sample is covered within this distance.
        moving_speed: m/s, predicted speeds above it count as moving (and expert
            target speeds at or below it as stopping).
        collision_radius: m, an occupied location this close to the path is hit.
        collision_ttc: s, time-to-collision horizon at the predicted speed.
        sample_spacing: m, sampling step along paths for the length shares.
        lane_margin: m, tolerance around GT lane outlines for the off-lane test.
    """

    higher_is_better = True
    is_differentiable = False
    full_state_update = False

    scored_frames: Tensor
    rc_sum: Tensor
    is_sum: Tensor
    ds_sum: Tensor
    vehicle_events: Tensor
    pedestrian_events: Tensor
    red_light_events: Tensor
    off_lane_events: Tensor
    off_lane_share_sum: Tensor

    def __init__(
        self,
        interpreter: DoubleEdgeInterpreter | None = None,
        coverage_tolerance: float = 1.0,
        moving_speed: float = 0.5,
        collision_radius: float = 1.0,
        collision_ttc: float = 1.0,
        sample_spacing: float = 0.25,
        lane_margin: float = 0.25,
        **kwargs: Any,
    ) -> None:
        super().__init__(**kwargs)
        for name, value in (
            ("coverage_tolerance", coverage_tolerance),
            ("collision_radius", collision_radius),
            ("collision_ttc", collision_ttc),
            ("sample_spacing", sample_spacing),
        ):
            if value <= 0:
                raise ValueError(f"DrivingScoreProxy: {name} must be > 0, got {value}")
        for name, value in (("moving_speed", moving_speed), ("lane_margin", lane_margin)):
            if value < 0:
                raise ValueError(f"DrivingScoreProxy: {name} must be >= 0, got {value}")
        self.interpreter = interpreter or DoubleEdgeInterpreter()
        self.coverage_tolerance, self.moving_speed = coverage_tolerance, moving_speed
        self.collision_radius, self.collision_ttc, self.sample_spacing = collision_radius, collision_ttc, sample_spacing
        self.lane_margin = lane_margin
        for name in ("scored_frames", "rc_sum", "is_sum", "ds_sum", "vehicle_events", "pedestrian_events",
                     "red_light_events", "off_lane_events", "off_lane_share_sum"):  # fmt: skip
            self.add_state(name, default=torch.tensor(0.0, dtype=torch.float64), dist_reduce_fx="sum")

    def update(self, output: LFPOutput, batch: LFPBatch) -> None:
        labels = labels_for(output, batch, "DrivingScoreProxy")
        gt = labels.lanes
        for b, gt_path, pred_path in interpreted_paths(self.interpreter, output, labels, batch):
            score = self.score_frame(
                pred_path=pred_path.double().numpy(),
                gt_path=gt_path.double().numpy(),
                pred_speed=float(output.speed[b]),
                gt_points=gt.points[b].detach().double().cpu().numpy(),
                gt_valid=gt.valid[b].cpu().numpy(),
                gt_direction=gt.direction[b].cpu().numpy(),
                occ_agent=labels.occ_agent[b].cpu().numpy(),
                signal=Signal(int(labels.signal[b])),
                expert_speed=float(labels.target_speed[b]),
            )
            self.scored_frames += 1
            self.rc_sum += score.route_completion
            self.is_sum += score.infraction_score
            self.ds_sum += score.driving_score
            self.vehicle_events += float(score.collision_vehicle)
            self.pedestrian_events += float(score.collision_pedestrian)
            self.red_light_events += float(score.red_light)
            self.off_lane_events += float(score.off_lane_share > 0)
            self.off_lane_share_sum += score.off_lane_share

    def score_frame(
        self,
        pred_path: NDArray[np.float64],
        gt_path: NDArray[np.float64],
        pred_speed: float,
        gt_points: NDArray[np.float64],
        gt_valid: NDArray[np.bool_],
        gt_direction: NDArray[np.bool_],
        occ_agent: NDArray[np.uint8],
        signal: Signal,
        expert_speed: float,
    ) -> FrameDrivingScore:
        """Score one frame. Paths ``[K, 3]`` (GT non-empty), ``gt_points [N_d, 2, P, 3]``,
        ``gt_valid``/``gt_direction [N_d]``, ``occ_agent [N_d, 2, P]`` (``Agent`` codes), speeds m/s."""
        moving = pred_speed > self.moving_speed
        red_light = signal == Signal.RED and moving and expert_speed <= self.moving_speed
        if pred_path.shape[0] == 0:
            return FrameDrivingScore(0.0, False, False, red_light, 0.0)
        gt_samples = sample_by_spacing(gt_path, self.sample_spacing)
        coverage, _ = project_to_polyline(gt_samples, pred_path)
        rc = float(np.mean(coverage <= self.coverage_tolerance))
        vehicle = moving and self._collides(pred_path, pred_speed, gt_points, gt_valid, occ_agent, Agent.VEHICLE)
        pedestrian = moving and self._collides(pred_path, pred_speed, gt_points, gt_valid, occ_agent, Agent.PEDESTRIAN)
        share = self._off_lane_share(pred_path, gt_points, gt_valid & gt_direction)
        return FrameDrivingScore(rc, vehicle, pedestrian, red_light, share)

    def _collides(
        self,
        path: NDArray[np.float64],
        speed: float,
        gt_points: NDArray[np.float64],
        gt_valid: NDArray[np.bool_],
        occ_agent: NDArray[np.uint8],
        kind: Agent,
    ) -> bool:
        hit = (occ_agent == kind).any(axis=1) & gt_valid[:, None]  # [N_d, P]
        if not hit.any():
            return False
        locations = (0.5 * (gt_points[:, 0] + gt_points[:, 1]))[hit]  # [H, 3]
        distance, arc = project_to_polyline(locations, path)
        _, ego_arc = project_to_polyline(np.zeros((1, 2)), path)
        ahead = arc - ego_arc[0]
        return bool(((distance <= self.collision_radius) & (ahead >= 0) & (ahead <= speed * self.collision_ttc)).any())

    def _off_lane_share(
        self, path: NDArray[np.float64], gt_points: NDArray[np.float64], lanes: NDArray[np.bool_]
    ) -> float:
        samples = sample_by_spacing(path, self.sample_spacing)[:, :2]
        inside = np.zeros(samples.shape[0], bool)
        for lane in np.flatnonzero(lanes):
            polygon = np.concatenate([gt_points[lane, 0, :, :2], gt_points[lane, 1, ::-1, :2]])
            outline, _ = project_to_polyline(samples, np.concatenate([polygon, polygon[:1]]))
            inside |= points_in_polygon(samples, polygon) | (outline <= self.lane_margin)
        return float(np.mean(~inside))

    def compute(self) -> dict[str, Tensor]:
        n = self.scored_frames
        sums = (self.rc_sum, self.is_sum, self.ds_sum, self.vehicle_events, self.pedestrian_events,
                self.red_light_events, self.off_lane_events, self.off_lane_share_sum)  # fmt: skip
        nan = torch.tensor(float("nan"), dtype=torch.float64, device=n.device)
        return {key: (total / n if n > 0 else nan) for key, total in zip(_KEYS, sums, strict=True)}
