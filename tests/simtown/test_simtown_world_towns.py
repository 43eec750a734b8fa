"""SimTown towns, terrain and static world mesh."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from lfp_lightning.simtown.scene import SurfaceClass
from lfp_lightning.simtown.terrain import Terrain
from lfp_lightning.simtown.towns import (
    EVAL_TOWN,
    TOWN_PRESETS,
    TRAIN_TOWNS,
    build_network,
    load_network_town,
    load_town,
    sumo_binary,
)
from lfp_lightning.simtown.world_mesh import build_static_mesh, traffic_light_mounts

CARLA_TOWN05 = Path("/work/shared/carla/Town05.net.xml")  # public CARLA geometry, read in place when present


def test_presets_cover_layouts_lanes_and_junction_types() -> None:
    assert len(TRAIN_TOWNS) >= 8 and EVAL_TOWN in TOWN_PRESETS and EVAL_TOWN not in TRAIN_TOWNS
    layouts = {p.layout[0] for p in TOWN_PRESETS.values()}
    assert layouts == {"--grid", "--spider", "--rand"}
    assert {p.junction_type for p in TOWN_PRESETS.values()} == {"traffic_light", "priority"}
    assert {p.lanes for p in TOWN_PRESETS.values()} == {1, 2, 3}
    assert all(3.0 <= p.lane_width_m <= 4.0 for p in TOWN_PRESETS.values())
    assert len({p.seed for p in TOWN_PRESETS.values()}) == len(TOWN_PRESETS)


def test_netgenerate_is_found_and_deterministic(tmp_path: Path) -> None:
    assert sumo_binary("netgenerate").is_file()
    a = build_network(TOWN_PRESETS["town_grid"], tmp_path / "a")
    b = build_network(TOWN_PRESETS["town_grid"], tmp_path / "b")

    def body(path: Path) -> str:  # the header comment names the output file and the time
        text = path.read_text()
        return text[text.index("-->") :]

    assert body(a) == body(b) and "<tlLogic" in body(a)


def test_town_lanes_are_lifted_onto_the_terrain(tmp_path: Path) -> None:
    town = load_town("town_grid", tmp_path)
    lanes = town.vehicle_lanes()
    assert any(lane.internal for lane in lanes) and any(not lane.internal for lane in lanes)
    assert all(math.isclose(lane.width, 3.5) for lane in lanes if not lane.internal)
    assert {lane.kind for lane in town.lanes.values()} >= {"vehicle", "sidewalk", "crossing"}
    for lane in lanes[:20]:
        z = town.terrain.height(lane.centre[:, 0], lane.centre[:, 1])
        assert np.allclose(lane.centre[:, 2], z)
        assert np.diff(lane.arc).max() <= 1.0 + 1e-9  # densified to 1 m
    assert len(town.net.getTrafficLights()) > 0


def test_unknown_town_is_a_clear_error() -> None:
    with pytest.raises(ValueError, match=r"unknown town 'atlantis'.*town_grid"):
        load_town("atlantis")


def test_terrain_has_hills_of_several_metres_with_gentle_grades() -> None:
    terrain = Terrain.rolling(seed=3, relief_m=5.0)
    xs, ys = np.meshgrid(np.linspace(0, 400, 201), np.linspace(0, 400, 201))
    z = terrain.height(xs, ys)
    assert 3.0 < np.ptp(z) <= 10.0 + 1e-9
    grade_x = np.abs(np.diff(z, axis=1)) / 2.0  # 2 m grid
    assert grade_x.max() <= terrain.max_slope() + 1e-9 and terrain.max_slope() < 0.25
    assert np.ptp(z[100, 100:151]) > 0.3  # a 100 m stretch climbs or falls noticeably
    assert np.array_equal(Terrain.rolling(seed=3, relief_m=5.0).height(xs, ys), z)
    assert not Terrain.flat(1.5).height(xs, ys).std() and Terrain.flat(1.5).height(0, 0) == 1.5


def test_static_mesh_has_every_surface_class_and_is_deterministic(tmp_path: Path) -> None:
    town = load_town("town_grid", tmp_path)
    mesh = build_static_mesh(town, seed=1)
    present = set(np.unique(mesh.face_class).tolist())
    expected = {SurfaceClass.TERRAIN, SurfaceClass.ROAD, SurfaceClass.MARKING, SurfaceClass.SIDEWALK}
    expected |= {SurfaceClass.BUILDING, SurfaceClass.TREE, SurfaceClass.POLE}
    assert {int(c) for c in expected} <= present
    again = build_static_mesh(town, seed=1)
    assert np.array_equal(mesh.vertices, again.vertices) and np.array_equal(mesh.face_colors, again.face_colors)
    # road surface follows the lane centre z; terrain lies just below it
    road = mesh.face_class == SurfaceClass.ROAD
    v = mesh.vertices[mesh.faces[road].ravel()].astype(np.float64)
    assert np.abs(v[:, 2] - town.terrain.height(v[:, 0], v[:, 1])).max() < 0.05


def test_buildings_and_trees_keep_clear_of_the_roads(tmp_path: Path) -> None:
    from scipy.spatial import cKDTree

    town = load_town("town_grid", tmp_path)
    mesh = build_static_mesh(town)
    lanes = [lane for lane in town.lanes.values() if lane.kind == "vehicle"]
    tree = cKDTree(np.concatenate([lane.centre[:, :2] for lane in lanes]))
    for cls in (SurfaceClass.BUILDING, SurfaceClass.TREE):
        v = mesh.vertices[mesh.faces[mesh.face_class == cls].ravel()][:, :2]
        distance, _ = tree.query(v)
        assert distance.min() > 1.75 + 0.5  # half a lane plus a margin


def test_light_poles_stand_clear_of_every_vehicle_lane(tmp_path: Path) -> None:
    from scipy.spatial import cKDTree

    town = load_town("town_grid", tmp_path)
    mesh = build_static_mesh(town)
    lanes = town.vehicle_lanes()
    tree = cKDTree(np.concatenate([lane.centre[:, :2] for lane in lanes]))
    half = np.concatenate([np.full(len(lane.centre), lane.width / 2) for lane in lanes])
    pole = mesh.vertices[mesh.faces[mesh.face_class == SurfaceClass.POLE].ravel()]
    upright = pole[pole[:, 2] < float(np.percentile(pole[:, 2], 10))][:, :2]  # pole feet, not the arms
    assert len(upright) and traffic_light_mounts(town)
    distance, index = tree.query(upright)
    assert (distance > half[index] + 0.4).all()  # 0.6 m clearance from the pole's centre, less its 0.11 m half side


@pytest.mark.skipif(not CARLA_TOWN05.is_file(), reason="CARLA Town05 SUMO network not available on this machine")
def test_any_sumo_network_loads_as_a_town(tmp_path: Path) -> None:
    town = load_network_town(CARLA_TOWN05, guess_traffic_lights=True, work_dir=tmp_path)
    assert town.name == "Town05"
    z = np.concatenate([lane.centre[:, 2] for lane in town.vehicle_lanes()])
    assert z.max() - z.min() > 5.0  # Town05's elevated road keeps its own z
    assert len(town.net.getTrafficLights()) > 0  # guessed by netconvert
    assert CARLA_TOWN05.stat().st_size > 0 and not (tmp_path / CARLA_TOWN05.name).exists()  # original untouched


def test_a_network_without_light_programs_gets_guessed_ones(tmp_path: Path) -> None:
    """The path CARLA's networks take (they ship without programs), on a generated grid so that it always runs."""
    import subprocess

    from lfp_lightning.simtown.towns import sumo_binary

    bare = tmp_path / "bare.net.xml"
    cmd = [str(sumo_binary("netgenerate")), "--grid", "--grid.number", "3", "--grid.length", "120"]
    subprocess.run([*cmd, "--default.lanenumber", "2", "-o", str(bare)], check=True, capture_output=True)
    assert not load_network_town(bare).net.getTrafficLights()
    town = load_network_town(bare, guess_traffic_lights=True, work_dir=tmp_path / "new" / "cache")  # made if absent
    assert town.name == "bare" and len(town.net.getTrafficLights()) > 0
    assert not load_network_town(bare).net.getTrafficLights()  # the original is untouched


def test_a_network_with_light_programs_keeps_its_own(tmp_path: Path) -> None:
    """``lfp generate --towns X.net.xml`` guesses lights only where there are none: a CARLA map's signals stay
    as they are (``netconvert --tls.guess`` would add lights at junctions CARLA leaves unsignalised)."""
    import subprocess

    from lfp_lightning.simtown.generate import resolve_town

    nets = {}
    for kind in ("traffic_light", "priority"):
        nets[kind] = tmp_path / f"{kind}.net.xml"
        cmd = [str(sumo_binary("netgenerate")), "--grid", "--grid.number", "3", "--grid.length", "120"]
        cmd += ["--default-junction-type", kind, "-o", str(nets[kind])]
        subprocess.run(cmd, check=True, capture_output=True)
    own = resolve_town(str(nets["traffic_light"]), tmp_path / "cache")
    assert own.net_file == nets["traffic_light"]  # loaded as it is, not rewritten
    assert len(own.net.getTrafficLights()) == len(load_network_town(nets["traffic_light"]).net.getTrafficLights())
    guessed = resolve_town(str(nets["priority"]), tmp_path / "cache")
    assert guessed.net_file.parent == tmp_path / "cache" and guessed.net.getTrafficLights()


def test_batched_ribbons_equal_the_line_by_line_offsets(tmp_path: Path) -> None:
    """``_ribbons`` on ``K`` lines at once gives, bit for bit, each line offset on its own (a loop over the lines
    with the per-line formula: normals by central differences, terrain re-lift of each border)."""
    from lfp_lightning.simtown.world_mesh import _ribbons

    town = load_town("town_grid", tmp_path)
    rng = np.random.default_rng(4)
    lines = np.cumsum(rng.normal(0.0, 1.0, (7, 3, 3)), axis=1) + rng.uniform(-100, 100, (7, 1, 3))
    left, right = _ribbons(town, lines, 0.4, 3.2, 0.02)
    for k, line in enumerate(lines):
        tangent = np.gradient(line[:, :2], axis=0)
        tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-9)
        normal = np.column_stack([-tangent[:, 1], tangent[:, 0], np.zeros(len(line))])
        for lateral, got in ((0.4 + 1.6, left[k]), (0.4 - 1.6, right[k])):
            out = line + lateral * normal
            out[:, 2] = line[:, 2] + (town.lift(out[:, 0], out[:, 1]) - town.lift(line[:, 0], line[:, 1])) + 0.02
            assert out.tobytes() == got.tobytes()
