"""Leaderboard route XML files on any SUMO network, rebuilt as the leaderboard's planner joins waypoints.

``load_route_xml`` reads leaderboard route files (CARLA world coordinates,
left-handed) on any SUMO network: CARLA ``(x, y)`` → SUMO
``(x + off_x, −y + off_y)`` with the network's ``netOffset``, and joins the
waypoints by shortest paths as the leaderboard's ``GlobalRoutePlanner`` does
(``route_through`` says how the lanes are matched and where that differs).
"""

from __future__ import annotations

import itertools
import math
import os
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lfp_lightning.closed_loop.carla.carla_frame import carla_to_sumo, net_offset, sumo_to_carla
from lfp_lightning.closed_loop.routes.lane_path import build_lane_path, trim_route
from lfp_lightning.closed_loop.routes.route_types import POINT_SPACING_M, Route, RouteSegment
from lfp_lightning.closed_loop.routes.waypoint_places import Place, places, route_graph
from lfp_lightning.core.polyline import cumulative_length, project_to_polyline
from lfp_lightning.simtown.towns import Town

__all__ = ["load_route_xml", "route_through", "xml_waypoints"]

_OFF_LANE_WEIGHT = 4.0  # metres of driving worth one metre between a waypoint and its lane


def _read_routes(file: Path) -> list[tuple[str, NDArray[np.float64]]]:
    """``[(route id, CARLA waypoints [W, 3])]`` of a leaderboard route file; ``ValueError`` naming the file."""
    if not file.is_file():
        raise ValueError(f"route file {file} does not exist")
    try:
        root = ET.parse(file).getroot()
    except ET.ParseError as err:
        raise ValueError(f"route file {file}: not valid XML ({err})") from None
    routes: list[tuple[str, NDArray[np.float64]]] = []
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
    (see ``route_through``). Each route's ``meta`` is not kept; the original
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
        routes.append(route_through(town, f"xml_{rid}", carla_to_sumo(carla, offset), carla))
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


def route_through(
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
    graph = route_graph(town)
    carla = sumo_to_carla(waypoints, net_offset(town)) if carla is None else carla
    wheres = [f"waypoint {k} (CARLA x={carla[k, 0]:.1f}, y={carla[k, 1]:.1f})" for k in range(len(waypoints))]
    options = [places(graph, route_id, k, wp, wheres[k]) for k, wp in enumerate(waypoints)]
    joining = _Joining(town.net)
    located = _choose_places(options, joining, route_id)
    edges, hints, at_edge = _edges_through(located, joining)
    points, segments, stops = build_lane_path(town, edges, hints)
    arcs = _waypoint_arcs(town, points, segments, located, at_edge, waypoints)
    start, end = arcs[0], max(arcs[-1], arcs[0] + 2.5 * POINT_SPACING_M)
    route = trim_route(town, route_id, edges, points, segments, stops, start, end)
    _check_rebuilt(route, waypoints, located, wheres)
    return route


class _Joining:
    """How the route joins two consecutive waypoint places, with the edge-to-edge shortest paths cached."""

    def __init__(self, net: Any) -> None:
        self._net = net
        self._paths: dict[tuple[str, str], tuple[list[str], float]] = {}

    def __call__(self, a: Place, b: Place) -> tuple[list[str], float]:
        """Edges from ``a``'s exit edge to ``b``'s entry edge (inclusive) and the length driven from ``a`` to ``b``."""
        net = self._net
        if a.internal and b.internal and a.entry == b.entry and a.exit == b.exit and b.inner_m >= a.inner_m:
            return [], b.inner_m - a.inner_m  # both on one connection
        (ea_id, pa, _), (eb_id, pb, _) = a.exit, b.entry  # the rest of ``a``'s connection is not counted
        if ea_id == eb_id and pb >= pa:
            return [ea_id], pb - pa + b.inner_m
        key = (ea_id, eb_id)
        if key not in self._paths:
            found, cost = _shortest_path(net, net.getEdge(ea_id), net.getEdge(eb_id))
            self._paths[key] = ([e.getID() for e in found], cost) if found else ([], math.inf)
        edges, cost = self._paths[key]
        return edges, cost - pa - (net.getEdge(eb_id).getLength() - pb) + b.inner_m


def _choose_places(options: list[list[Place]], joining: _Joining, route_id: str) -> list[Place]:
    """One place per waypoint, jointly (Viterbi): least driven length plus ``_OFF_LANE_WEIGHT`` × lane distances."""
    # best[k][j] = (cost, previous option) of reaching option j of waypoint k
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
    return [options[k][i] for k, i in enumerate(chosen)]


def _edges_through(located: list[Place], joining: _Joining) -> tuple[list[str], dict[int, int], list[int]]:
    """The route's edges through the chosen places, lane-index hints ``{edge index: lane index}`` for the lane
    path, and the index in the edges of each waypoint's entry edge."""
    edges = [located[0].entry[0]]
    hints: dict[int, int] = {0: located[0].entry[2]}
    at_edge = [0]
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
    return edges, hints, at_edge


def _check_rebuilt(route: Route, waypoints: NDArray[np.float64], located: list[Place], wheres: list[str]) -> None:
    """``ValueError`` when the rebuilt route passes more than 10 m farther from a waypoint than its lane does."""
    misses, _ = project_to_polyline(waypoints[:, :2], route.points[:, :2])
    slack = misses - np.array([p.planar for p in located])
    if slack.max() > 10.0:
        k = int(np.argmax(slack))
        raise ValueError(
            f"route {route.route_id!r}: the rebuilt path passes {misses[k]:.1f} m from {wheres[k]}, whose lane "
            f"{located[k].lane_id} is {located[k].planar:.1f} m from it; edges {list(route.edges)}"
        )


def _waypoint_arcs(
    town: Town,
    points: NDArray[np.float64],
    segments: list[RouteSegment],
    located: list[Place],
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
