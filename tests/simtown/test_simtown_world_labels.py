"""SimTown labels checked against references computed another way.

One small town (``town_grid``), one SUMO simulation of ~30 s sampled at
2 Hz; every check re-derives its expectation from SUMO / sumolib / the
terrain directly, not from the label code.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
import pytest
from matplotlib.path import Path as PolygonPath
from scipy.sparse.csgraph import connected_components

from lfp_lightning.core.structures import Agent, Signal
from lfp_lightning.simtown.labels import FrameLabels, LabelConfig, LabelMaker, target_distance
from lfp_lightning.simtown.scene import ActorBox, SceneSnapshot
from lfp_lightning.simtown.towns import Town, load_town
from lfp_lightning.simtown.traffic import EgoState, TrafficConfig, TrafficSimulation, signal_from_state
from lfp_lightning.simtown.world_mesh import traffic_light_mounts

N_FRAMES = 60


@dataclass
class Frame:
    ego: EgoState
    snapshot: SceneSnapshot
    labels: FrameLabels
    reference_signal: Signal  # from sumolib's connection + SUMO's TLS state string, not getNextTLS
    reference_distance: float


def _reference_signal(town: Town, sim: TrafficSimulation, ego: EgoState, max_range: float) -> tuple[Signal, float]:
    """Signal of the ego's link at the end of its current lane, from sumolib connections and the TLS state."""
    lane = town.net.getLane(ego.lane_id)
    if lane.getEdge().getFunction() == "internal":
        return Signal.NONE, math.inf  # already past the stop line; the next light is further than a lane away
    route = list(ego.route)
    if ego.route_index + 1 >= len(route):
        return Signal.NONE, math.inf
    nxt = route[ego.route_index + 1]
    links = [c for c in lane.getOutgoing() if c.getTo().getID() == nxt and c.getTLSID()]
    distance = lane.getLength() - ego.lane_pos
    if not links or distance > max_range:
        return Signal.NONE, distance
    state = sim.raw().trafficlight.getRedYellowGreenState(links[0].getTLSID())
    return signal_from_state(state[links[0].getTLLinkIndex()]), distance


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Town, LabelMaker, list[Frame]]:
    town = load_town("town_grid", tmp_path_factory.mktemp("nets"))
    maker = LabelMaker(town, LabelConfig())
    mounts = traffic_light_mounts(town)
    config = TrafficConfig(warmup_s=30.0, vehicles_per_lane_km=14.0, pedestrians_per_km=12.0)
    frames: list[Frame] = []
    with TrafficSimulation(town, 11, tmp_path_factory.mktemp("sumo"), config, duration_s=90.0) as sim:
        sim.advance(config.warmup_s)
        sim.add_ego()
        sim.advance(0.5)
        for _ in range(N_FRAMES):
            ego = sim.ego_state()
            snapshot = sim.snapshot(ego, mounts)
            signal, _, _, _ = sim.signal_ahead()
            labels = maker.make(ego, snapshot.ego_to_world, snapshot.actors, ego.speed, signal)
            ref, dist = _reference_signal(town, sim, ego, config.signal_range_m)
            frames.append(Frame(ego, snapshot, labels, ref, dist))
            sim.advance(0.5)
    return town, maker, frames


def _to_world(snapshot: SceneSnapshot, points: np.ndarray) -> np.ndarray:
    return points @ snapshot.ego_to_world[:3, :3].T + snapshot.ego_to_world[:3, 3]


def test_shapes_and_dtypes_match_format(run) -> None:
    _, maker, frames = run
    p = maker.points_per_edge
    for f in frames:
        lab = f.labels
        assert lab.points.shape == (12, 2, p, 3) and lab.points.dtype == np.float32
        assert lab.occ.shape == lab.plan.shape == lab.occ_agent.shape == (12, 2, p)
        assert np.array_equal(lab.occ, lab.occ_agent > 0)
        assert not lab.points[~lab.valid].any() and not lab.plan[~lab.valid].any()
        assert lab.valid.sum() == len(lab.lane_ids) > 0


def test_terrain_really_varies_along_the_route(run) -> None:
    _, _, frames = run
    z = np.concatenate([f.labels.points[f.labels.valid][..., 2].ravel() for f in frames])
    assert z.max() - z.min() > 1.0
    world_z = np.array([f.snapshot.ego_to_world[2, 3] for f in frames])
    assert np.ptp(world_z) > 0.3  # the ego itself climbs or descends


def test_lane_points_lie_on_the_terrain_and_in_range(run) -> None:
    town, maker, frames = run
    bev = maker.config.bev
    for f in frames:
        pts = f.labels.points[f.labels.valid].reshape(-1, 3).astype(np.float64)
        world = _to_world(f.snapshot, pts)
        assert np.allclose(world[:, 2], town.terrain.height(world[:, 0], world[:, 1]), atol=0.02)
        centre = (f.labels.points[f.labels.valid][:, 0] + f.labels.points[f.labels.valid][:, 1]) / 2
        assert (centre[..., 0] >= bev.x[0] - 0.5).all() and (centre[..., 0] <= bev.x[1] + 0.5).all()
        assert (np.abs(centre[..., 1]) <= bev.y[1] + 0.5).all()


def test_edges_are_one_lane_width_apart_and_ordered_outwards(run) -> None:
    town, _, frames = run
    for f in frames:
        lab = f.labels
        for slot, lane_id in enumerate(lab.lane_ids):
            left, right = lab.points[slot, 0], lab.points[slot, 1]
            width = np.linalg.norm((left - right)[:, :2], axis=1)
            assert np.allclose(width, town.lanes[lane_id].width, atol=0.05)
            mid = (left + right) / 2
            assert np.linalg.norm(mid[0, :2]) <= np.linalg.norm(mid[-1, :2]) + 1e-3  # near end first


def test_flags_match_sumo_lane_kinds_and_heading(run) -> None:
    town, _, frames = run
    for f in frames:
        lab = f.labels
        for slot, lane_id in enumerate(lab.lane_ids):
            assert lab.intersection[slot] == lane_id.startswith(":")
        own = f.ego.lane_id
        if own in lab.lane_ids:
            assert lab.direction[lab.lane_ids.index(own)]
        # a lane of the opposite carriageway (the edge with swapped end nodes) never runs with the ego
        edge = town.net.getEdge(town.lanes[own].edge_id) if not own.startswith(":") else None
        if edge is not None:
            opposite = [e for e in edge.getToNode().getOutgoing() if e.getToNode() is edge.getFromNode()]
            for e in opposite:
                for lane in e.getLanes():
                    if lane.getID() in lab.lane_ids:
                        assert not lab.direction[lab.lane_ids.index(lane.getID())]


def _cell_polygon(left: np.ndarray, right: np.ndarray, j: int) -> np.ndarray:
    """Quad of station ``j`` bounded half-way to its neighbours on both edges (ego-frame xy)."""

    def half(edge: np.ndarray, k: int) -> np.ndarray:
        if 0 <= k < len(edge):
            return (edge[j] + edge[k]) / 2
        return edge[j] + (edge[j] - edge[2 * j - k]) / 2  # past an end: mirror the inner half-cell

    return np.array([half(left, j - 1), half(left, j + 1), half(right, j + 1), half(right, j - 1)])[:, :2]


def _footprint_local(actor: ActorBox, snapshot: SceneSnapshot) -> np.ndarray:
    corners = np.column_stack([actor.footprint(), np.zeros(4)])
    return ((corners - snapshot.ego_to_world[:3, 3]) @ snapshot.ego_to_world[:3, :3])[:, :2]


def _clip(subject: np.ndarray, clip: np.ndarray) -> np.ndarray:
    """Sutherland-Hodgman intersection of two convex polygons ``[K, 2]`` (counter-clockwise ``clip``)."""
    out = subject
    for a, b in zip(clip, np.roll(clip, -1, axis=0), strict=True):
        if len(out) == 0:
            break
        edge = b - a
        side = edge[0] * (out[:, 1] - a[1]) - edge[1] * (out[:, 0] - a[0])  # > 0: left of a->b (inside)
        kept = []
        for k in range(len(out)):
            p, q, sp, sq = out[k], out[(k + 1) % len(out)], side[k], side[(k + 1) % len(out)]
            if sp >= 0:
                kept.append(p)
            if (sp >= 0) != (sq >= 0):
                kept.append(p + (q - p) * sp / (sp - sq))
        out = np.array(kept).reshape(-1, 2)
    return out


def _area(polygon: np.ndarray) -> float:
    if len(polygon) < 3:
        return 0.0
    x, y = polygon[:, 0], polygon[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def _ccw(polygon: np.ndarray) -> np.ndarray:
    x, y = polygon[:, 0], polygon[:, 1]
    signed = float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
    return polygon if signed > 0 else polygon[::-1]


def _convex(polygon: np.ndarray) -> bool:
    edges = np.roll(polygon, -1, axis=0) - polygon
    cross = edges[:, 0] * np.roll(edges, -1, axis=0)[:, 1] - edges[:, 1] * np.roll(edges, -1, axis=0)[:, 0]
    return bool((cross > 1e-9).all() or (cross < -1e-9).all())


def _grown_footprint(actor: ActorBox, snapshot: SceneSnapshot, margin: float) -> np.ndarray:
    grown = ActorBox(
        actor.kind, actor.center, actor.yaw, actor.size + np.array([2 * margin, 2 * margin, 0]), actor.color
    )
    return _footprint_local(grown, snapshot)


def test_occupied_points_coincide_with_agent_footprints(run) -> None:
    _, _, frames = run
    checked_occupied = checked_centres = cells = folded = 0
    for f in frames:
        lab = f.labels
        actors = f.snapshot.actors
        exact = [_footprint_local(a, f.snapshot) for a in actors]
        grown = [_grown_footprint(a, f.snapshot, 0.25) for a in actors]
        shrunk = [_grown_footprint(a, f.snapshot, -0.1 if a.kind == Agent.PEDESTRIAN else -0.25) for a in actors]
        centres = np.array([fp.mean(0) for fp in exact])
        for slot in np.flatnonzero(lab.valid):
            left, right = lab.points[slot, 0], lab.points[slot, 1]
            for j in range(left.shape[0]):
                cell = _ccw(_cell_polygon(left, right, j).astype(np.float64))
                cells += 1
                if not _convex(cell):  # the inner edge of a very tight turn folds over: no well-defined quad
                    folded += 1
                    continue
                close = np.flatnonzero(np.linalg.norm(centres - cell.mean(0), axis=1) < 8.0)
                cell_path = PolygonPath(cell)
                inside = [actors[k].kind for k in close if cell_path.contains_point(centres[k])]
                if inside:  # an agent's centre lies in the cell: occupied, by the highest-ranked kind
                    checked_centres += 1
                    assert lab.occ[slot, :, j].all()
                    assert lab.occ_agent[slot, 0, j] >= max(inside)  # a pedestrian outranks a vehicle
                if lab.occ[slot, 0, j]:  # occupied: a footprint (grown by 0.25 m for curved cells) overlaps the cell
                    checked_occupied += 1
                    kind = lab.occ_agent[slot, 0, j]
                    overlaps = [actors[k].kind for k in close if _area(_clip(grown[k], cell)) > 0.0]
                    assert kind in overlaps, (
                        f"station {j} of {lab.lane_ids[slot]}: occupied by kind {kind}, found {overlaps}"
                    )
                else:  # free: no footprint shrunk by 0.25 m (pedestrians: 0.1 m) reaches into the cell
                    assert all(_area(_clip(shrunk[k], cell)) == 0.0 for k in close)
    assert checked_occupied > 10 and checked_centres > 5
    assert folded < 0.05 * cells


def _plan_stations(lab: FrameLabels) -> np.ndarray:
    mids = (lab.points[:, 0] + lab.points[:, 1]) / 2  # [N_d, P, 3]
    return mids[lab.plan[:, 0]][:, :2]


def test_plan_chains_from_the_ego_towards_the_target(run) -> None:
    town, maker, frames = run
    lane_width = max(lane.width for lane in town.vehicle_lanes())
    for f in frames:
        lab = f.labels
        stations = _plan_stations(lab)
        assert len(stations) >= 2
        spacing = max(
            np.linalg.norm(np.diff(lab.points[s, 0], axis=0), axis=1).max() for s in np.flatnonzero(lab.valid)
        )
        # Stations cover (N_p/2 - 1) * 4 m of a lane from its point nearest the ego (NearestPointStations), so where
        # the ego's lane runs on past that reach, the next planned lane starts up to one BEV-box length later: the
        # plan's pieces chain within that gap (60 m of box ahead minus the reach), not within one station spacing.
        reach = (maker.points_per_edge - 1) * maker.config.stations.spacing_m  # type: ignore[attr-defined]
        join = maker.config.bev.x[1] - reach + lane_width  # the largest gap a straight road can leave
        link = np.linalg.norm(stations[:, None] - stations[None], axis=-1) <= max(spacing + lane_width + 0.1, join)
        n_components, _ = connected_components(link, directed=False)
        assert n_components == 1, "plan points split into separate pieces"
        assert np.linalg.norm(stations, axis=1).min() <= spacing + lane_width  # starts at the ego
        target = lab.target_point
        expected = target_distance(f.ego.odometer, maker.config.waypoint_spacing_m, maker.config.waypoint_min_ahead_m)
        assert maker.config.waypoint_min_ahead_m - 0.01 <= expected <= maker.config.waypoint_spacing_m + 10
        assert np.linalg.norm(target) <= expected + 1.0  # on the path (which starts within ~1 m of the ego)
        assert np.linalg.norm(stations - target, axis=1).min() <= max(spacing + lane_width, join)  # the plan reaches it


def test_target_point_stays_fixed_in_the_world_until_reached(run) -> None:
    _, _, frames = run
    world = [_to_world(f.snapshot, np.array([*f.labels.target_point, 0.0]))[:2] for f in frames]
    jumps = sum(np.linalg.norm(b - a) > 2.0 for a, b in itertools.pairwise(world))
    odo = [f.ego.odometer for f in frames]
    assert jumps <= int((odo[-1] - odo[0]) / 40.0) + 2  # one new waypoint per 40 m driven (+lane changes)


def test_signal_label_matches_the_sumo_light_state(run) -> None:
    _, _, frames = run
    seen = set()
    for f in frames:
        if f.reference_signal != Signal.NONE:
            assert f.labels.signal == int(f.reference_signal)
        seen.add(Signal(f.labels.signal))
        if f.labels.signal == Signal.RED and f.reference_distance < 3.0:
            assert f.ego.speed < 1.0  # the expert has stopped at the red light
    assert seen & {Signal.GREEN, Signal.YELLOW, Signal.RED}


def test_same_seed_same_labels(run, tmp_path) -> None:
    town, maker, frames = run
    mounts = traffic_light_mounts(town)
    config = TrafficConfig(warmup_s=30.0, vehicles_per_lane_km=14.0, pedestrians_per_km=12.0)
    with TrafficSimulation(town, 11, tmp_path, config, duration_s=90.0) as sim:
        sim.advance(config.warmup_s)
        sim.add_ego()
        sim.advance(0.5)
        for f in frames[:4]:
            ego = sim.ego_state()
            snapshot = sim.snapshot(ego, mounts)
            labels = maker.make(ego, snapshot.ego_to_world, snapshot.actors, ego.speed, sim.signal_ahead()[0])
            assert np.array_equal(labels.points, f.labels.points) and np.array_equal(
                labels.occ_agent, f.labels.occ_agent
            )
            sim.advance(0.5)
