"""What the runner checks in the world each step for the scorer: contacts, red lights crossed, route lanes, arc.

Frames: SUMO network frame, metres. Contacts are separating-axis tests of
oriented footprint rectangles; a red light is crossed when the ego's front
bumper passes a route stop line while SUMO shows red for that link; "on the
route's lanes" means within a lane's half width (plus a tolerance) of the
centre line of any lane the route may use.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from lfp_lightning.closed_loop.routes.route_types import Route
from lfp_lightning.closed_loop.scoring.score_types import CollisionKind, ContactEvent
from lfp_lightning.core.label_classes import Agent
from lfp_lightning.core.polyline import project_to_polyline
from lfp_lightning.simtown.scene import ActorBox
from lfp_lightning.simtown.towns import Town

__all__ = ["RouteLanes", "boxes_overlap", "contacts", "ego_arc", "red_lights_crossed"]


def boxes_overlap(a: NDArray[np.float64], b: NDArray[np.float64]) -> bool:
    """Separating-axis test of two convex polygons ``[4, 2]`` (oriented rectangles)."""
    for poly in (a, b):
        edges = np.roll(poly, -1, axis=0) - poly
        for edge in edges:
            axis = np.array([-edge[1], edge[0]])
            pa, pb = a @ axis, b @ axis
            if pa.max() < pb.min() or pb.max() < pa.min():
                return False
    return True


def contacts(ego: ActorBox, actors: list[ActorBox], actor_ids: list[str]) -> tuple[ContactEvent, ...]:
    """The actors whose footprint overlaps the ego's (``actor_ids`` aligned with ``actors``)."""
    corners = ego.footprint()
    found: list[ContactEvent] = []
    if not actors:
        return ()
    centres = np.array([a.center[:2] for a in actors])
    radii = np.array([0.5 * math.hypot(a.size[0], a.size[1]) for a in actors])
    near = np.linalg.norm(centres - ego.center[:2], axis=1) <= radii + 0.5 * math.hypot(*ego.size[:2])
    for k in np.flatnonzero(near):
        actor = actors[int(k)]
        if boxes_overlap(corners, actor.footprint()):
            kind = CollisionKind.PEDESTRIAN if actor.kind == int(Agent.PEDESTRIAN) else CollisionKind.VEHICLE
            found.append(ContactEvent(actor_ids[int(k)], kind))
    return tuple(found)


def red_lights_crossed(api: Any, route: Route, before: float, after: float) -> tuple[str, ...]:
    """Route stop lines (``"tls:link"``) the ego's front bumper crossed (arc ``before`` → ``after`` m) while SUMO
    showed red."""
    crossed = []
    for stop in route.stop_lines:
        if before < stop.arc_m <= after:
            state = api.trafficlight.getRedYellowGreenState(stop.tls_id)
            char = state[stop.link_index] if stop.link_index < len(state) else "o"
            if char in "rR":
                crossed.append(f"{stop.tls_id}:{stop.link_index}")
    return tuple(crossed)


class RouteLanes:
    """KD-tree of the lanes a route may use (centre points with half widths plus ``tolerance`` metres)."""

    def __init__(self, town: Town, route: Route, tolerance: float) -> None:
        net = town.net
        lane_ids: set[str] = set(route.lane_ids())
        for edge_id in route.edges:
            lane_ids.update(ln.getID() for ln in net.getEdge(edge_id).getLanes() if ln.allows("passenger"))
        for a, b in zip(route.edges[:-1], route.edges[1:], strict=True):
            for conn in net.getEdge(a).getOutgoing().get(net.getEdge(b), []):
                via = conn.getViaLaneID()
                while via and via in town.lanes and via not in lane_ids:
                    lane_ids.add(via)
                    outgoing = net.getLane(via).getOutgoing()
                    via = outgoing[0].getViaLaneID() if outgoing else ""
        points, widths = [], []
        for lane_id in sorted(lane_ids):
            if lane_id in town.lanes:
                lane = town.lanes[lane_id]
                points.append(lane.centre[:, :2])
                widths.append(np.full(len(lane.centre), lane.width / 2.0 + tolerance))
        self.tree = cKDTree(np.concatenate(points))
        self.half_width = np.concatenate(widths)

    def contains(self, xy: NDArray[np.float64]) -> bool:
        """Whether ``xy [2]`` lies on one of the lanes."""
        distances, index = self.tree.query(xy, k=4)
        return bool((np.atleast_1d(distances) <= self.half_width[np.atleast_1d(index)]).any())


def ego_arc(route: Route, route_arc: NDArray[np.float64], xy: tuple[float, float], previous: float) -> float:
    """Arc length (m) of the ego's projection on the route (``route_arc``: its cumulative length), searched from
    10 m behind to 30 m ahead of the ``previous`` one."""
    window = (route_arc >= previous - 10.0) & (route_arc <= previous + 30.0)
    idx = np.flatnonzero(window)
    n = len(route_arc)
    lo, hi = max(int(idx[0]) if idx.size else 0, 0), min(int(idx[-1]) + 2 if idx.size else n, n)
    if hi - lo < 2:
        lo, hi = max(0, n - 2), n
    _, s = project_to_polyline(np.asarray([xy]), route.points[lo:hi])
    return float(route_arc[lo] + s[0])
