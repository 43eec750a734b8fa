"""``lfp generate``: determinism, resuming, splits and argument errors."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from lfp_lightning.data.format import read_dataset_info, read_frame
from lfp_lightning.simtown.cli import generate_main
from lfp_lightning.simtown.generate import RouteJob, dataset_splits, plan_routes
from paths import CARLA_DIR

OPENDRIVE = CARLA_DIR / "opendrive"  # CARLA's maps, read in place
TOWN02_XODR = OPENDRIVE / "Town02.xodr"

TINY = ["--towns", "town_grid", "--weathers", "ClearNoon", "WetCloudySunset", "--frames-per-route", "2"]
TINY += ["--width", "64", "--height", "32", "--seed", "7", "--no-progress"]


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("gen") / "a"
    assert generate_main(["--out", str(out), "--routes", "2", *TINY]) == 0
    return out


def test_generated_dataset_reads_back_in_format_v1(tiny_dataset: Path) -> None:
    info = read_dataset_info(tiny_dataset)
    assert [r["name"] for r in info.routes] == ["route_0000", "route_0001"]
    assert info.splits == {"train": ["route_0000"], "val": ["route_0001"], "test": []}  # a small set still validates
    z = []
    for route in info.routes:
        assert route["town"] == "town_grid" and route["num_frames"] == 2
        for index in range(2):
            frame = read_frame(info, route["name"], index)
            assert frame.images["front"].shape == (32, 64, 3) and frame.images["front"].std() > 5
            assert frame.lidar.shape[0] > 1000 and frame.valid.any()
            z.append(frame.points[frame.valid][..., 2].ravel())
    assert np.ptp(np.concatenate(z)) > 1.0  # terrain really varies: lane z spans over 1 m


def test_same_seed_same_bytes_and_resume_redoes_half_written_routes(tiny_dataset: Path, tmp_path: Path) -> None:
    out = tmp_path / "b"
    assert generate_main(["--out", str(out), "--routes", "2", *TINY]) == 0
    assert _files(out) == _files(tiny_dataset)
    # interrupt: route_0001 half-written, route_0000 finished (must be kept, not regenerated)
    shutil.move(out / "route_0001", out / "route_0001.partial")
    (out / "route_0001.partial" / "meta.json").unlink()
    kept = (out / "route_0000" / "meta.json").stat().st_mtime_ns
    assert generate_main(["--out", str(out), "--routes", "2", *TINY]) == 0
    assert (out / "route_0000" / "meta.json").stat().st_mtime_ns == kept
    assert not (out / "route_0001.partial").exists()
    assert _files(out) == _files(tiny_dataset)


def test_resume_with_other_arguments_is_refused(tiny_dataset: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "c"
    shutil.copytree(tiny_dataset, out)
    assert generate_main(["--out", str(out), "--routes", "2", *TINY[:-3], "--seed", "8", "--no-progress"]) == 2
    assert "existing route was generated with" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--towns", "atlantis"], "unknown town 'atlantis'"),
        (["--towns", "town_grid", "--frames-per-route", "0"], "--frames-per-route: must be a positive number, got 0"),
        (["--towns", "town_grid", "--routes", "0"], "--routes: must be a positive number"),
        (["--towns", "town_grid", "--weathers", "Monsoon"], "unknown weather 'Monsoon'"),
        (["--towns", "missing/Town99.net.xml"], "does not exist"),
        (["--towns", "town_grid", "--workers", "2", "--n-points", "2"], "--n-lanes/--n-points"),
        (["--towns", "town_grid", "--n-lanes", "0"], "--n-lanes/--n-points"),
    ],
)
def test_bad_arguments_give_a_clear_error(tmp_path: Path, capsys, args: list[str], message: str) -> None:
    assert generate_main(["--out", str(tmp_path / "d"), *args]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "d").exists()


def test_unwritable_output_folder_is_a_clear_error(tmp_path: Path, capsys) -> None:
    blocker = tmp_path / "file.txt"
    blocker.write_text("not a folder")
    assert generate_main(["--out", str(blocker / "dataset"), "--towns", "town_grid"]) == 2
    assert "is a file, not a folder" in capsys.readouterr().err


def test_missing_out_is_an_argparse_error(capsys) -> None:
    assert generate_main(["--towns", "town_grid"]) == 2
    assert "--out" in capsys.readouterr().err


def test_route_plan_is_stable_and_split_keeps_the_eval_town_for_test() -> None:
    towns = ["town_grid", "town_spider", "town_eval"]
    jobs = plan_routes(towns, ["ClearNoon", "HardRainNoon"], routes=30, frames=5, seed=3)
    assert plan_routes(towns, ["ClearNoon", "HardRainNoon"], routes=12, frames=5, seed=3) == jobs[:12]
    assert plan_routes(towns, ["ClearNoon", "HardRainNoon"], routes=30, frames=5, seed=4) != jobs
    assert len({j.seed for j in jobs}) == 30 and {j.weather for j in jobs} == {"ClearNoon", "HardRainNoon"}
    splits = dataset_splits(jobs)
    assert set(splits["test"]) == {j.name for j in jobs if j.town == "town_eval"}
    assert not set(splits["train"]) & set(splits["test"]) and not set(splits["val"]) & set(splits["train"])
    assert len(splits["val"]) == 2 and len(splits["train"]) + len(splits["val"]) + len(splits["test"]) == 30
    net = RouteJob("route_0000", "/data/nets/Town05.net.xml", "ClearNoon", 1, 5)
    assert dataset_splits([net], test_towns=["Town05"])["test"] == ["route_0000"]


@pytest.mark.skipif(
    not TOWN02_XODR.is_file(),
    reason=f"CARLA's OpenDRIVE maps not present in {OPENDRIVE} (public data, read in place, not shipped)",
)
def test_generate_from_an_opendrive_map(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """``--towns Town02.xodr``: converted once with netconvert into the cache (atomically, keyed by content),
    the map's own traffic lights kept, sidewalks and crossings added, and a world generated around it."""
    from lfp_lightning.simtown.towns import convert_opendrive, load_opendrive_town

    cache = tmp_path / "cache"
    monkeypatch.setenv("LFP_CACHE_DIR", str(cache))
    out = tmp_path / "ds"
    args = ["--out", str(out), "--towns", str(TOWN02_XODR), "--test-towns", "Town02", "--routes", "1"]
    args += ["--frames-per-route", "2", "--width", "32", "--height", "16", "--weathers", "ClearNoon", "--no-progress"]
    assert generate_main(args) == 0
    info = read_dataset_info(out)
    assert [(r["town"], r["num_frames"]) for r in info.routes] == [("Town02", 2)]
    assert info.splits["test"] == ["route_0000"]  # --test-towns names the map by its label
    for index in range(2):
        frame = read_frame(info, "route_0000", index)
        assert frame.images["front"].shape == (16, 32, 3) and frame.images["front"].std() > 5
        assert frame.lidar.shape[0] > 1000 and frame.valid.any()
    (network,) = (cache / "networks").iterdir()  # one converted network, no temp file left behind
    assert network.name.startswith("Town02-") and network.name.endswith(".net.xml")
    built = network.stat().st_mtime_ns
    assert convert_opendrive(TOWN02_XODR) == network and network.stat().st_mtime_ns == built  # a cache hit
    town = load_opendrive_town(TOWN02_XODR, work_dir=tmp_path / "work")
    assert town.name == "Town02" and town.net_file == network
    assert len(town.net.getTrafficLights()) >= 10  # the OpenDRIVE signals' programs (14), none guessed
    kinds = {lane.kind for lane in town.lanes.values()}
    assert {"vehicle", "sidewalk", "crossing"} <= kinds


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ('<OpenDRIVE><header revMajor="1" revMinor="4"/><road id="1"', "invalid XML"),
        ("<routes/>", "its root element is <routes>, not <OpenDRIVE>"),
        ('<OpenDRIVE><header revMajor="1" revMinor="4"/></OpenDRIVE>', "has no <road>"),
        ('<OpenDRIVE><header revMajor="1"/><road id="1" length="x"/></OpenDRIVE>', "netconvert could not convert"),
    ],
)
def test_a_corrupt_opendrive_file_is_a_one_line_error_naming_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys, content: str, message: str
) -> None:
    cache = tmp_path / "cache"
    monkeypatch.setenv("LFP_CACHE_DIR", str(cache))
    broken = tmp_path / "Broken.xodr"
    broken.write_text(content)
    assert generate_main(["--out", str(tmp_path / "d"), "--towns", str(broken), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(broken) in err and message in err, err
    assert not (tmp_path / "d").exists()
    assert not any(p.is_file() for p in cache.rglob("*"))  # no partial network in the cache
    assert generate_main(["--out", str(tmp_path / "d"), "--towns", str(tmp_path / "Missing.xodr")]) == 2
    assert "Missing.xodr does not exist" in capsys.readouterr().err


def test_routes_run_grouped_by_town_and_workers_do_not_import_torch() -> None:
    """``by_town`` keeps each town's routes together in route order (a worker then builds each town's world
    about once); the modules a generation worker imports leave torch out (seconds of start-up a process)."""
    import subprocess
    import sys

    from lfp_lightning.simtown.generate import by_town, plan_routes

    jobs = plan_routes(["town_a", "town_b", "town_c"], ["ClearNoon"], 7, 2, seed=0)
    assert [job.name for job in by_town(jobs)] == [f"route_{i:04d}" for i in (0, 3, 6, 1, 4, 2, 5)]
    assert sorted(by_town(jobs), key=lambda job: job.name) == jobs
    code = (
        "import sys, lfp_lightning.simtown.generate, lfp_lightning.simtown.camera, lfp_lightning.simtown.lidar;"
        "print('torch' in sys.modules)"
    )
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout == "False\n"


def test_two_workers_write_the_bytes_of_one(tmp_path) -> None:
    """Routes run grouped by town in two spawned workers; every file equals a one-worker run's, byte for byte."""
    from lfp_lightning.simtown.generate import GenerateConfig, generate_dataset

    def run(workers: int) -> dict[str, bytes]:
        out = tmp_path / f"w{workers}"
        config = GenerateConfig(out=out, towns=("town_grid", "town_spider_priority"), routes=3, frames_per_route=2,
                                workers=workers, width=32, height=16, n_lanes=2, n_points=4, progress=False,
                                test_towns=("town_grid",))  # fmt: skip
        generate_dataset(config)
        return {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}

    one, two = run(1), run(2)
    assert sorted(one) == sorted(two) and len(one) > 20
    assert [name for name in one if one[name] != two[name]] == []


def test_signal_camera_frames_and_stop_line_distances(tmp_path: Path) -> None:
    import json

    from lfp_lightning.data.rig import SIGNAL_CAMERA_NAME, signal_camera

    out = tmp_path / "signal"
    assert generate_main(["--out", str(out), "--routes", "1", "--signal-camera", *TINY]) == 0
    info = read_dataset_info(out)
    assert info.rig.signal is not None and info.rig.signal.to_json() == signal_camera().to_json()
    frame = read_frame(info, "route_0000", 1)
    assert frame.images[SIGNAL_CAMERA_NAME].shape == (128, 128, 3) and frame.images[SIGNAL_CAMERA_NAME].std() > 5
    meta = json.loads((out / "route_0000" / "meta.json").read_text())
    distances = meta["signal_distances_m"]
    assert len(distances) == 2
    for distance, index in zip(distances, range(2), strict=True):
        signal = read_frame(info, "route_0000", index).signal
        assert (distance is None) == (signal == 0)  # a distance exactly where a light is named


def test_generate_config_from_the_command_lines() -> None:
    """``GenerateConfig.from_args`` maps every ``lfp generate`` option to its field (renamed ones included), and
    ``lfp quickstart``'s options with the fields it fixes itself; what no option gives keeps its default."""
    from lfp_lightning.cli.quickstart import _parser as quickstart_parser
    from lfp_lightning.simtown.cli import generate_parser
    from lfp_lightning.simtown.generate import GenerateConfig

    argv = ["--out", "d", "--towns", "town_grid", "--weathers", "ClearNoon", "--routes", "3", "--frames-per-route",
            "2", "--seed", "5", "--workers", "2", "--width", "64", "--height", "32", "--n-lanes", "4", "--n-points",
            "8", "--test-towns", "town_grid", "--signal-camera", "--station-spacing", "3", "--perturb", "0.5",
            "--perturb-lateral", "0.7", "--perturb-yaw", "5", "--no-progress"]  # fmt: skip
    config = GenerateConfig.from_args(generate_parser().parse_args(argv))
    assert config == GenerateConfig(
        out=Path("d"), towns=("town_grid",), weathers=("ClearNoon",), routes=3, frames_per_route=2, seed=5,
        workers=2, width=64, height=32, n_lanes=4, n_points=8, test_towns=("town_grid",), progress=False,
        station_spacing_m=3.0, perturb_probability=0.5, perturb_lateral_m=0.7, perturb_yaw_deg=5.0,
        signal_camera=True,
    )  # fmt: skip
    plain = GenerateConfig.from_args(generate_parser().parse_args(["--out", "d", "--equal-arc-stations"]))
    assert plain.station_spacing_m is None and plain.test_towns == GenerateConfig(out=Path("d")).test_towns
    quick = GenerateConfig.from_args(quickstart_parser().parse_args(["--routes", "4"]), out=Path("q"), towns=("a",))
    assert (quick.out, quick.towns, quick.routes, quick.width, quick.height, quick.n_lanes) == (
        Path("q"), ("a",), 4, 128, 64, 8
    )  # fmt: skip
    assert quick.n_points == GenerateConfig(out=Path("q")).n_points and quick.progress
