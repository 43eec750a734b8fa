"""Per-frame double-edge and driving labels from SUMO lanes, agents, the ego's route and lights.

Paper Sec. III-A (the PHP double-edge); docs/dataset_format.md gives the shapes. All
outputs are in the ego frame (``scene`` module: x forward, y left, z up,
metres, origin on the ground under the ego's footprint centre).

* Lanes: every vehicle lane (normal and junction-internal) is clipped to the
  BEV box; each contiguous piece inside it (≥ ``min_piece_m``) is one
  double-edge lane. Pieces are sorted nearest first (smallest planar distance
  to the ego) and the first ``N_d`` kept. Where a piece's ``P = N_p/2``
  stations lie is a ``StationPlacement`` (``LabelConfig.stations``):
  ``NearestPointStations`` (the default) starts at the piece's point nearest
  the ego and steps a fixed distance along the lane; ``EqualArcStations``
  spreads them at equal arc length over the whole piece from the end nearer
  the ego. Edge 0 is the left edge looking along the station order
  (``lanes.centerline_to_edges``); each edge point is re-lifted onto the
  terrain, so cross-slope is honoured.
* ``occ`` / ``occ_agent``: station ``j`` owns the lane cell of length one
  station spacing centred on it, across the lane's width; it is occupied when
  an agent's footprint rectangle (not the ego's) overlaps that cell (exact
  separating-axis test). A pedestrian outranks a vehicle in ``occ_agent``.
  Both edges of a station carry the same flags.
* ``plan``: stations on the lanes the ego should drive (``ego_plan.plan_spans``): from
  the ego along its SUMO route, through the junction links that lead to the
  next route edge; where the current lane does not continue to the next
  route edge, the plan moves one lane over after ``lane_change_m``.
* ``intersection``: the lane is junction-internal. ``direction``: the lane's
  mean travel direction is within 60° of the ego's heading.
* Target point (as a CARLA GNSS target): route waypoints sit every
  ``waypoint_spacing_m`` of the ego's odometer; the target is the first one at
  least ``waypoint_min_ahead_m`` ahead, placed on the planned path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lfp_lightning.core.label_classes import Agent, Signal
from lfp_lightning.core.lanes import centerline_to_edges
from lfp_lightning.core.polyline import cumulative_length
from lfp_lightning.simtown.ego_plan import PlanSpan, plan_path, plan_spans, via_chain
from lfp_lightning.simtown.label_config import (
    EqualArcStations,
    LabelConfig,
    NearestPointStations,
    StationPlacement,
    station_placement_from_json,
)
from lfp_lightning.simtown.scene import ActorBox, world_to_ego_points
from lfp_lightning.simtown.towns import LaneShape, Town
from lfp_lightning.simtown.traffic import EgoState

__all__ = [
    "EqualArcStations",
    "FrameLabels",
    "LabelConfig",
    "LabelMaker",
    "NearestPointStations",
    "PlanSpan",
    "StationPlacement",
    "plan_path",
    "plan_spans",
    "station_placement_from_json",
    "target_distance",
    "via_chain",
]


@dataclass
class FrameLabels:
    """Labels of one frame (numpy, no batch axis; ``P = n_points // 2``)."""

    points: NDArray[np.float32]  # [N_d, 2, P, 3] metres, ego frame
    occ: NDArray[np.bool_]  # [N_d, 2, P]
    plan: NDArray[np.bool_]  # [N_d, 2, P]
    occ_agent: NDArray[np.uint8]  # [N_d, 2, P] Agent
    intersection: NDArray[np.bool_]  # [N_d]
    direction: NDArray[np.bool_]  # [N_d]
    valid: NDArray[np.bool_]  # [N_d]
    target_point: NDArray[np.float32]  # [2] metres, ego frame
    ego_speed: float  # m/s
    target_speed: float  # m/s
    signal: int  # Signal
    lane_ids: list[str]  # SUMO lane id of each valid slot (diagnostics, not stored)

    def as_dict(self) -> dict[str, Any]:
        """The fields ``data.format.FrameRecord`` takes (everything but ``lane_ids``)."""
        return {k: v for k, v in self.__dict__.items() if k != "lane_ids"}


def target_distance(odometer: float, spacing: float, min_ahead: float) -> float:
    """Distance (metres along the route) to the next route waypoint at least ``min_ahead`` away."""
    k = math.ceil((odometer + min_ahead) / spacing)
    return k * spacing - odometer


def _point_along(path: NDArray[np.float64], distance: float) -> NDArray[np.float64]:
    cum = cumulative_length(path)
    d = min(distance, cum[-1])
    return np.array([np.interp(d, cum, path[:, k]) for k in range(3)])


def _obb_overlap(
    cell_c: NDArray[np.float64],
    cell_t: NDArray[np.float64],
    cell_half: NDArray[np.float64],
    box_c: NDArray[np.float64],
    box_t: NDArray[np.float64],
    box_half: NDArray[np.float64],
) -> NDArray[np.bool_]:
    """Separating-axis overlap of 2-D oriented rectangles: cells ``[C]`` × boxes ``[A]`` → ``[C, A]``.

    ``*_c`` centres ``[·, 2]``, ``*_t`` unit long axes ``[·, 2]``, ``*_half`` half sizes ``[·, 2]`` (along, across).
    """
    cell_n = np.stack([-cell_t[:, 1], cell_t[:, 0]], 1)
    box_n = np.stack([-box_t[:, 1], box_t[:, 0]], 1)
    d = box_c[None, :, :] - cell_c[:, None, :]  # [C, A, 2]
    overlap = np.ones((cell_c.shape[0], box_c.shape[0]), dtype=bool)
    for axis, on_cell in ((cell_t, True), (cell_n, True), (box_t, False), (box_n, False)):
        a = axis[:, None, :] if on_cell else axis[None, :, :]  # [C,1,2] or [1,A,2]
        dist = np.abs(np.sum(d * a, axis=-1))
        r_cell = cell_half[:, None, 0] * np.abs(np.sum(cell_t[:, None, :] * a, -1)) + cell_half[:, None, 1] * np.abs(
            np.sum(cell_n[:, None, :] * a, -1)
        )
        r_box = box_half[None, :, 0] * np.abs(np.sum(box_t[None, :, :] * a, -1)) + box_half[None, :, 1] * np.abs(
            np.sum(box_n[None, :, :] * a, -1)
        )
        overlap &= dist <= r_cell + r_box
    return overlap


@dataclass
class _Piece:
    lane: LaneShape
    first: int  # index range into lane.centre, inclusive
    last: int
    distance: float  # planar distance from the ego origin


class LabelMaker:
    """Makes ``FrameLabels`` for one town (all lane centre lines are concatenated once for fast clipping)."""

    def __init__(self, town: Town, config: LabelConfig | None = None) -> None:
        self.town = town
        self.config = config or LabelConfig()
        self._lanes = sorted(town.vehicle_lanes(), key=lambda lane: lane.lane_id)
        self._all = np.concatenate([lane.centre for lane in self._lanes])  # [T, 3]
        self._lane_of = np.concatenate([np.full(len(lane.centre), k) for k, lane in enumerate(self._lanes)])
        self._offset = np.concatenate([[0], np.cumsum([len(lane.centre) for lane in self._lanes])])
        bev = self.config.bev
        self._reach = math.hypot(max(abs(bev.x[0]), abs(bev.x[1])), max(abs(bev.y[0]), abs(bev.y[1])))

    @property
    def points_per_edge(self) -> int:
        return self.config.n_points // 2

    def _pieces(
        self, ego_to_world: NDArray[np.float64], planned: dict[str, list[PlanSpan]] | None = None
    ) -> list[_Piece]:
        """Contiguous runs of lane centre points inside the BEV box, nearest first, at most ``n_lanes``.

        Pieces on the plan are kept first, so truncation to ``n_lanes`` never breaks the planned path.
        """
        bev = self.config.bev
        local = world_to_ego_points(ego_to_world, self._all)
        inside = (local[:, 0] >= bev.x[0]) & (local[:, 0] <= bev.x[1])
        inside &= (local[:, 1] >= bev.y[0]) & (local[:, 1] <= bev.y[1])
        idx = np.flatnonzero(inside)
        if idx.size == 0:
            return []
        lane = self._lane_of[idx]
        breaks = np.flatnonzero((np.diff(idx) != 1) | (np.diff(lane) != 0)) + 1
        starts = np.concatenate([[0], breaks])
        ends = np.concatenate([breaks, [idx.size]]) - 1
        dist = np.minimum.reduceat(np.linalg.norm(local[idx, :2], axis=1), starts)
        pieces = []
        for a, b, d in zip(starts, ends, dist, strict=True):
            k = int(lane[a])
            first, last = int(idx[a] - self._offset[k]), int(idx[b] - self._offset[k])
            shape = self._lanes[k]
            if last > first and shape.arc[last] - shape.arc[first] >= self.config.min_piece_m:
                pieces.append(_Piece(shape, first, last, float(d)))
        planned = planned or {}

        def on_plan(piece: _Piece) -> bool:
            arc = piece.lane.arc
            return any(
                span.start <= arc[piece.last] and span.end >= arc[piece.first]
                for span in planned.get(piece.lane.lane_id, [])
            )

        pieces.sort(key=lambda p: (round(p.distance, 6), p.lane.lane_id, p.first))
        chosen = sorted(pieces, key=lambda p: not on_plan(p))[: self.config.n_lanes]  # stable: plan first
        chosen.sort(key=lambda p: (round(p.distance, 6), p.lane.lane_id, p.first))
        return chosen

    def make(
        self,
        ego: EgoState,
        ego_to_world: NDArray[np.float64],
        actors: list[ActorBox],
        target_speed: float,
        signal: Signal,
    ) -> FrameLabels:
        """Labels of one frame (``ego_to_world`` from ``TrafficSimulation.snapshot``)."""
        cfg, p_count = self.config, self.points_per_edge
        n = cfg.n_lanes
        points = np.zeros((n, 2, p_count, 3), dtype=np.float32)
        occ_agent = np.zeros((n, 2, p_count), dtype=np.uint8)
        plan = np.zeros((n, 2, p_count), dtype=bool)
        intersection = np.zeros(n, dtype=bool)
        direction = np.zeros(n, dtype=bool)
        valid = np.zeros(n, dtype=bool)
        spans = plan_spans(self.town, ego, cfg)
        by_lane: dict[str, list[PlanSpan]] = {}
        for span in spans:
            by_lane.setdefault(span.lane_id, []).append(span)
        heading = ego_to_world[:2, 0]
        cos_dir = math.cos(math.radians(cfg.direction_max_deg))
        pieces = self._pieces(ego_to_world, by_lane)
        lane_ids = [piece.lane.lane_id for piece in pieces]
        m = len(pieces)
        lefts = np.zeros((m, p_count, 3))
        rights = np.zeros((m, p_count, 3))
        widths = np.zeros(m)
        for slot, piece in enumerate(pieces):
            lane = piece.lane
            world = lane.centre[piece.first : piece.last + 1]
            arc = lane.arc[piece.first : piece.last + 1]
            travel = world[-1, :2] - world[0, :2]
            world, arc = cfg.stations.stretch(world, arc, ego_to_world[:2, 3], p_count)
            lefts[slot], rights[slot] = centerline_to_edges(world, lane.width, p_count)
            widths[slot] = lane.width
            station_arc = self._station_arc(world, arc, p_count)
            on_plan = np.zeros(p_count, dtype=bool)
            for span in by_lane.get(lane.lane_id, []):
                on_plan |= (station_arc >= span.start - 1e-6) & (station_arc <= span.end + 1e-6)
            plan[slot] = on_plan[None, :]
            intersection[slot] = lane.internal
            norm = float(np.linalg.norm(travel))
            direction[slot] = norm > 0 and float(np.dot(travel / norm, heading)) >= cos_dir
            valid[slot] = True
        if m:
            centres = (lefts + rights) / 2
            stacked = np.stack([lefts, rights, centres])  # [3, m, P, 3]
            ground = self.town.lift(stacked[..., 0], stacked[..., 1])
            for e in (0, 1):  # re-lift each edge point onto the terrain (cross-slope)
                stacked[e, ..., 2] += ground[e] - ground[2]
            points[:m] = world_to_ego_points(ego_to_world, stacked[:2].transpose(1, 0, 2, 3))
            boxes = self._agent_boxes(actors, ego_to_world)
            if boxes is not None:
                occ_agent[:m] = self._occupancy(centres, widths, boxes)[:, None, :]
        target = self._target(ego, spans, ego_to_world)
        return FrameLabels(
            points=points,
            occ=occ_agent > 0,
            plan=plan,
            occ_agent=occ_agent,
            intersection=intersection,
            direction=direction,
            valid=valid,
            target_point=target.astype(np.float32),
            ego_speed=float(ego.speed),
            target_speed=float(target_speed),
            signal=int(signal),
            lane_ids=lane_ids,
        )

    @staticmethod
    def _station_arc(world: NDArray[np.float64], arc: NDArray[np.float64], count: int) -> NDArray[np.float64]:
        """Planar lane arc of ``count`` stations spaced equally in 3-D arc length (as ``centerline_to_edges``)."""
        cum3 = cumulative_length(world, planar=False)
        return np.interp(np.linspace(0.0, cum3[-1], count), cum3, arc)

    def _agent_boxes(self, actors: list[ActorBox], ego_to_world: NDArray[np.float64]) -> tuple | None:
        if not actors:
            return None
        centres = np.array([a.center[:2] for a in actors])
        near = np.linalg.norm(centres - ego_to_world[:2, 3], axis=1) < self._reach + 10.0
        if not near.any():
            return None
        chosen = [a for a, keep in zip(actors, near, strict=True) if keep]
        axes = np.array([[math.cos(a.yaw), math.sin(a.yaw)] for a in chosen])
        halves = np.array([[a.size[0] / 2, a.size[1] / 2] for a in chosen])
        kinds = np.array([a.kind for a in chosen], dtype=np.uint8)
        return centres[near], axes, halves, kinds

    @staticmethod
    def _occupancy(centres: NDArray[np.float64], widths: NDArray[np.float64], boxes: tuple) -> NDArray[np.uint8]:
        """``[m, P]`` Agent kind occupying each station's cell (0 when free); ``centres [m, P, 3]`` world."""
        box_c, box_t, box_h, kinds = boxes
        m, p = centres.shape[:2]
        tangent = np.gradient(centres[..., :2], axis=1)
        tangent = tangent / np.maximum(np.linalg.norm(tangent, axis=-1, keepdims=True), 1e-9)
        spacing = np.linalg.norm(np.diff(centres[..., :2], axis=1), axis=-1).sum(axis=1) / max(p - 1, 1)  # [m]
        cell_half = np.stack([np.repeat(spacing / 2, p), np.repeat(widths / 2, p)], axis=1)
        overlap = _obb_overlap(centres[..., :2].reshape(-1, 2), tangent.reshape(-1, 2), cell_half, box_c, box_t, box_h)
        out = np.zeros(m * p, dtype=np.uint8)
        for kind in (Agent.VEHICLE, Agent.PEDESTRIAN):  # pedestrians written last: they outrank vehicles
            out[(overlap & (kinds[None, :] == kind)).any(axis=1)] = int(kind)
        return out.reshape(m, p)

    def _target(self, ego: EgoState, spans: list[PlanSpan], ego_to_world: NDArray[np.float64]) -> NDArray[np.float64]:
        cfg = self.config
        distance = target_distance(ego.odometer, cfg.waypoint_spacing_m, cfg.waypoint_min_ahead_m)
        path = plan_path(self.town, spans)
        if path.shape[0] < 2:
            ahead = ego_to_world[:3, 3] + distance * ego_to_world[:3, 0]
            return world_to_ego_points(ego_to_world, ahead)[:2]
        return world_to_ego_points(ego_to_world, _point_along(path, distance))[:2]
