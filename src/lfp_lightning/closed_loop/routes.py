"""Closed-loop routes: the ``long`` / ``short`` suites of the held-out town and leaderboard route XML files.

A ``Route`` is a sequence of SUMO edges plus the lanes driven on them (one
lane per edge, the junction's internal lanes between them) and the dense
centre-line polyline through those lanes (``points [K, 3]``, world metres,
≤ 1 m apart), trimmed to the route's start and end. The lanes are chosen by a
small dynamic programme over SUMO's connections that minimises lane changes
(and, for XML routes, mismatches with the lane each waypoint lies on); a
lane change is drawn as a linear blend between the two parallel lanes over the
middle of the edge.

Suites (paper Sec. IV-A: Town05 Long ≈ 1 km × 10 routes, Town05 Short ≈ 70 m
× 32 routes) are generated deterministically on ``towns.EVAL_TOWN`` from a
seed: chained ``sumolib`` shortest paths between random edges; a short route
is a window around one junction crossing.

``load_route_xml`` reads leaderboard route files (CARLA world coordinates,
left-handed) on any SUMO network: CARLA ``(x, y)`` → SUMO
``(x + off_x, −y + off_y)`` with the network's ``netOffset``.
"""

from __future__ import annotations

import itertools
import math
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from lfp_lightning.planning.polyline import cumulative_length, project_to_polyline
from lfp_lightning.simtown.labels import via_chain
from lfp_lightning.simtown.towns import LANE_STEP_M, Town

__all__ = [
    "SUITES",
    "Route",
    "RouteSegment",
    "StopLine",
    "SuiteSpec",
    "carla_to_sumo",
    "generate_suite",
    "load_route_xml",
    "route_from_edges",
    "sumo_to_carla",
]

POINT_SPACING_M = 1.0


@dataclass(frozen=True)
class RouteSegment:
    """Lane ``lane_id`` is driven between route arc lengths ``start_m`` and ``end_m``."""

    lane_id: str
    start_m: float
    end_m: float


@dataclass(frozen=True)
class StopLine:
    """A signalised link of the route: its stop line at route arc ``arc_m``, SUMO ``tls_id`` and link index."""

    arc_m: float
    tls_id: str
    link_index: int


@dataclass(frozen=True)
class Route:
    """One route (see module docstring); ``points`` world metres (SUMO frame), ``length_m`` planar."""

    route_id: str
    town: str
    edges: tuple[str, ...]
    points: NDArray[np.float64]
    segments: tuple[RouteSegment, ...]
    stop_lines: tuple[StopLine, ...]
    start_pos_m: float  # SUMO lane position of the start on the first lane

    @property
    def length_m(self) -> float:
        return float(np.linalg.norm(np.diff(self.points[:, :2], axis=0), axis=1).sum())

    def lane_ids(self) -> tuple[str, ...]:
        return tuple(s.lane_id for s in self.segments)


@dataclass(frozen=True)
class SuiteSpec:
    count: int
    min_length_m: float
    max_length_m: float
    seed: int


SUITES: dict[str, SuiteSpec] = {
    "long": SuiteSpec(count=10, min_length_m=900.0, max_length_m=1100.0, seed=5),
    "short": SuiteSpec(count=32, min_length_m=60.0, max_length_m=80.0, seed=55),
}


# ------------------------------------------------------------------------------------------ coordinates
def carla_to_sumo(points: ArrayLike, net_offset: tuple[float, float]) -> NDArray[np.float64]:
    """CARLA world ``[..., 2|3]`` (left-handed: y to the right) → SUMO network frame (z kept)."""
    array = np.array(points, dtype=np.float64)
    array[..., 0] = array[..., 0] + net_offset[0]
    array[..., 1] = -array[..., 1] + net_offset[1]
    return array


def sumo_to_carla(points: ArrayLike, net_offset: tuple[float, float]) -> NDArray[np.float64]:
    """Inverse of ``carla_to_sumo``."""
    array = np.array(points, dtype=np.float64)
    array[..., 0] = array[..., 0] - net_offset[0]
    array[..., 1] = -(array[..., 1] - net_offset[1])
    return array


def net_offset(town: Town) -> tuple[float, float]:
    offset = town.net.getLocationOffset()
    return float(offset[0]), float(offset[1])


# ------------------------------------------------------------------------------------------ lane paths
def _passenger_lanes(edge: Any) -> list[Any]:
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
    arc = cumulative_length(points)
    n = max(2, math.ceil((end - start) / POINT_SPACING_M) + 1)
    s = np.linspace(start, end, n)
    return np.stack([np.interp(s, arc, points[:, k]) for k in range(3)], axis=1)


def _lane_path(
    town: Town, edges: list[str], hints: dict[int, int] | None = None
) -> tuple[NDArray[np.float64], list[RouteSegment], list[StopLine]]:
    """Dense polyline through ``edges`` with the lanes driven and the signalised stop lines (untrimmed)."""
    conns = _choose_connections(town, edges, hints or {})
    net = town.net
    if not conns:
        lanes = _passenger_lanes(net.getEdge(edges[0]))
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


def _trim(
    town: Town,
    route_id: str,
    edges: list[str],
    points: NDArray[np.float64],
    segments: list[RouteSegment],
    stops: list[StopLine],
    start: float,
    end: float,
) -> Route:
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
    points, segments, stops = _lane_path(town, list(edges))
    end = float(cumulative_length(points)[-1]) if length_m is None else start_m + length_m
    return _trim(town, route_id, list(edges), points, segments, stops, start_m, end)


# ------------------------------------------------------------------------------------------ suites
def _drivable_edges(town: Town) -> list[str]:
    return sorted(
        e.getID()
        for e in town.net.getEdges(withInternal=False)
        if _passenger_lanes(e) and e.getFunction() not in ("internal", "crossing", "walkingarea")
    )


def _chained_path(town: Town, rng: np.random.Generator, edges: list[str], min_length: float) -> list[str] | None:
    net = town.net
    path = [edges[int(rng.integers(len(edges)))]]
    length = net.getEdge(path[0]).getLength()
    for _ in range(12):
        if length >= min_length:
            return path
        goal = edges[int(rng.integers(len(edges)))]
        if goal == path[-1]:
            continue
        found, _cost = net.getShortestPath(net.getEdge(path[-1]), net.getEdge(goal), vClass="passenger")
        if not found or len(found) < 2:
            continue
        ids = [e.getID() for e in found]
        if len(path) >= 2 and ids[1] == path[-2]:
            continue  # would turn back on itself
        path.extend(ids[1:])
        length += sum(e.getLength() for e in found[1:])
    return path if length >= min_length else None


def generate_suite(town: Town, suite: str, count: int | None = None, seed: int | None = None) -> list[Route]:
    """Routes of suite ``"long"`` or ``"short"`` (``SUITES``) on ``town``; same seed, same routes."""
    if suite not in SUITES:
        raise ValueError(f"suite: expected one of {sorted(SUITES)}, got {suite!r}")
    spec = SUITES[suite]
    count = spec.count if count is None else count
    rng = np.random.default_rng(spec.seed if seed is None else seed)
    edges = _drivable_edges(town)
    if not edges:
        raise ValueError(f"town {town.name!r} has no drivable edges")
    routes: list[Route] = []
    attempts = 0
    while len(routes) < count:
        attempts += 1
        if attempts > 50 * count:
            raise RuntimeError(f"generate_suite: could only build {len(routes)} of {count} {suite} routes")
        target = float(rng.uniform(spec.min_length_m, spec.max_length_m))
        path = _chained_path(town, rng, edges, target + 150.0)
        if path is None:
            continue
        try:
            points, segments, stops = _lane_path(town, path)
        except ValueError:
            continue
        total = float(cumulative_length(points)[-1])
        if suite == "short":
            junctions = [
                s.start_m
                for prev, s in itertools.pairwise(segments)
                if town.lanes[s.lane_id].internal and not town.lanes[prev.lane_id].internal
            ]
            if not junctions:
                continue
            centre = junctions[int(rng.integers(len(junctions)))]
            start = centre - float(rng.uniform(0.35, 0.6)) * target
        else:
            start = float(rng.uniform(0.0, max(0.0, min(40.0, total - target))))
        if start < 0 or start + target > total:
            continue
        routes.append(_trim(town, f"{suite}_{len(routes):02d}", path, points, segments, stops, start, start + target))
    return routes


# ------------------------------------------------------------------------------------------ XML
class _LaneIndex:
    """KD-tree over the centre points of a town's non-internal passenger lanes (lanes near a point)."""

    def __init__(self, town: Town) -> None:
        lanes = [
            lane
            for lane in town.lanes.values()
            if not lane.internal and town.net.getLane(lane.lane_id).allows("passenger")
        ]
        self.lanes = lanes
        self.owner = np.concatenate([np.full(len(lane.centre), k) for k, lane in enumerate(lanes)])
        self.tree = cKDTree(np.concatenate([lane.centre[:, :2] for lane in lanes]))

    def candidates(self, xy: NDArray[np.float64], radius: float) -> list[tuple[str, float, float]]:
        """``(lane id, planar distance m, arc m along the lane)`` of every lane within ``radius``, nearest first."""
        owners = sorted({int(self.owner[i]) for i in self.tree.query_ball_point(xy, radius + LANE_STEP_M)})
        found = []
        for k in owners:
            distances, arcs = project_to_polyline(xy[None], self.lanes[k].centre)
            if float(distances[0]) <= radius:
                found.append((self.lanes[k].lane_id, float(distances[0]), float(arcs[0])))
        return sorted(found, key=lambda c: c[1])


_LANE_INDEX: dict[int, tuple[Town, _LaneIndex]] = {}


def _lane_index(town: Town) -> _LaneIndex:
    cached = _LANE_INDEX.get(id(town))
    if cached is None or cached[0] is not town:
        cached = (town, _LaneIndex(town))
        _LANE_INDEX[id(town)] = cached
    return cached[1]


def load_route_xml(path: str | os.PathLike[str], town: Town, route_ids: list[str] | None = None) -> list[Route]:
    """Routes of a leaderboard XML file (``<route id town><waypoint x y z .../>``) on ``town``'s network.

    Waypoints are CARLA world coordinates; they are converted with the
    network's ``netOffset`` and joined by shortest paths. Each route's ``meta``
    is not kept; the original waypoints (SUMO frame) are ``waypoints(route)``.
    Raises ``ValueError`` when a waypoint is farther than 12 m from every lane.
    """
    file = Path(path)
    if not file.is_file():
        raise ValueError(f"route file {file} does not exist")
    root = ET.parse(file).getroot()
    offset = net_offset(town)
    routes: list[Route] = []
    for element in root.iter("route"):
        rid = element.get("id", str(len(routes)))
        if route_ids is not None and rid not in route_ids:
            continue
        carla = np.array(
            [[float(w.get("x", 0)), float(w.get("y", 0)), float(w.get("z", 0))] for w in element.iter("waypoint")]
        )
        if carla.shape[0] < 2:
            raise ValueError(f"route file {file}: route {rid!r} has {carla.shape[0]} waypoints, need >= 2")
        routes.append(_route_through(town, f"xml_{rid}", carla_to_sumo(carla, offset)))
    return routes


def xml_waypoints(path: str | os.PathLike[str], town: Town) -> dict[str, NDArray[np.float64]]:
    """``{route id: [W, 3]}`` waypoints of a leaderboard XML file in the SUMO frame of ``town``."""
    root = ET.parse(Path(path)).getroot()
    offset = net_offset(town)
    out: dict[str, NDArray[np.float64]] = {}
    for element in root.iter("route"):
        carla = np.array([[float(w.get(k, 0)) for k in "xyz"] for w in element.iter("waypoint")])
        out[element.get("id", str(len(out)))] = carla_to_sumo(carla, offset)
    return out


_MAX_CANDIDATES = 6  # lanes (one per edge) considered per waypoint
_OFF_LANE_WEIGHT = 4.0  # metres of driving worth one metre between a waypoint and its lane


def _shortest_path(net: Any, start: Any, goal: Any) -> tuple[list[Any], float]:
    """sumolib shortest path ``start`` → ``goal`` (both edges counted whole in the cost); from an edge to itself,
    the shortest loop back to it (a waypoint behind the previous one on the same edge)."""
    if start is not goal:
        found, cost = net.getShortestPath(start, goal, vClass="passenger")
        return (list(found), float(cost)) if found else ([], math.inf)
    loops = []
    for out in start.getOutgoing():
        found, cost = net.getShortestPath(out, goal, vClass="passenger")
        if found:
            loops.append((float(cost) + start.getLength(), [start, *found]))
    if not loops:
        return [], math.inf
    cost, path = min(loops, key=lambda loop: loop[0])
    return path, cost


def _route_through(town: Town, route_id: str, waypoints: NDArray[np.float64]) -> Route:
    """The route joining ``waypoints [W, 3]`` (SUMO frame) along the network.

    Each waypoint may lie on any lane within 12 m (leaderboard files put some in junction centres, where the
    nearest lane is often the wrong road); the lanes are chosen jointly (Viterbi over the candidates, nearest per
    edge) to minimise the driven length between consecutive waypoints plus ``_OFF_LANE_WEIGHT`` × the waypoints'
    distances to their lanes, then joined by shortest paths."""
    net = town.net
    index = _lane_index(town)
    options: list[list[tuple[str, float, float]]] = []  # per waypoint: (lane id, distance m, SUMO lane position m)
    for k, wp in enumerate(waypoints):
        per_edge: dict[str, tuple[str, float, float]] = {}
        for lane_id, distance, along in index.candidates(wp[:2], 12.0):
            lane = town.lanes[lane_id]
            per_edge.setdefault(lane.edge_id, (lane_id, distance, along / max(lane.arc[-1], 1e-9) * lane.sumo_length))
        if not per_edge:
            raise ValueError(f"route {route_id!r}: waypoint {k} at SUMO {wp[:2].tolist()} is not within 12 m of a lane")
        options.append(list(per_edge.values())[:_MAX_CANDIDATES])
    paths: dict[tuple[str, str], tuple[list[str], float]] = {}

    def joining(a: tuple[str, float, float], b: tuple[str, float, float]) -> tuple[list[str], float]:
        """Edges from lane ``a``'s edge to lane ``b``'s (inclusive) and the length driven from ``a`` to ``b``."""
        ea, eb = net.getLane(a[0]).getEdge(), net.getLane(b[0]).getEdge()
        if ea is eb and b[2] >= a[2]:
            return [ea.getID()], b[2] - a[2]
        key = (ea.getID(), eb.getID())
        if key not in paths:
            found, cost = _shortest_path(net, ea, eb)
            paths[key] = ([e.getID() for e in found], cost) if found else ([], math.inf)
        edges, cost = paths[key]
        return edges, cost - a[2] - (eb.getLength() - b[2])  # sumolib's cost counts both end edges whole

    # Viterbi: best[k][j] = (cost, previous option) of reaching option j of waypoint k
    best: list[list[tuple[float, int]]] = [[(_OFF_LANE_WEIGHT * o[1], -1) for o in options[0]]]
    for k in range(1, len(options)):
        row = []
        for b in options[k]:
            row.append(
                min(
                    (best[k - 1][i][0] + joining(a, b)[1] + _OFF_LANE_WEIGHT * b[1], i)
                    for i, a in enumerate(options[k - 1])
                )
            )
        best.append(row)
    j = int(np.argmin([c for c, _ in best[-1]]))
    if not math.isfinite(best[-1][j][0]):
        raise ValueError(f"route {route_id!r}: no path through its waypoints on this network")
    chosen = [j]
    for k in range(len(options) - 1, 0, -1):
        chosen.append(best[k][chosen[-1]][1])
    chosen.reverse()
    located = [options[k][i] for k, i in enumerate(chosen)]
    edges = [net.getLane(located[0][0]).getEdge().getID()]
    hints: dict[int, int] = {0: net.getLane(located[0][0]).getIndex()}
    for a, b in itertools.pairwise(located):
        path, _length = joining(a, b)
        edges.extend(path[1:])
        hints[len(edges) - 1] = net.getLane(b[0]).getIndex()
    points, segments, stops = _lane_path(town, edges, hints)
    arc = cumulative_length(points)
    start = _project_arc(points, arc, waypoints[0, :2], 0.0, float(segments[0].end_m) + 1.0)
    end = start
    for k in range(1, waypoints.shape[0]):
        gap = float(np.linalg.norm(waypoints[k, :2] - waypoints[k - 1, :2]))
        end = _project_arc(points, arc, waypoints[k, :2], end - 1.0, end + 2.0 * gap + 60.0)
    route = _trim(town, route_id, edges, points, segments, stops, start, max(end, start + 2.5 * POINT_SPACING_M))
    chord = float(np.linalg.norm(np.diff(waypoints[:, :2], axis=0), axis=1).sum())
    misses, _ = project_to_polyline(waypoints[:, :2], route.points[:, :2])
    last_miss = float(np.linalg.norm(route.points[-1, :2] - waypoints[-1, :2]))
    if not route.edges or route.length_m < 0.5 * chord or misses.max() > 12.0 or last_miss > 12.0:
        raise ValueError(
            f"route {route_id!r}: the network's lanes do not join its waypoints ({route.length_m:.1f} m of lane "
            f"path for {chord:.1f} m between waypoints, farthest waypoint {misses.max():.1f} m off the path, "
            f"end {last_miss:.1f} m from the last waypoint; edges {list(route.edges)})"
        )
    return route


def _project_arc(
    points: NDArray[np.float64], arc: NDArray[np.float64], xy: NDArray[np.float64], low: float, high: float
) -> float:
    """Arc length of the point of ``points`` nearest ``xy`` among segments starting within ``[low, high]`` m."""
    seg = np.diff(points[:, :2], axis=0)
    rel = xy - points[:-1, :2]
    t = np.clip((rel * seg).sum(1) / np.maximum((seg**2).sum(1), 1e-12), 0.0, 1.0)
    nearest = points[:-1, :2] + t[:, None] * seg
    distance = np.linalg.norm(nearest - xy, axis=1)
    distance[(arc[:-1] < low) | (arc[:-1] > high)] = np.inf
    k = int(np.argmin(distance))
    return float(arc[k] + t[k] * np.linalg.norm(seg[k]))
