"""Lane paths: the lanes a route drives through a sequence of SUMO edges and its dense centre line.

The lanes are chosen by a small dynamic programme over SUMO's connections that
minimises lane changes (and, for XML routes, mismatches with the lane each
waypoint lies on); a lane change is drawn as a linear blend between the two
parallel lanes over the middle of the edge. ``trim_route`` cuts the untrimmed
path to a ``Route`` between two arc lengths (metres).
"""

from __future__ import annotations

import itertools
import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lfp_lightning.closed_loop.routes.route_types import POINT_SPACING_M, Route, RouteSegment, StopLine
from lfp_lightning.core.polyline import cumulative_length
from lfp_lightning.simtown.ego_plan import via_chain
from lfp_lightning.simtown.towns import Town

__all__ = ["build_lane_path", "passenger_lanes", "route_from_edges", "trim_route"]


def passenger_lanes(edge: Any) -> list[Any]:
    """The lanes of sumolib ``edge`` that passenger cars may use."""
    return [lane for lane in edge.getLanes() if lane.allows("passenger")]


def _choose_connections(town: Town, edges: list[str], hints: dict[int, int]) -> list[Any]:
    """One connection per consecutive edge pair, minimising lane changes and hint mismatches (DP)."""
    net = town.net
    options = []
    for a, b in itertools.pairwise(edges):
        conns = [
            c
            for c in net.getEdge(a).getOutgoing().get(net.getEdge(b), [])
            if c.getFromLane().allows("passenger") and c.getToLane().allows("passenger")
        ]
        if not conns:
            raise ValueError(f"route: edges {a!r} -> {b!r} are not connected for passenger cars")
        options.append(conns)
    if not options:
        return []

    def hint_cost(edge_index: int, lane_index: int) -> float:
        return 2.0 if edge_index in hints and hints[edge_index] != lane_index else 0.0

    last = len(options) - 1
    cost = [[hint_cost(last + 1, c.getToLane().getIndex()) for c in options[last]]]
    choice: list[list[int]] = [[-1] * len(options[last])]
    for i in range(last - 1, -1, -1):
        row, pick = [], []
        for c in options[i]:
            to_index = c.getToLane().getIndex()
            totals = [
                abs(to_index - n.getFromLane().getIndex()) + cost[0][k] + hint_cost(i + 1, n.getFromLane().getIndex())
                for k, n in enumerate(options[i + 1])
            ]
            k = int(np.argmin(totals))
            row.append(totals[k] + hint_cost(i + 1, to_index))
            pick.append(k)
        cost.insert(0, row)
        choice.insert(0, pick)
    first = [cost[0][k] + hint_cost(0, c.getFromLane().getIndex()) for k, c in enumerate(options[0])]
    k = int(np.argmin(first))
    chosen = []
    for i in range(len(options)):
        chosen.append(options[i][k])
        k = choice[i][k]
    return chosen


def _blend(town: Town, entry: str, exit_: str) -> NDArray[np.float64]:
    """Centre line from lane ``entry`` to its parallel lane ``exit_`` (a linear blend over the middle 40 %)."""
    a = town.lanes[entry]
    if entry == exit_:
        return a.centre.copy()
    b = town.lanes[exit_]
    n = max(2, math.ceil(max(a.arc[-1], b.arc[-1]) / POINT_SPACING_M) + 1)
    u = np.linspace(0.0, 1.0, n)
    pa = np.stack([np.interp(u * a.arc[-1], a.arc, a.centre[:, k]) for k in range(3)], axis=1)
    pb = np.stack([np.interp(u * b.arc[-1], b.arc, b.centre[:, k]) for k in range(3)], axis=1)
    w = np.clip((u - 0.3) / 0.4, 0.0, 1.0)[:, None]
    return (1 - w) * pa + w * pb


def _resample(points: NDArray[np.float64], start: float, end: float) -> NDArray[np.float64]:
    """``points`` between arc lengths ``start`` and ``end`` (m), resampled at most ``POINT_SPACING_M`` apart."""
    arc = cumulative_length(points)
    n = max(2, math.ceil((end - start) / POINT_SPACING_M) + 1)
    s = np.linspace(start, end, n)
    return np.stack([np.interp(s, arc, points[:, k]) for k in range(3)], axis=1)


def build_lane_path(
    town: Town, edges: list[str], hints: dict[int, int] | None = None
) -> tuple[NDArray[np.float64], list[RouteSegment], list[StopLine]]:
    """Dense polyline through ``edges`` with the lanes driven and the signalised stop lines (untrimmed)."""
    conns = _choose_connections(town, edges, hints or {})
    net = town.net
    if not conns:
        lanes = passenger_lanes(net.getEdge(edges[0]))
        if not lanes:
            raise ValueError(f"route: edge {edges[0]!r} has no passenger lane")
        index = (hints or {}).get(0, lanes[0].getIndex())
        lane = next((ln for ln in lanes if ln.getIndex() == index), lanes[0])
        pts = town.lanes[lane.getID()].centre.copy()
        return pts, [RouteSegment(lane.getID(), 0.0, float(cumulative_length(pts)[-1]))], []
    pieces: list[tuple[str, NDArray[np.float64]]] = []
    stops: list[tuple[int, str, int]] = []
    entry = conns[0].getFromLane().getID()
    for conn in conns:
        exit_ = conn.getFromLane().getID()
        pieces.append((exit_, _blend(town, entry, exit_)))
        if conn.getTLSID():
            stops.append((len(pieces), conn.getTLSID(), int(conn.getTLLinkIndex())))
        for via in via_chain(town, conn):
            pieces.append((via, town.lanes[via].centre.copy()))
        entry = conn.getToLane().getID()
    pieces.append((entry, town.lanes[entry].centre.copy()))
    parts: list[NDArray[np.float64]] = []
    segments: list[RouteSegment] = []
    offset = 0.0
    piece_start = []
    for k, (lane_id, pts) in enumerate(pieces):
        if parts and np.linalg.norm(parts[-1][-1, :2] - pts[0, :2]) < 1e-6:
            pts = pts[1:]
        if k > 0 and parts:
            offset += float(np.linalg.norm(parts[-1][-1, :2] - pts[0, :2]))
        length = float(cumulative_length(pts)[-1]) if len(pts) > 1 else 0.0
        piece_start.append(offset)
        segments.append(RouteSegment(lane_id, offset, offset + length))
        offset += length
        parts.append(pts)
    points = np.concatenate(parts)
    stop_lines = [StopLine(piece_start[k], tls, link) for k, tls, link in stops]
    return points, segments, stop_lines


def trim_route(
    town: Town,
    route_id: str,
    edges: list[str],
    points: NDArray[np.float64],
    segments: list[RouteSegment],
    stops: list[StopLine],
    start: float,
    end: float,
) -> Route:
    """The ``Route`` of an untrimmed lane path between its arc lengths ``start`` and ``end`` (m, clipped to it)."""
    total = float(cumulative_length(points)[-1])
    start, end = max(0.0, start), min(total, end)
    if end - start < 2 * POINT_SPACING_M:
        raise ValueError(f"route {route_id!r}: trimmed length {end - start:.2f} m is too short")
    dense = _resample(points, start, end)
    kept = [
        RouteSegment(s.lane_id, max(s.start_m, start) - start, min(s.end_m, end) - start)
        for s in segments
        if s.end_m > start and s.start_m < end
    ]
    first = kept[0]
    lane = town.lanes[first.lane_id]
    original = next(s for s in segments if s.lane_id == first.lane_id and s.end_m > start)
    lane_arc = start - original.start_m
    start_pos = lane_arc * lane.sumo_length / max(float(lane.arc[-1]), 1e-6)
    used_edges: list[str] = []
    for s in kept:
        edge = town.lanes[s.lane_id].edge_id
        if not town.lanes[s.lane_id].internal and (not used_edges or used_edges[-1] != edge):
            used_edges.append(edge)
    kept_stops = tuple(StopLine(s.arc_m - start, s.tls_id, s.link_index) for s in stops if start <= s.arc_m <= end)
    return Route(route_id, town.name, tuple(used_edges), dense, tuple(kept), kept_stops, float(start_pos))


def route_from_edges(
    town: Town, edges: list[str], route_id: str = "route", start_m: float = 0.0, length_m: float | None = None
) -> Route:
    """Route along ``edges`` from arc ``start_m`` (metres from the first lane's start) for ``length_m`` metres."""
    points, segments, stops = build_lane_path(town, list(edges))
    end = float(cumulative_length(points)[-1]) if length_m is None else start_m + length_m
    return trim_route(town, route_id, list(edges), points, segments, stops, start_m, end)
