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
``(x + off_x, −y + off_y)`` with the network's ``netOffset``, and joins the
waypoints by shortest paths as the leaderboard's ``GlobalRoutePlanner`` does
(``_route_through`` says how the lanes are matched and where that differs).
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
COVER_M = 12.0  # a waypoint farther than this (planar) from every lane of any kind lies where the network has no road
SNAP_M = 25.0  # the farthest driving lane (3-D distance) a waypoint off every driving lane may be matched to
_INSIDE_MARGIN_M = 0.5  # a waypoint within half its nearest lane's width plus this lies on that lane
_MAX_CANDIDATES = 10  # places (the nearest one per edge) considered per waypoint
_OFF_LANE_WEIGHT = 4.0  # metres of driving worth one metre between a waypoint and its lane


class _LaneIndex:
    """KD-tree over the centre points of some of a town's lanes (lanes near a point)."""

    def __init__(self, lanes: list[Any]) -> None:
        if not lanes:
            raise ValueError("lane index: the network has no lanes of the kind asked for")
        self.lanes = lanes
        self.owner = np.concatenate([np.full(len(lane.centre), k) for k, lane in enumerate(lanes)])
        self.tree = cKDTree(np.concatenate([lane.centre[:, :2] for lane in lanes]))

    def candidates(self, point: NDArray[np.float64], radius: float) -> list[tuple[str, float, float, float]]:
        """``(lane id, 3-D distance m, planar distance m, arc m along the lane)`` of every lane within ``radius``
        (3-D: ``point [3]`` against the lane's height at its nearest planar point), nearest first."""
        owners = sorted({int(self.owner[i]) for i in self.tree.query_ball_point(point[:2], radius + LANE_STEP_M)})
        found = []
        for k in owners:
            lane = self.lanes[k]
            planar, arcs = project_to_polyline(point[None, :2], lane.centre)
            height = float(np.interp(arcs[0], lane.arc, lane.centre[:, 2])) - float(point[2])
            distance = math.hypot(float(planar[0]), height)
            if distance <= radius:
                found.append((lane.lane_id, distance, float(planar[0]), float(arcs[0])))
        return sorted(found, key=lambda c: c[1])

    def nearest_planar(self, xy: NDArray[np.float64]) -> float:
        """Planar distance (m) from ``xy`` to the nearest of the lanes' centre lines."""
        distance, _ = self.tree.query(xy)
        owners = {int(self.owner[i]) for i in self.tree.query_ball_point(xy, float(distance) + LANE_STEP_M)}
        return min(float(project_to_polyline(xy[None], self.lanes[k].centre)[0][0]) for k in owners)


@dataclass(frozen=True)
class _RouteGraph:
    """A town's driving lanes (normal and junction-internal), all its lanes, and each internal lane's connection."""

    town: Town
    driving: _LaneIndex
    every: _LaneIndex
    connection_of: dict[str, Any]  # internal lane id -> the sumolib connection whose via chain holds it


_GRAPHS: dict[int, _RouteGraph] = {}


def _route_graph(town: Town) -> _RouteGraph:
    cached = _GRAPHS.get(id(town))
    if cached is not None and cached.town is town:
        return cached
    net = town.net
    connection_of: dict[str, Any] = {}
    for edge in net.getEdges(withInternal=False):
        for lane in edge.getLanes():
            for conn in lane.getOutgoing():
                if conn.getFromLane().allows("passenger") and conn.getToLane().allows("passenger"):
                    for via in via_chain(town, conn):
                        connection_of.setdefault(via, conn)
    driving = [
        lane
        for lane in town.lanes.values()
        if net.getLane(lane.lane_id).allows("passenger") and (not lane.internal or lane.lane_id in connection_of)
    ]
    graph = _RouteGraph(town, _LaneIndex(driving), _LaneIndex(list(town.lanes.values())), connection_of)
    _GRAPHS[id(town)] = graph
    return graph


def _read_routes(file: Path) -> list[tuple[str, NDArray[np.float64]]]:
    """``[(route id, CARLA waypoints [W, 3])]`` of a leaderboard route file; ``ValueError`` naming the file."""
    if not file.is_file():
        raise ValueError(f"route file {file} does not exist")
    try:
        root = ET.parse(file).getroot()
    except ET.ParseError as err:
        raise ValueError(f"route file {file}: not valid XML ({err})") from None
    routes = []
    for element in root.iter("route"):
        rid = element.get("id", str(len(routes)))
        try:
            carla = np.array([[float(w.get(k, 0)) for k in "xyz"] for w in element.iter("waypoint")])
        except ValueError as err:
            raise ValueError(f"route file {file}: route {rid!r} has a waypoint that is not numeric ({err})") from None
        routes.append((rid, carla.reshape(-1, 3)))
    return routes


def load_route_xml(path: str | os.PathLike[str], town: Town, route_ids: list[str] | None = None) -> list[Route]:
    """Routes of a leaderboard XML file (``<route id town><waypoint x y z .../>``) on ``town``'s network.

    Waypoints are CARLA world coordinates; they are converted with the
    network's ``netOffset`` and joined by shortest paths on the network's edge
    graph, as the leaderboard joins them with CARLA's ``GlobalRoutePlanner``
    (see ``_route_through``). Each route's ``meta`` is not kept; the original
    waypoints (SUMO frame) are ``xml_waypoints``. Raises ``ValueError`` with a
    one-line reason when a route cannot be rebuilt, e.g. a waypoint farther
    than ``COVER_M`` from every lane (a part of the town the network leaves out).
    """
    file = Path(path)
    offset = net_offset(town)
    routes: list[Route] = []
    for rid, carla in _read_routes(file):
        if route_ids is not None and rid not in route_ids:
            continue
        if carla.shape[0] < 2:
            raise ValueError(f"route file {file}: route {rid!r} has {carla.shape[0]} waypoints, need >= 2")
        routes.append(_route_through(town, f"xml_{rid}", carla_to_sumo(carla, offset), carla))
    return routes


def xml_waypoints(path: str | os.PathLike[str], town: Town) -> dict[str, NDArray[np.float64]]:
    """``{route id: [W, 3]}`` waypoints of a leaderboard XML file in the SUMO frame of ``town``."""
    offset = net_offset(town)
    return {rid: carla_to_sumo(carla, offset) for rid, carla in _read_routes(Path(path))}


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


@dataclass(frozen=True)
class _Place:
    """Where a waypoint may lie: on a normal lane at a SUMO lane position, or on a junction's connection.

    The path reaches it at ``entry`` and leaves it from ``exit`` (``(edge id, SUMO position m, lane index)``):
    the same point for a normal lane; the end of the connection's from-edge and the start of its to-edge for
    an internal lane (``inner_m``: the driving length from entry to the waypoint's point on the connection)."""

    lane_id: str
    distance: float  # 3-D metres from the waypoint
    planar: float  # planar metres from the waypoint
    along: float  # arc metres along the lane (densified centre line)
    entry: tuple[str, float, int]
    exit: tuple[str, float, int]
    inner_m: float = 0.0

    @property
    def internal(self) -> bool:
        """On a junction's connection (entered at one place, left at another)."""
        return self.entry != self.exit


def _places(graph: _RouteGraph, route_id: str, k: int, wp: NDArray[np.float64], where: str) -> list[_Place]:
    """Candidate places of waypoint ``k`` (see ``_route_through``), nearest first, the nearest one per edge."""
    town, net = graph.town, graph.town.net
    cover = graph.every.nearest_planar(wp[:2])
    if cover > COVER_M:
        raise ValueError(
            f"route {route_id!r}: {where} is {cover:.1f} m from the nearest lane (> {COVER_M:.0f} m): "
            "the network leaves this part of the town out"
        )
    found = graph.driving.candidates(wp, SNAP_M)
    if not found:
        raise ValueError(
            f"route {route_id!r}: {where} has no driving lane within {SNAP_M:.0f} m (3-D; its z is {wp[2]:.1f} m)"
        )
    nearest = town.lanes[found[0][0]]
    inside = found[0][1] <= nearest.width / 2 + _INSIDE_MARGIN_M
    radius = found[0][1] + nearest.width if inside else SNAP_M
    per_edge: dict[str, _Place] = {}
    for lane_id, distance, planar, along in found:
        lane = town.lanes[lane_id]
        if distance > radius or lane.edge_id in per_edge:
            continue
        if lane.internal:
            conn = graph.connection_of[lane_id]
            chain = via_chain(town, conn)
            inner = sum(town.lanes[v].arc[-1] for v in chain[: chain.index(lane_id)]) + along
            a, b = conn.getFromLane(), conn.getToLane()
            entry = (a.getEdge().getID(), float(a.getEdge().getLength()), int(a.getIndex()))
            exit_ = (b.getEdge().getID(), 0.0, int(b.getIndex()))
            place = _Place(lane_id, distance, planar, along, entry, exit_, float(inner))
        else:
            pos = along / max(lane.arc[-1], 1e-9) * lane.sumo_length
            spot = (lane.edge_id, float(pos), int(net.getLane(lane_id).getIndex()))
            place = _Place(lane_id, distance, planar, along, spot, spot)
        per_edge[lane.edge_id] = place
    return list(per_edge.values())[:_MAX_CANDIDATES]


def _route_through(
    town: Town, route_id: str, waypoints: NDArray[np.float64], carla: NDArray[np.float64] | None = None
) -> Route:
    """The route joining ``waypoints [W, 3]`` (SUMO frame; ``carla`` the same in CARLA's frame, for messages).

    The leaderboard's ``interpolate_trajectory`` snaps each waypoint to its
    nearest driving lane (``Map.get_waypoint``: 3-D distance, junction lanes
    included) and joins consecutive ones by the shortest path on the lane graph
    (``GlobalRoutePlanner``: A* on lengths, lane changes free). Here the same
    runs on SUMO's graph with sumolib's shortest paths: an edge holds the
    parallel lanes of one direction, so lane changes are free too, and a
    waypoint on a junction lane pins the route to that lane's connection.

    One departure, for files whose waypoints are not on lane centres: each
    waypoint's lane is chosen among a few candidates, jointly for the whole
    route (Viterbi), minimising the driven length plus ``_OFF_LANE_WEIGHT``
    (4) × the 3-D distances from the waypoints to their lanes. A waypoint that
    lies on a driving lane (within half its width + 0.5 m; Town05 Long's all
    do) may take that lane or one at most a lane width farther (the neighbour,
    or the opposite direction's first lane when it sits near the centre line).
    A waypoint on no driving lane may take any driving lane within ``SNAP_M``:
    Town05 Short puts waypoints on sidewalks 4–14 m from the nearest driving
    lane, which is often the other direction's, and the nearest-lane snap then
    loops round blocks (on ``Town05.net.xml`` 20 of the 28 routes it covers
    become 180–1521 m long; chosen jointly, the 28 are 68–443 m). A waypoint
    farther than ``COVER_M`` (planar) from every lane of any kind marks a part
    of the town the network leaves out; that and any other reason the route
    cannot be rebuilt is a one-line ``ValueError``.
    """
    net = town.net
    graph = _route_graph(town)
    carla = sumo_to_carla(waypoints, net_offset(town)) if carla is None else carla
    wheres = [f"waypoint {k} (CARLA x={carla[k, 0]:.1f}, y={carla[k, 1]:.1f})" for k in range(len(waypoints))]
    options = [_places(graph, route_id, k, wp, wheres[k]) for k, wp in enumerate(waypoints)]
    paths: dict[tuple[str, str], tuple[list[str], float]] = {}

    def joining(a: _Place, b: _Place) -> tuple[list[str], float]:
        """Edges from ``a``'s exit edge to ``b``'s entry edge (inclusive) and the length driven from ``a`` to ``b``."""
        if a.internal and b.internal and a.entry == b.entry and a.exit == b.exit and b.inner_m >= a.inner_m:
            return [], b.inner_m - a.inner_m  # both on one connection
        (ea_id, pa, _), (eb_id, pb, _) = a.exit, b.entry  # the rest of ``a``'s connection is not counted
        if ea_id == eb_id and pb >= pa:
            return [ea_id], pb - pa + b.inner_m
        key = (ea_id, eb_id)
        if key not in paths:
            found, cost = _shortest_path(net, net.getEdge(ea_id), net.getEdge(eb_id))
            paths[key] = ([e.getID() for e in found], cost) if found else ([], math.inf)
        edges, cost = paths[key]
        return edges, cost - pa - (net.getEdge(eb_id).getLength() - pb) + b.inner_m

    # Viterbi: best[k][j] = (cost, previous option) of reaching option j of waypoint k
    best: list[list[tuple[float, int]]] = [[(_OFF_LANE_WEIGHT * o.distance, -1) for o in options[0]]]
    for k in range(1, len(options)):
        best.append(
            [
                min(
                    (best[k - 1][i][0] + joining(a, b)[1] + _OFF_LANE_WEIGHT * b.distance, i)
                    for i, a in enumerate(options[k - 1])
                )
                for b in options[k]
            ]
        )
    j = int(np.argmin([c for c, _ in best[-1]]))
    if not math.isfinite(best[-1][j][0]):
        raise ValueError(f"route {route_id!r}: no driving path joins its waypoints on this network")
    chosen = [j]
    for k in range(len(options) - 1, 0, -1):
        chosen.append(best[k][chosen[-1]][1])
    chosen.reverse()
    located = [options[k][i] for k, i in enumerate(chosen)]

    edges = [located[0].entry[0]]
    hints: dict[int, int] = {0: located[0].entry[2]}
    at_edge = [0]  # index in ``edges`` of each waypoint's entry edge
    if located[0].internal:
        edges.append(located[0].exit[0])
        hints[1] = located[0].exit[2]
    for a, b in itertools.pairwise(located):
        path, _length = joining(a, b)
        if not path:  # on the same connection as the previous waypoint
            at_edge.append(at_edge[-1])
            continue
        edges.extend(path[1:])
        at_edge.append(len(edges) - 1)
        hints[len(edges) - 1] = b.entry[2]
        if b.internal:
            edges.append(b.exit[0])
            hints[len(edges) - 1] = b.exit[2]
    points, segments, stops = _lane_path(town, edges, hints)
    arcs = _waypoint_arcs(town, points, segments, located, at_edge, waypoints)
    start, end = arcs[0], max(arcs[-1], arcs[0] + 2.5 * POINT_SPACING_M)
    route = _trim(town, route_id, edges, points, segments, stops, start, end)
    misses, _ = project_to_polyline(waypoints[:, :2], route.points[:, :2])
    slack = misses - np.array([p.planar for p in located])
    if slack.max() > 10.0:
        k = int(np.argmax(slack))
        raise ValueError(
            f"route {route_id!r}: the rebuilt path passes {misses[k]:.1f} m from {wheres[k]}, whose lane "
            f"{located[k].lane_id} is {located[k].planar:.1f} m from it; edges {list(route.edges)}"
        )
    return route


def _waypoint_arcs(
    town: Town,
    points: NDArray[np.float64],
    segments: list[RouteSegment],
    located: list[_Place],
    at_edge: list[int],
    waypoints: NDArray[np.float64],
) -> list[float]:
    """Arc length (m) along ``points`` of each waypoint's place: its lane position on its edge's piece, or its
    point on the junction lane (projected within the junction when the lane path took another connection)."""
    normal: list[RouteSegment] = []
    inner: dict[tuple[int, str], RouteSegment] = {}  # (index of the edge before the junction, lane id)
    for s in segments:
        if town.lanes[s.lane_id].internal:
            inner.setdefault((len(normal) - 1, s.lane_id), s)
        else:
            normal.append(s)
    arc = cumulative_length(points)
    arcs: list[float] = []
    for k, place in enumerate(located):
        i = at_edge[k]
        if place.internal:
            segment = inner.get((i, place.lane_id))
            if segment is not None:
                value = segment.start_m + min(place.along, segment.end_m - segment.start_m)
            else:
                low, high = normal[i].end_m - 5.0, normal[min(i + 1, len(normal) - 1)].start_m + 5.0
                value = _project_arc(points, arc, waypoints[k, :2], low, high)
        else:
            segment = normal[i]
            share = min(max(place.along / max(town.lanes[place.lane_id].arc[-1], 1e-9), 0.0), 1.0)
            value = segment.start_m + share * (segment.end_m - segment.start_m)
        arcs.append(max(value, arcs[-1]) if arcs else value)
    return arcs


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
    if not np.isfinite(distance).any():
        return float(np.clip(low, arc[0], arc[-1]))
    k = int(np.argmin(distance))
    return float(arc[k] + t[k] * np.linalg.norm(seg[k]))
