"""Where a leaderboard waypoint may lie on a SUMO network: candidate lanes near it, one per edge.

``route_graph(town)`` indexes a town's driving lanes (normal and the junction
lanes of passenger connections) and all its lanes in KD-trees (cached per
town); ``places`` lists a waypoint's candidate ``Place``s, nearest first, or
raises a one-line ``ValueError`` when the network leaves its part of the town
out (``COVER_M``) or no driving lane is near (``SNAP_M``). Distances in metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from lfp_lightning.core.polyline import project_to_polyline
from lfp_lightning.simtown.ego_plan import via_chain
from lfp_lightning.simtown.towns import LANE_STEP_M, Town

__all__ = ["COVER_M", "SNAP_M", "LaneTree", "Place", "RouteGraph", "places", "route_graph"]

COVER_M = 12.0  # a waypoint farther than this (planar) from every lane of any kind lies where the network has no road
SNAP_M = 25.0  # the farthest driving lane (3-D distance) a waypoint off every driving lane may be matched to
_INSIDE_MARGIN_M = 0.5  # a waypoint within half its nearest lane's width plus this lies on that lane
_MAX_CANDIDATES = 10  # places (the nearest one per edge) considered per waypoint


class LaneTree:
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
class RouteGraph:
    """A town's driving lanes (normal and junction-internal), all its lanes, and each internal lane's connection."""

    town: Town
    driving: LaneTree
    every: LaneTree
    connection_of: dict[str, Any]  # internal lane id -> the sumolib connection whose via chain holds it


_GRAPHS: dict[int, RouteGraph] = {}


def route_graph(town: Town) -> RouteGraph:
    """The ``RouteGraph`` of ``town`` (built once per town object)."""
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
    graph = RouteGraph(town, LaneTree(driving), LaneTree(list(town.lanes.values())), connection_of)
    _GRAPHS[id(town)] = graph
    return graph


@dataclass(frozen=True)
class Place:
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


def places(graph: RouteGraph, route_id: str, k: int, wp: NDArray[np.float64], where: str) -> list[Place]:
    """Candidate places of waypoint ``k`` (see ``route_xml.route_through``), nearest first, the nearest one per edge."""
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
    per_edge: dict[str, Place] = {}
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
            place = Place(lane_id, distance, planar, along, entry, exit_, float(inner))
        else:
            pos = along / max(lane.arc[-1], 1e-9) * lane.sumo_length
            spot = (lane.edge_id, float(pos), int(net.getLane(lane_id).getIndex()))
            place = Place(lane_id, distance, planar, along, spot, spot)
        per_edge[lane.edge_id] = place
    return list(per_edge.values())[:_MAX_CANDIDATES]
