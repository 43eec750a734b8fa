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
from lfp_lightning.planning.polyline import project_to_polyline
from lfp_lightning.simtown.towns import EVAL_TOWN, load_network_town, load_town

CARLA_DIR = Path(__file__).resolve().parents[2] / "shared" / "carla"
TOWN05_NET = CARLA_DIR / "Town05.net.xml"
TOWN05_LONG = CARLA_DIR / "routes_town05_long.xml"


@pytest.fixture(scope="module")
def eval_town():
    return load_town(EVAL_TOWN)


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
    from lfp_lightning.closed_loop.evaluation import RouteSource
    from lfp_lightning.closed_loop.routes import net_offset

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
    assert "not within 12 m of a lane" in skipped["8"]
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
