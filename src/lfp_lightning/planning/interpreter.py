"""Double-edge interpreter: predicted lanes → an ordered path to drive (paper Sec. III-E).

The paper's ``Plan_path`` is the set of midpoints ``(point_l^j + point_r^j) / 2``
of every lane station ``j`` whose left and right plan flags are both set. A
set is not yet a path a controller can follow, so the interpreter orders it:

1. Each lane (``lane_mask``: predicted ``exist`` logit > 0, or GT ``valid``)
   yields one *chunk*: the midpoints of its stations with both plan flags
   set, in the lane's own station order (stations run along the lane); an
   unflagged station between flagged ones is bridged, not a break.
2. The first chunk is the one passing closest to the ego (origin of the ego
   frame, x forward, y left). It is oriented so that it heads forward (+x) at
   the ego and trimmed to start at the last station at or behind the ego's
   projection, so the path begins at the ego.
3. Chunks are then appended in driving order: a candidate is flipped if its
   far end is nearer the current path end, its leading stations that are not
   ahead of the path end (along the last path direction) are dropped (this
   removes the overlap of a lane change and the shared station where one lane
   ends and its successor begins), and among candidates whose first kept
   station lies within ``join_distance`` of the path end the nearest wins;
   near-ties (within ``tie_distance``) go to the chunk ending closest to the
   target point, so a junction with two flagged branches turns towards it.
   The path direction at its end is taken over its last ``heading_length``
   metres, and a chunk whose kept part runs back against it (its end not
   ahead of its start along that direction) cannot join: a learned model's
   spurious flags on a neighbouring lane then cannot fold the path back on
   itself. Chunks that never join (spurious plan flags far from the path)
   are dropped.
4. The ego keeps to its lane when the plan does not start at it: if some
   station is planned but the first chunk passes farther than
   ``ego_lane_distance`` from the ego or is a single station, and a lane of
   ``lane_mask`` passes within that distance, all of that lane's stations
   (from the ego on) are the first chunk, and the planned chunks are chained
   after it. A learned model's missed flags under the ego (its first
   stations, where ``L_plan`` weighs least) then do not send the path to a
   lane metres away. Ground truth always starts at the ego, so GT paths are
   unchanged.

The result of one frame is a ``PlannedPath``: points ``[K, 3]`` (metres, ego
frame), per-point occupancy (either edge's ``occ`` flag at that station), the
predicted target speed (m/s) and the predicted traffic signal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor

from lfp_lightning.core.polyline import cumulative_length, project_to_polyline
from lfp_lightning.core.structures import LFPOutput, Signal

__all__ = ["DoubleEdgeInterpreter", "PlannedPath"]


@dataclass(frozen=True)
class PlannedPath:
    """One frame's plan: ``path [K, 3]`` metres ego frame (ordered, starts at the ego),
    ``occupied [K]`` bool, ``speed`` m/s (the predicted target speed) and ``signal``."""

    path: Tensor
    occupied: Tensor
    speed: float
    signal: Signal

    def __post_init__(self) -> None:
        if self.path.dim() != 2 or self.path.shape[1] != 3 or not self.path.is_floating_point():
            raise ValueError(
                f"PlannedPath.path: expected float [K, 3] metres, got {self.path.dtype} {list(self.path.shape)}"
            )
        if self.occupied.dtype != torch.bool or tuple(self.occupied.shape) != (self.path.shape[0],):
            raise ValueError(
                f"PlannedPath.occupied: expected bool [{self.path.shape[0]}], "
                f"got {self.occupied.dtype} {list(self.occupied.shape)}"
            )
        if not np.isfinite(self.speed):
            raise ValueError(f"PlannedPath.speed: expected a finite speed in m/s, got {self.speed}")
        object.__setattr__(self, "signal", Signal(self.signal))

    @property
    def num_points(self) -> int:
        return int(self.path.shape[0])


@dataclass
class _Chunk:
    points: NDArray[np.float64]  # [n, 3]
    occupied: NDArray[np.bool_]  # [n]
    lane: int = -1  # lane slot it comes from

    def flipped(self) -> _Chunk:
        return _Chunk(self.points[::-1].copy(), self.occupied[::-1].copy(), self.lane)

    def from_index(self, start: int) -> _Chunk:
        return _Chunk(self.points[start:], self.occupied[start:], self.lane)


class DoubleEdgeInterpreter:
    """Turn a double-edge (predicted or ground truth) into ordered paths.

    Args:
        join_distance: largest gap (metres) between the path end and the next
            chunk's first station for the chunk to be appended; it must span a
            lane change (one lane width plus one or two station spacings; the
            tiny config's 10 stations over up to 80 m are ~8 m apart).
        tie_distance: gaps within this many metres of the best count as a tie,
            broken by the chunk end's distance to the target point.
        heading_length: metres of path end over which its direction is taken.
        ego_lane_distance: metres; a plan whose first chunk passes farther from
            the ego falls back to a lane passing closer than this (step 4); 0
            turns the fallback off (the paper's literal ``Plan_path``).
        occupancy_threshold: a station is occupied when its occupancy probability
            exceeds this (0.5: logit > 0, as the metrics count it). A higher value
            trades recall for precision, so that the controller does not stop
            for phantom occupancy (``scripts/occupancy_threshold.py`` picks it on
            validation frames).
    """

    def __init__(
        self,
        join_distance: float = 15.0,
        tie_distance: float = 0.5,
        heading_length: float = 4.0,
        ego_lane_distance: float = 2.0,
        occupancy_threshold: float = 0.5,
    ) -> None:
        if not 0.0 < occupancy_threshold < 1.0:
            raise ValueError(
                f"DoubleEdgeInterpreter: occupancy_threshold is a probability in (0, 1), got {occupancy_threshold}"
            )
        self.occupancy_threshold = float(occupancy_threshold)
        self._occupancy_logit = math.log(occupancy_threshold / (1.0 - occupancy_threshold))
        if join_distance <= 0:
            raise ValueError(f"DoubleEdgeInterpreter: join_distance must be > 0 m, got {join_distance}")
        if tie_distance < 0:
            raise ValueError(f"DoubleEdgeInterpreter: tie_distance must be >= 0 m, got {tie_distance}")
        if heading_length <= 0 or ego_lane_distance < 0:
            raise ValueError(
                f"DoubleEdgeInterpreter: need heading_length > 0 m and ego_lane_distance >= 0 m, "
                f"got {heading_length}, {ego_lane_distance}"
            )
        self.ego_lane_distance = float(ego_lane_distance)
        self.join_distance = float(join_distance)
        self.tie_distance = float(tie_distance)
        self.heading_length = float(heading_length)

    def __call__(self, output: LFPOutput, target_point: Tensor | None = None) -> list[PlannedPath]:
        return self.interpret(output, target_point)

    def interpret(self, output: LFPOutput, target_point: Tensor | None = None) -> list[PlannedPath]:
        """One ``PlannedPath`` per sample of ``output`` (a batch; a single sample is a batch of one).

        Plan and existence are logits > 0, occupancy a probability above
        ``occupancy_threshold``; the signal is the argmax class. ``target_point``
        ``[B, 2]`` (metres, ego frame) is optional.
        """
        lanes = output.lanes
        batch = output.batch_size
        if target_point is not None and tuple(target_point.shape) != (batch, 2):
            raise ValueError(
                f"DoubleEdgeInterpreter: target_point must have shape [{batch}, 2], got {list(target_point.shape)}"
            )
        if output.signal.shape != (batch, len(Signal)):
            raise ValueError(
                f"DoubleEdgeInterpreter: output.signal must have shape [{batch}, {len(Signal)}], "
                f"got {list(output.signal.shape)}"
            )
        signals = output.signal.argmax(dim=1).tolist()
        plans = []
        for b in range(batch):
            path, occupied = self.plan_path(
                lanes.points[b],
                lanes.plan[b] > 0,
                lanes.exist[b] > 0,
                occupied=lanes.occ[b] > self._occupancy_logit,
                target_point=None if target_point is None else target_point[b],
            )
            plans.append(PlannedPath(path, occupied, float(output.speed[b]), Signal(int(signals[b]))))
        return plans

    def plan_path(
        self,
        points: Tensor,
        plan: Tensor,
        lane_mask: Tensor,
        occupied: Tensor | None = None,
        target_point: Tensor | None = None,
    ) -> tuple[Tensor, Tensor]:
        """Ordered path of one frame.

        Args:
            points: ``[N_d, 2, P, 3]`` edge points (metres, ego frame).
            plan: ``[N_d, 2, P]`` bool plan flags.
            lane_mask: ``[N_d]`` bool, lanes to use.
            occupied: optional ``[N_d, 2, P]`` bool occupancy flags.
            target_point: optional ``[2]`` metres, ego frame.

        Returns:
            ``(path [K, 3] float32, occupied [K] bool)`` on the CPU; ``K = 0``
            when no station is planned.
        """
        if points.dim() != 4 or points.shape[1] != 2 or points.shape[3] != 3:
            raise ValueError(f"plan_path: points must be [N_d, 2, P, 3], got {list(points.shape)}")
        if plan.shape != points.shape[:3] or plan.dtype != torch.bool:
            raise ValueError(
                f"plan_path: plan must be bool {list(points.shape[:3])}, got {plan.dtype} {list(plan.shape)}"
            )
        if lane_mask.shape != points.shape[:1] or lane_mask.dtype != torch.bool:
            raise ValueError(
                f"plan_path: lane_mask must be bool [{points.shape[0]}], got {lane_mask.dtype} {list(lane_mask.shape)}"
            )
        if occupied is not None and (occupied.shape != plan.shape or occupied.dtype != torch.bool):
            raise ValueError(
                f"plan_path: occupied must be bool {list(plan.shape)}, got {occupied.dtype} {list(occupied.shape)}"
            )
        pts = points.detach().double().cpu().numpy()
        both = (plan[:, 0] & plan[:, 1] & lane_mask[:, None]).cpu().numpy()
        occ = np.zeros(both.shape, bool) if occupied is None else (occupied[:, 0] | occupied[:, 1]).cpu().numpy()
        target = None if target_point is None else target_point.detach().double().cpu().numpy()
        chunks = _lane_chunks(pts, both, occ)
        lanes = lane_mask.cpu().numpy()
        every = np.broadcast_to(lanes[:, None], both.shape)
        path, occ_path = self._chain(chunks, target, [c for c in _lane_chunks(pts, every, occ) if c.lane >= 0])
        return torch.as_tensor(path, dtype=torch.float32), torch.as_tensor(occ_path, dtype=torch.bool)

    def _chain(
        self, chunks: list[_Chunk], target: NDArray[np.float64] | None, whole_lanes: list[_Chunk]
    ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        if not chunks:
            return np.zeros((0, 3)), np.zeros(0, bool)
        ego = np.zeros((1, 2))
        distances = [float(project_to_polyline(ego, c.points)[0][0]) for c in chunks]
        first_index = int(np.argmin(distances))
        first = chunks[first_index]
        if distances[first_index] > self.ego_lane_distance or first.points.shape[0] < 2:
            under = [(float(project_to_polyline(ego, c.points)[0][0]), c) for c in whole_lanes if len(c.points) > 1]
            under = [(d, c) for d, c in under if d < self.ego_lane_distance]
            if under:
                first = min(under, key=lambda item: (item[0], item[1].lane))[1]
                first_index = next((k for k, c in enumerate(chunks) if c.lane == first.lane), -1)
        parts = [_start_at_ego(first)]
        remaining = [c for k, c in enumerate(chunks) if k != first_index]
        while remaining:
            path = np.concatenate([p.points for p in parts])
            end, heading = path[-1, :2], _end_heading(path, self.heading_length)
            candidates = []
            for k, chunk in enumerate(remaining):
                if np.linalg.norm(chunk.points[-1, :2] - end) < np.linalg.norm(chunk.points[0, :2] - end):
                    chunk = chunk.flipped()
                ahead = (chunk.points[:, :2] - end) @ heading > 1e-6
                if not ahead.any():
                    continue
                kept = chunk.from_index(int(np.argmax(ahead)))
                if kept.points.shape[0] > 1 and float((kept.points[-1, :2] - kept.points[0, :2]) @ heading) <= 0:
                    continue  # runs back against the path
                gap = float(np.linalg.norm(kept.points[0, :2] - end))
                if gap <= self.join_distance:
                    candidates.append((gap, k, kept))
            if not candidates:
                break
            best_gap = min(c[0] for c in candidates)
            ties = [c for c in candidates if c[0] <= best_gap + self.tie_distance]
            if target is not None and len(ties) > 1:
                chosen = min(ties, key=lambda c: (float(np.linalg.norm(c[2].points[-1, :2] - target)), c[0], c[1]))
            else:
                chosen = min(ties, key=lambda c: (c[0], c[1]))
            parts.append(chosen[2])
            del remaining[chosen[1]]
        return np.concatenate([p.points for p in parts]), np.concatenate([p.occupied for p in parts])


def _lane_chunks(points: NDArray[np.float64], both: NDArray[np.bool_], occ: NDArray[np.bool_]) -> list[_Chunk]:
    """One chunk per lane: the midpoints ``[n, 3]`` of its planned stations in station order (paper's Plan_path).

    A lane's planned stations stay one chunk even when a station in between is
    not flagged (a missed flag is bridged along the lane, not a reason to drop
    the rest of the lane).
    """
    chunks = []
    for lane in range(points.shape[0]):
        stations = np.flatnonzero(both[lane])
        if stations.size:
            mid = 0.5 * (points[lane, 0, stations] + points[lane, 1, stations])
            chunks.append(_Chunk(mid, occ[lane, stations].copy(), lane))
    return chunks


def _start_at_ego(chunk: _Chunk) -> _Chunk:
    """Orient the first chunk forward (+x) at the ego; keep it from the last station at/behind the ego."""
    if chunk.points.shape[0] == 1:
        return chunk
    segment = _ego_segment(chunk.points)
    if chunk.points[segment + 1, 0] < chunk.points[segment, 0]:
        chunk = chunk.flipped()
        segment = _ego_segment(chunk.points)
    return chunk.from_index(segment)


def _ego_segment(points: NDArray[np.float64]) -> int:
    """Index of the segment of ``points [n >= 2, 3]`` holding the ego's projection."""
    _, arc = project_to_polyline(np.zeros((1, 2)), points)
    cum = cumulative_length(points)
    segment = int(np.searchsorted(cum, arc[0], side="right")) - 1
    return min(max(segment, 0), points.shape[0] - 2)


def _end_heading(path: NDArray[np.float64], length: float) -> NDArray[np.float64]:
    """Unit direction ``[2]`` of the path over its last ``length`` metres (from the last vertex at least that far
    back, else the first; from the ego for a one-point path; +x if degenerate)."""
    if path.shape[0] >= 2:
        back = np.linalg.norm(path[:, :2] - path[-1, :2], axis=1) >= length
        start = int(np.flatnonzero(back)[-1]) if back[:-1].any() else 0
        step = path[-1, :2] - path[start, :2]
    else:
        step = path[-1, :2]
    norm = float(np.linalg.norm(step))
    return step / norm if norm > 1e-9 else np.array([1.0, 0.0])
