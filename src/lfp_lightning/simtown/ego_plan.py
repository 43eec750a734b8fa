"""The ego's plan along its SUMO route: the lane spans it should drive, their centre-line path, via chains.

``plan_spans`` follows the ego's route from its footprint centre for
``LabelConfig.plan_horizon_m`` metres: through the junction links that lead to
the next route edge, and, where the current lane does not continue to it, a
lane change of ``LabelConfig.lane_change_m`` metres. Arcs are planar metres
along ``LaneShape.arc``; ``plan_path`` gives the world polyline ``[K, 3]``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lfp_lightning.core.ego import EGO_SIZE
from lfp_lightning.simtown.label_config import LabelConfig
from lfp_lightning.simtown.towns import LaneShape, Town
from lfp_lightning.simtown.traffic import EgoState

__all__ = ["PlanSpan", "plan_path", "plan_spans", "via_chain"]


@dataclass(frozen=True)
class PlanSpan:
    """Part of a lane on the ego's plan: planar arc ``[start, end]`` metres along ``LaneShape.arc``."""

    lane_id: str
    start: float
    end: float


def _lane_arc_of(lane: LaneShape, lane_pos: float) -> float:
    return float(np.clip(lane_pos * lane.arc[-1] / max(lane.sumo_length, 1e-6), 0.0, lane.arc[-1]))


def via_chain(town: Town, connection: Any) -> list[str]:
    """Internal lanes of a connection, in driving order."""
    chain: list[str] = []
    via = connection.getViaLaneID()
    target = connection.getToLane().getID()
    while via and via != target and via not in chain and len(chain) < 8:
        chain.append(via)
        outgoing = town.net.getLane(via).getOutgoing()
        if not outgoing:
            break
        nxt = outgoing[0]
        via = nxt.getViaLaneID() or nxt.getToLane().getID()
    return [lane for lane in chain if lane in town.lanes]


def plan_spans(town: Town, ego: EgoState, config: LabelConfig) -> list[PlanSpan]:
    """The lanes (and parts) the ego should drive, from its footprint centre up to ``plan_horizon_m``."""
    route, index = list(ego.route), max(ego.route_index, 0)
    lane_id = ego.lane_id
    if lane_id not in town.lanes:
        return []
    spans: list[PlanSpan] = []
    travelled = 0.0
    lane = town.lanes[lane_id]
    s = max(0.0, _lane_arc_of(lane, ego.lane_pos) - EGO_SIZE[0] / 2)

    def push(lane_id: str, start: float, end: float) -> None:
        nonlocal travelled
        if end > start:
            spans.append(PlanSpan(lane_id, start, end))
            travelled += end - start

    while lane.internal:  # finish the junction first
        push(lane.lane_id, s, lane.arc[-1])
        outgoing = town.net.getLane(lane.lane_id).getOutgoing()
        if not outgoing:
            return spans
        nxt = outgoing[0]
        next_id = nxt.getViaLaneID() or nxt.getToLane().getID()
        if next_id not in town.lanes:
            return spans
        lane, s = town.lanes[next_id], 0.0
        if not lane.internal and index + 1 < len(route) and lane.edge_id == route[index + 1]:
            index += 1
    for _ in range(64):
        if travelled >= config.plan_horizon_m:
            break
        if index + 1 >= len(route) or lane.edge_id != route[index]:
            push(lane.lane_id, s, lane.arc[-1])
            break
        sumo_lane = town.net.getLane(lane.lane_id)
        links = [c for c in sumo_lane.getOutgoing() if c.getTo().getID() == route[index + 1]]
        if links:
            link = next((c for c in links if c.getDirection() == "s"), links[0])
            push(lane.lane_id, s, lane.arc[-1])
            for via in via_chain(town, link):
                push(via, 0.0, town.lanes[via].arc[-1])
            to_id = link.getToLane().getID()
            if to_id not in town.lanes:
                break
            lane, s, index = town.lanes[to_id], 0.0, index + 1
            continue
        edge = sumo_lane.getEdge()
        good = [
            other.getIndex()
            for other in edge.getLanes()
            if any(c.getTo().getID() == route[index + 1] for c in other.getOutgoing())
        ]
        if not good:
            push(lane.lane_id, s, lane.arc[-1])
            break
        goal = min(good, key=lambda k: (abs(k - lane.index), k))
        step = 1 if goal > lane.index else -1
        change_at = s + min(config.lane_change_m, max(0.0, (lane.arc[-1] - s) / 2))
        push(lane.lane_id, s, change_at)
        neighbour_id = edge.getLanes()[lane.index + step].getID()
        if neighbour_id not in town.lanes:
            break
        neighbour = town.lanes[neighbour_id]
        lane, s = neighbour, change_at * neighbour.arc[-1] / max(lane.arc[-1], 1e-6)
    return spans


def plan_path(town: Town, spans: list[PlanSpan]) -> NDArray[np.float64]:
    """World polyline ``[K, 3]`` through the planned spans (centre lines)."""
    parts = []
    for span in spans:
        lane = town.lanes[span.lane_id]
        inside = (lane.arc > span.start) & (lane.arc < span.end)
        s = np.concatenate([[span.start], lane.arc[inside], [span.end]])
        parts.append(np.stack([np.interp(s, lane.arc, lane.centre[:, k]) for k in range(3)], axis=1))
    if not parts:
        return np.zeros((0, 3))
    return np.concatenate(parts)
