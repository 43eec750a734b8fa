"""Route suites on the held-out town and leaderboard route XML files on SUMO networks."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lfp_lightning.closed_loop.routes import (
    carla_to_sumo,
    generate_suite,
    load_route_xml,
    route_from_edges,
    sumo_to_carla,
    xml_waypoints,
)
from lfp_lightning.core.polyline import project_to_polyline
from lfp_lightning.simtown.towns import load_network_town
from paths import CARLA_DIR

TOWN05_NET = CARLA_DIR / "Town05.net.xml"
TOWN05_LONG = CARLA_DIR / "routes_town05_long.xml"
TOWN05_SHORT = CARLA_DIR / "routes_town05_short.xml"


def _check_route(town, route):
    steps = np.linalg.norm(np.diff(route.points[:, :2], axis=0), axis=1)
    assert steps.max() <= 1.0 + 1e-6 and steps.min() > 0
    for a, b in zip(route.edges[:-1], route.edges[1:], strict=True):
        assert town.net.getEdge(b) in town.net.getEdge(a).getOutgoing()
    # every route point lies on (within half a lane of) the lane its segment names
    for segment in route.segments:
        lane = town.lanes[segment.lane_id]
        arc = np.concatenate([[0.0], np.cumsum(steps)])
        inside = (arc >= segment.start_m + 0.5) & (arc <= segment.end_m - 0.5)
        if inside.any():
            distance, _ = project_to_polyline(route.points[inside], lane.centre)
            assert distance.max() < lane.width / 2 + 0.05 or lane.internal is False


@pytest.mark.parametrize(("suite", "count", "low", "high"), [("long", 10, 900.0, 1100.0), ("short", 32, 60.0, 80.0)])
def test_suites_have_the_expected_counts_and_lengths(eval_town, suite, count, low, high):
    routes = generate_suite(eval_town, suite)
    assert len(routes) == count
    lengths = np.array([r.length_m for r in routes])
    assert (lengths >= low - 1.0).all() and (lengths <= high + 1.0).all()
    assert len({r.route_id for r in routes}) == count
    for route in routes:
        _check_route(eval_town, route)
    if suite == "short":  # each short route crosses a junction
        assert all(any(eval_town.lanes[s.lane_id].internal for s in r.segments) for r in routes)


def test_suites_are_deterministic(eval_town):
    first, second = generate_suite(eval_town, "short"), generate_suite(eval_town, "short")
    assert [r.edges for r in first] == [r.edges for r in second]
    for a, b in zip(first, second, strict=True):
        np.testing.assert_array_equal(a.points, b.points)
    other = generate_suite(eval_town, "short", seed=123)
    assert [r.edges for r in other] != [r.edges for r in first]


def test_route_from_edges_trims_to_the_requested_window(eval_town):
    route = generate_suite(eval_town, "long", count=1)[0]
    part = route_from_edges(eval_town, list(route.edges[:3]), "part", start_m=5.0, length_m=40.0)
    assert part.length_m == pytest.approx(40.0, abs=0.5)
    assert part.start_pos_m > 0


def test_carla_sumo_conversion_round_trip():
    offset = (270.80, 200.32)
    carla = np.array([[10.0, -20.0, 1.5], [-3.0, 4.0, 0.0]])
    sumo = carla_to_sumo(carla, offset)
    np.testing.assert_allclose(sumo[0], [280.80, 220.32, 1.5])
    np.testing.assert_allclose(sumo_to_carla(sumo, offset), carla)


@pytest.mark.skipif(
    not (TOWN05_NET.is_file() and TOWN05_LONG.is_file()),
    reason=f"CARLA Town05 network/routes not present in {CARLA_DIR} (public data, not shipped with the package)",
)
def test_town05_long_xml_waypoints_lie_on_lanes():
    town = load_network_town(TOWN05_NET)
    waypoints = xml_waypoints(TOWN05_LONG, town)
    assert len(waypoints) == 10 and sum(len(w) for w in waypoints.values()) == 330
    # reference: planar distance to every passenger-lane segment of the SUMO network (sumolib shapes)
    segments = []
    for edge in town.net.getEdges(withInternal=False):
        for lane in edge.getLanes():
            if lane.allows("passenger"):
                shape = np.asarray(lane.getShape())[:, :2]
                segments.append(np.stack([shape[:-1], shape[1:]], axis=1))
    seg = np.concatenate(segments)  # [S, 2, 2]
    points = np.concatenate(list(waypoints.values()))[:, :2]
    rel, d = points[:, None] - seg[None, :, 0], seg[:, 1] - seg[:, 0]
    t = np.clip((rel * d).sum(-1) / np.maximum((d * d).sum(-1), 1e-12), 0.0, 1.0)
    distances = np.linalg.norm(rel - t[..., None] * d, axis=-1).min(axis=1)
    assert np.median(distances) < 0.1
    routes = load_route_xml(TOWN05_LONG, town)
    assert len(routes) == 10
    off_route = []
    for route, points in zip(routes, waypoints.values(), strict=True):
        _check_route(town, route)
        along, _ = project_to_polyline(points[:, :2], route.points[:, :2])
        off_route.append(along)
        assert 400.0 < route.length_m < 2500.0
    off = np.concatenate(off_route)
    # the route passes through its waypoints, except where SUMO's Town05 connects only another lane of the
    # same road (route 17 enters edge 35 on lane 2 while its waypoints sit on lane 4): never beyond two lanes
    assert np.median(off) < 0.1
    assert (off < 3.6).mean() > 0.9
    assert off.max() < 7.5


def test_xml_routes_off_the_network_are_skipped_with_a_reason(eval_town, tmp_path):
    from lfp_lightning.closed_loop.routes import net_offset
    from lfp_lightning.closed_loop.runner.evaluation import RouteSource

    offset = net_offset(eval_town)
    good = sumo_to_carla(generate_suite(eval_town, "short")[0].points[[0, -1]], offset)
    far = good + 5000.0  # kilometres outside the town

    def route_xml(route_id, points):
        waypoints = "".join(f'<waypoint x="{x}" y="{y}" z="{z}"/>' for x, y, z in points)
        return f'<route id="{route_id}" town="town_eval">{waypoints}</route>'

    path = tmp_path / "routes.xml"
    path.write_text(f"<routes>{route_xml('7', good)}{route_xml('8', far)}</routes>")
    _town, routes, skipped = RouteSource(f"xml:{path}", str(eval_town.net_file)).load()
    assert [r.route_id for r in routes] == ["xml_7"] and list(skipped) == ["8"]
    assert "the network leaves this part of the town out" in skipped["8"] and "\n" not in skipped["8"]
    path.write_text(f"<routes>{route_xml('8', far)}</routes>")
    with pytest.raises(ValueError, match="no route fits"):
        RouteSource(f"xml:{path}", str(eval_town.net_file)).load()


def test_xml_waypoint_nearer_the_opposite_lane_still_follows_the_route(eval_town, tmp_path):
    from lfp_lightning.closed_loop.routes import net_offset

    route = generate_suite(eval_town, "short")[0]
    start, end = route.points[0, :2], route.points[-1, :2]
    heading = route.points[1, :2] - route.points[0, :2]
    left = np.array([-heading[1], heading[0]]) / np.linalg.norm(heading)
    lane = eval_town.lanes[route.segments[0].lane_id]
    shifted = start + 0.8 * lane.width * left  # nearer the lane of the other direction than its own
    points = np.array([[*shifted, 0.0], [*end, 0.0]])
    carla = sumo_to_carla(points, net_offset(eval_town))
    waypoints = "".join(f'<waypoint x="{x}" y="{y}" z="{z}"/>' for x, y, z in carla)
    path = tmp_path / "routes.xml"
    path.write_text(f'<routes><route id="0" town="town_eval">{waypoints}</route></routes>')
    (rebuilt,) = load_route_xml(path, eval_town)
    assert rebuilt.edges[0] == route.edges[0] and rebuilt.edges[-1] == route.edges[-1]
    assert rebuilt.length_m == pytest.approx(route.length_m, abs=5.0)


# ------------------------------------------------------------------ rebuilding routes whose waypoints lie on lanes
def _xml(path: Path, routes: dict[str, np.ndarray], offset: tuple[float, float]) -> Path:
    """Write ``routes`` (SUMO-frame waypoints ``[W, 3]``) as a leaderboard route file in CARLA coordinates."""
    parts = []
    for route_id, points in routes.items():
        carla = sumo_to_carla(points, offset)
        waypoints = "".join(f'<waypoint x="{x:.4f}" y="{y:.4f}" z="{z:.4f}"/>' for x, y, z in carla)
        parts.append(f'<route id="{route_id}" town="t">{waypoints}</route>')
    path.write_text(f"<routes>{''.join(parts)}</routes>")
    return path


@pytest.fixture(scope="module")
def grid_town(tmp_path_factory):
    """A 3 × 3 grid of 100 m blocks, two lanes each way, no U-turns (SUMO's netgenerate)."""
    import subprocess

    from lfp_lightning.simtown.towns import sumo_binary

    net = tmp_path_factory.mktemp("grid") / "grid.net.xml"
    cmd = [str(sumo_binary("netgenerate")), "--grid", "--grid.number", "3", "--grid.length", "100"]
    cmd += ["--default.lanenumber", "2", "--no-turnarounds", "--no-warnings", "--output-file", str(net)]
    subprocess.run(cmd, check=True, capture_output=True)
    return load_network_town(net)


def _mid(town, lane_id: str) -> np.ndarray:
    lane = town.lanes[lane_id]
    return lane.position_at(lane.sumo_length / 2)


def test_waypoints_on_connected_lanes_rebuild_on_a_synthetic_network(grid_town, tmp_path):
    """Waypoints on the lanes of a chain of connected edges (one in a junction) rebuild along exactly that chain."""
    from lfp_lightning.closed_loop.routes import net_offset

    net = grid_town.net
    edges = [e for e in net.getEdges(withInternal=False) if e.allows("passenger")]
    pairs = [(a, b) for a in edges for b in edges if a is not b]
    a, b = max(pairs, key=lambda p: len(net.getShortestPath(p[0], p[1], vClass="passenger")[0] or []))
    path = [e.getID() for e in net.getShortestPath(a, b, vClass="passenger")[0]]
    assert len(path) >= 4
    waypoints = [_mid(grid_town, f"{edge}_0") for edge in path]
    conns = net.getEdge(path[1]).getOutgoing()[net.getEdge(path[2])]  # plus one inside the junction between them
    conn = min(conns, key=lambda c: c.getFromLane().getIndex())
    waypoints.insert(2, _mid(grid_town, conn.getViaLaneID()))
    points = np.array(waypoints)
    file = _xml(tmp_path / "chain.xml", {"chain": points}, net_offset(grid_town))
    (route,) = load_route_xml(file, grid_town)
    _check_route(grid_town, route)
    assert list(route.edges) == path
    assert conn.getViaLaneID() in route.lane_ids()
    misses, arcs = project_to_polyline(points[:, :2], route.points[:, :2])
    # through the junction waypoint's own lane; elsewhere on each waypoint's lane or its neighbour (lanes of one
    # edge are one road to the route planner: before a left turn, taken from the inner lane, the route keeps to it)
    assert misses[2] < 0.1 and misses.max() < 3.2 + 0.1 and np.all(np.diff(arcs) > 0)
    assert arcs[0] < 1.0 and route.length_m - arcs[-1] < 1.0  # trimmed to the first and the last waypoint


def test_a_destination_on_the_opposite_lane_rebuilds_as_a_loop(grid_town, tmp_path):
    """As CARLA's route planner does, a waypoint on the other direction's lane is reached the long way round
    (no U-turns here): the drive is far longer than the 10 m between the waypoints, and the route still rebuilds."""
    from lfp_lightning.closed_loop.routes import net_offset

    net = grid_town.net
    edge = next(e for e in net.getEdges(withInternal=False) if e.getID() == "A1B1")
    back = net.getEdge("B1A1")
    points = np.array([_mid(grid_town, f"{edge.getID()}_0"), _mid(grid_town, f"{back.getID()}_0")])
    file = _xml(tmp_path / "loop.xml", {"loop": points}, net_offset(grid_town))
    (route,) = load_route_xml(file, grid_town)
    _check_route(grid_town, route)
    assert route.edges[0] == edge.getID() and route.edges[-1] == back.getID()
    assert np.linalg.norm(points[1, :2] - points[0, :2]) < 12.0 and route.length_m > 250.0
    misses, _ = project_to_polyline(points[:, :2], route.points[:, :2])
    assert misses.max() < 3.2 + 0.1  # on the waypoint's lane or its neighbour of the same edge


needs_town05 = pytest.mark.skipif(
    not (TOWN05_NET.is_file() and TOWN05_SHORT.is_file()),
    reason=f"CARLA Town05 network/routes not present in {CARLA_DIR} (public data, not shipped with the package)",
)


@needs_town05
def test_town05_short_rebuilds_28_of_32_routes_and_says_why_not_the_rest():
    """Through ``lfp evaluate``'s loader (lights guessed): the 4 routes left out have a waypoint where the SUMO
    export has no road (README of ../shared/carla: routes 0, 4, 19, 29); every other route rebuilds, near its
    waypoints (most sit on sidewalks or in junction centres, 4–14 m from a driving lane) and short."""
    from lfp_lightning.closed_loop.runner.evaluation import RouteSource

    town, routes, skipped = RouteSource(f"xml:{TOWN05_SHORT}", str(TOWN05_NET)).load()
    assert len(routes) >= 28 and len(routes) + len(skipped) == 32
    assert sorted(skipped, key=int) == ["0", "4", "19", "29"]
    for reason in skipped.values():
        assert "\n" not in reason and "the network leaves this part of the town out" in reason
    waypoints = xml_waypoints(TOWN05_SHORT, town)
    for route in routes:
        _check_route(town, route)
        misses, _ = project_to_polyline(waypoints[route.route_id.removeprefix("xml_")][:, :2], route.points[:, :2])
        assert misses.max() < 30.0
        assert 60.0 < route.length_m < 500.0


@needs_town05
def test_routes_drawn_on_town05_lanes_all_rebuild(tmp_path):
    """A held-out set: 12 routes of about 1 km generated on the network, a waypoint every 100 m (and the end),
    each moved up to 1.5 m sideways: every route rebuilds, along the waypoints' lanes or their neighbours."""
    from lfp_lightning.closed_loop.routes import net_offset

    town = load_network_town(TOWN05_NET)
    rng = np.random.default_rng(0)
    drawn = {}
    for route in generate_suite(town, "long", count=12, seed=13):
        points = route.points[np.unique(np.r_[np.arange(0, len(route.points), 100), len(route.points) - 1])].copy()
        heading = np.gradient(route.points[:, :2], axis=0)[np.unique(np.r_[np.arange(0, len(route.points), 100), -1])]
        normal = np.stack([-heading[:, 1], heading[:, 0]], axis=1) / np.linalg.norm(heading, axis=1, keepdims=True)
        points[:, :2] += normal * rng.uniform(-1.5, 1.5, (len(points), 1))
        drawn[route.route_id] = points
    file = _xml(tmp_path / "drawn.xml", drawn, net_offset(town))
    routes = load_route_xml(file, town)
    assert len(routes) == 12
    misses = []
    for route, points in zip(routes, drawn.values(), strict=True):
        _check_route(town, route)
        misses.append(project_to_polyline(points[:, :2], route.points[:, :2])[0])
        assert misses[-1].max() < 1.5 + 3.5 + 0.1, route.route_id  # Town05's lanes are 3.5 m wide
    assert (np.concatenate(misses) < 1.6).mean() > 0.9


TOWN02_XODR = CARLA_DIR / "opendrive" / "Town02.xodr"


@pytest.mark.skipif(
    not TOWN02_XODR.is_file(), reason=f"CARLA's OpenDRIVE maps not present in {CARLA_DIR / 'opendrive'} (public data)"
)
def test_xml_routes_on_an_opendrive_network(tmp_path, monkeypatch):
    """``lfp evaluate --net Town02.xodr``: the map is converted as ``lfp generate --towns`` does, and a route file
    in CARLA coordinates rebuilds on it (here: two short routes drawn on its lanes)."""
    from lfp_lightning.closed_loop.routes import net_offset
    from lfp_lightning.closed_loop.runner.evaluation import RouteSource
    from lfp_lightning.simtown.towns import load_opendrive_town

    monkeypatch.setenv("LFP_CACHE_DIR", str(tmp_path / "cache"))
    town = load_opendrive_town(TOWN02_XODR)
    drawn = {r.route_id: r.points[:: max(1, len(r.points) // 4)] for r in generate_suite(town, "short", count=2)}
    file = _xml(tmp_path / "town02.xml", drawn, net_offset(town))
    loaded, routes, skipped = RouteSource(f"xml:{file}", str(TOWN02_XODR)).load()
    assert loaded.name == "Town02" and loaded.net.getTrafficLights() and not skipped
    assert [r.route_id for r in routes] == [f"xml_{rid}" for rid in drawn]
    for route, points in zip(routes, drawn.values(), strict=True):
        _check_route(loaded, route)
        assert project_to_polyline(points[:, :2], route.points[:, :2])[0].max() < 3.6
