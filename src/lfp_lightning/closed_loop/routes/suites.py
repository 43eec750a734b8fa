"""Closed-loop suites ``long`` / ``short`` on the held-out town, generated from a seed.

Paper Sec. IV-A: Town05 Long ≈ 1 km × 10 routes, Town05 Short ≈ 70 m × 32
routes. They are generated deterministically on ``towns.EVAL_TOWN``: chained
``sumolib`` shortest paths between random edges; a short route is a window
around one junction crossing.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from lfp_lightning.closed_loop.routes.lane_path import build_lane_path, passenger_lanes, trim_route
from lfp_lightning.closed_loop.routes.route_types import Route
from lfp_lightning.core.polyline import cumulative_length
from lfp_lightning.simtown.towns import Town

__all__ = ["SUITES", "SuiteSpec", "generate_suite"]


@dataclass(frozen=True)
class SuiteSpec:
    """How many routes a suite has, their length range (m) and the seed that generates them."""

    count: int
    min_length_m: float
    max_length_m: float
    seed: int


SUITES: dict[str, SuiteSpec] = {
    "long": SuiteSpec(count=10, min_length_m=900.0, max_length_m=1100.0, seed=5),
    "short": SuiteSpec(count=32, min_length_m=60.0, max_length_m=80.0, seed=55),
}


def _drivable_edges(town: Town) -> list[str]:
    """Sorted ids of the town's normal edges with a passenger lane."""
    return sorted(
        e.getID()
        for e in town.net.getEdges(withInternal=False)
        if passenger_lanes(e) and e.getFunction() not in ("internal", "crossing", "walkingarea")
    )


def _chained_path(town: Town, rng: np.random.Generator, edges: list[str], min_length: float) -> list[str] | None:
    """Edges of chained shortest paths between random edges, at least ``min_length`` m long (``None``: not reached)."""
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
            points, segments, stops = build_lane_path(town, path)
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
        routes.append(
            trim_route(town, f"{suite}_{len(routes):02d}", path, points, segments, stops, start, start + target)
        )
    return routes
