"""SimTown's on-disk caches: preset networks and static world meshes are built once a machine, bit for bit."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from lfp_lightning.simtown import lane_store, mesh_store
from lfp_lightning.simtown.opendrive import cache_root, network_cache_dir
from lfp_lightning.simtown.panda_meshes import triangle_records
from lfp_lightning.simtown.towns import TOWN_PRESETS, build_network, lift_lanes, load_town
from lfp_lightning.simtown.world_mesh import build_static_mesh

FIELDS = ("vertices", "faces", "face_colors", "face_class")


@pytest.fixture()
def cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv("LFP_CACHE_DIR", str(tmp_path / "cache"))
    return tmp_path / "cache"


@pytest.fixture(scope="module")
def grid_town(tmp_path_factory: pytest.TempPathFactory) -> Any:
    return load_town("town_grid", tmp_path_factory.mktemp("nets"))


def _same_mesh(a: Any, b: Any) -> bool:
    return all(
        getattr(a, f).dtype == getattr(b, f).dtype and np.array_equal(getattr(a, f), getattr(b, f)) for f in FIELDS
    )


def test_preset_networks_are_built_once_into_the_machine_cache(cache: Path) -> None:
    assert cache_root() == cache and network_cache_dir() == cache / "networks"
    first = build_network(TOWN_PRESETS["town_grid"])
    assert first.parent == cache / "networks" and first.is_file()
    stamp = first.stat().st_mtime_ns
    assert build_network(TOWN_PRESETS["town_grid"]) == first and first.stat().st_mtime_ns == stamp  # reused
    assert load_town("town_grid").net_file == first


def test_cached_mesh_is_bit_identical_and_read_back_without_building(
    grid_town: Any, cache: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    built = build_static_mesh(grid_town, seed=3)
    first = mesh_store.static_mesh(grid_town, seed=3)
    path = mesh_store.mesh_cache_path(grid_town, seed=3)
    assert path.parent == cache / "meshes" and path.is_file() and _same_mesh(first, built)

    def no_build(*args: object) -> None:
        raise AssertionError("the cached mesh was built again")

    monkeypatch.setattr("lfp_lightning.simtown.world_mesh.build_static_mesh", no_build)
    assert _same_mesh(mesh_store.static_mesh(grid_town, seed=3), built)


def test_mesh_key_follows_seed_terrain_and_code(grid_town: Any, cache: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    key = mesh_store.mesh_cache_path(grid_town, seed=0)
    assert mesh_store.mesh_cache_path(grid_town, seed=0) == key
    assert mesh_store.mesh_cache_path(grid_town, seed=1) != key
    flatter = type(grid_town)(grid_town.name, grid_town.net_file, grid_town.net, type(grid_town.terrain).flat())
    flatter.lanes = grid_town.lanes
    assert mesh_store.mesh_cache_path(flatter, seed=0) != key
    monkeypatch.setattr(lane_store, "_source_digest", lambda: "other code")
    assert mesh_store.mesh_cache_path(grid_town, seed=0) != key


def test_corrupt_cache_file_is_rebuilt_and_unwritable_cache_only_warns(
    grid_town: Any, cache: Path, tmp_path: Path
) -> None:
    built = build_static_mesh(grid_town, seed=0)
    path = mesh_store.mesh_cache_path(grid_town, seed=0)
    path.parent.mkdir(parents=True)
    path.write_bytes(b"not a zip file")
    assert _same_mesh(mesh_store.static_mesh(grid_town, seed=0), built)
    assert _same_mesh(mesh_store._read(path), built)  # type: ignore[arg-type]  # replaced by a good file

    blocker = tmp_path / "file_not_folder"
    blocker.write_text("")
    with pytest.warns(UserWarning, match="cannot write"):
        mesh = mesh_store.static_mesh(grid_town, seed=0, cache_dir=blocker / "meshes")
    assert _same_mesh(mesh, built)


def test_vertex_records_of_a_face_run_are_that_runs_own_records() -> None:
    """``CameraRenderer`` slices one record array into tiles: each slice must equal the tile built alone."""
    rng = np.random.default_rng(0)
    corners = rng.normal(size=(50, 3, 3)).astype(np.float32) * 30.0
    colors = rng.integers(0, 256, (50, 3), dtype=np.uint8)
    whole = triangle_records(corners, colors, normals_up=True)
    for first, end in ((0, 1), (3, 17), (17, 50)):
        alone = triangle_records(corners[first:end], colors[first:end], normals_up=True)
        assert whole[3 * first : 3 * end].tobytes() == alone.tobytes()
    assert (whole["n"][:, 2] >= 0).all() and np.allclose(np.linalg.norm(whole["n"], axis=1), 1.0, atol=1e-6)


def _lane_tuple(lane: Any) -> tuple:
    return (
        lane.lane_id, lane.edge_id, lane.index, lane.kind, lane.internal, lane.width, lane.speed, lane.sumo_length,
        lane.centre.dtype, lane.centre.tobytes(), lane.arc.dtype, lane.arc.tobytes(),
    )  # fmt: skip


def test_cached_lanes_are_the_lifted_lanes_in_order_and_read_back_without_lifting(
    grid_town: Any, cache: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    lifted = lift_lanes(grid_town.net, grid_town.terrain)
    assert lifted and any(lane.internal for lane in lifted.values())
    first = mesh_store.lifted_lanes(grid_town.name, grid_town.net_file, grid_town.net, grid_town.terrain)
    path = mesh_store.lanes_cache_path(grid_town.name, grid_town.net_file, grid_town.terrain)
    assert path.parent == cache / "lanes" and path.is_file()

    def no_lift(*args: object) -> None:
        raise AssertionError("the cached lanes were lifted again")

    monkeypatch.setattr(lane_store, "lift_lanes", no_lift)
    town = load_town("town_grid", grid_town.net_file.parent)  # the same network: read back, not lifted
    for lanes in (first, town.lanes):
        assert list(lanes) == list(lifted)  # the network's order: demand and label code iterate it
        assert [_lane_tuple(lane) for lane in lanes.values()] == [_lane_tuple(lane) for lane in lifted.values()]
    flat = mesh_store.lanes_cache_path(grid_town.name, grid_town.net_file, type(grid_town.terrain).flat())
    assert flat != path


def test_corrupt_lanes_file_is_lifted_again(grid_town: Any, cache: Path) -> None:
    path = mesh_store.lanes_cache_path(grid_town.name, grid_town.net_file, grid_town.terrain)
    path.parent.mkdir(parents=True)
    np.savez(path, lane_id=np.array(["a"]))  # readable, but not a lanes file
    lanes = mesh_store.lifted_lanes(grid_town.name, grid_town.net_file, grid_town.net, grid_town.terrain)
    assert [_lane_tuple(lane) for lane in lanes.values()] == [
        _lane_tuple(lane) for lane in lift_lanes(grid_town.net, grid_town.terrain).values()
    ]
    assert lane_store._read_lanes(path) is not None  # replaced by a good file
