"""``lfp bench --only simtown``: whole-command frames per CPU-second and the per-stage split, on a tiny route."""

from __future__ import annotations

import json

import pytest

from lfp_lightning.bench import cli
from lfp_lightning.simtown.stage_clock import STAGES, StageClock


def test_simtown_section_measures_the_command_and_its_stages(tmp_path):
    assert cli.main(["--quick", "--only", "simtown", "--out", str(tmp_path)]) == 0
    run = json.loads((tmp_path / "bench.json").read_text())["runs"]["cpu"]
    section = run["simtown"]
    entry = section["towns"]["town_grid"]
    command, stages = entry["command"], entry["stage_ms_per_frame"]
    assert command["frames"] == 4 and command["cpu_s"] > 0.5  # a child process: imports alone cost that
    assert command["frames_per_cpu_s"] == pytest.approx(command["frames"] / command["cpu_s"])
    cold = entry["cold_command"]  # the first run built the network and the mesh (SciPy imported), the second read them
    # (no fixed margin: the host's speed can move by more than the build costs between two commands)
    assert cold["frames"] == 4 and cold["cpu_s"] > command["cpu_s"] and section["worst_town_cold"] == "town_grid"
    assert set(stages) == {*(s for s in STAGES if s != "world"), "world_per_route"}
    assert stages["cameras"] > 0 and stages["lidar"] > 0 and stages["sumo"] > 0
    assert stages["world_per_route"] > 10  # milliseconds: building a town's renderer and ray-casting scene
    assert [run["frames"] for run in entry["command_runs"]] == [4] and len(section["host_probe_s"]) == 1  # quick: 1
    assert [run["frames"] for run in entry["one_frame_runs"]] == [1]
    split = entry["split"]  # 3 frames' difference is within two commands' noise; the fixed part is most of a second
    assert set(split) == {"per_frame_ms", "frames_per_cpu_s_beyond_fixed", "fixed_cpu_s"} and split["fixed_cpu_s"] > 0.3
    report = (tmp_path / "bench.md").read_text()
    assert "SimTown generation speed" in report and "frames per CPU-second, every town" in report
    assert "first command on a machine" in report and "median of 1 runs" in report and "runs" in report
    assert "fixed CPU s" in report and "beyond it: frames / CPU-s" in report


def test_warm_runs_go_in_rounds_over_the_towns_and_the_median_is_reported(monkeypatch):
    from lfp_lightning.bench import simtown_speed

    calls = []
    cpu = {"a": iter([9.0, 4.0, 5.0, 2.0]), "b": iter([8.0, 3.0, 2.0, 2.5])}  # cold, then three warm runs
    one_frame = {"a": iter([1.5, 1.0, 1.2]), "b": iter([0.9, 0.7, 0.8])}  # the same command, 1 frame a route

    def fake_command(town, routes, frames, width, height, seed):
        calls.append((town, frames))
        seconds = next(cpu[town] if frames == 10 else one_frame[town])
        return {"frames": routes * frames, "cpu_s": seconds, "wall_s": seconds, "frames_per_cpu_s": frames / seconds}

    monkeypatch.setattr(simtown_speed, "_whole_command", fake_command)
    monkeypatch.setattr(simtown_speed, "_stages", lambda *args: {"world_per_route": 1.0})
    section = simtown_speed.run_simtown_speed(["a", "b"], routes=2, frames=10, repeats=3)
    # the cold runs, then rounds (each town's command and its one-frame twin)
    assert calls == [("a", 10), ("b", 10), *[(t, f) for _ in range(3) for t in "ab" for f in (10, 1)]]
    a, b = section["towns"]["a"], section["towns"]["b"]
    assert a["command"]["cpu_s"] == 4.0 and b["command"]["cpu_s"] == 2.5
    assert [run["cpu_s"] for run in a["command_runs"]] == [4.0, 5.0, 2.0]
    assert a["one_frame_command"]["cpu_s"] == 1.2 and b["one_frame_command"]["cpu_s"] == 0.8
    # a: (4.0 - 1.2) CPU-s for 2 x 9 more frames; fixed: 1.2 less the two frames it wrote
    assert a["split"]["per_frame_ms"] == pytest.approx(1000 * 2.8 / 18)
    assert a["split"]["frames_per_cpu_s_beyond_fixed"] == pytest.approx(18 / 2.8)
    assert a["split"]["fixed_cpu_s"] == pytest.approx(1.2 - 2 * 2.8 / 18)
    assert section["worst_town"] == "a" and section["worst_town_cold"] == "a" and len(section["host_probe_s"]) == 3
    with pytest.raises(ValueError, match="repeats must be >= 1"):
        simtown_speed.run_simtown_speed(["a"], repeats=0)
    no_dearer = simtown_speed.fixed_and_per_frame({"cpu_s": 1.0}, {"cpu_s": 1.1}, 2, 10)  # host noise
    assert no_dearer["frames_per_cpu_s_beyond_fixed"] is None and no_dearer["fixed_cpu_s"] > 1.1
    with pytest.raises(ValueError, match="needs frames >= 2"):
        simtown_speed.fixed_and_per_frame(a["command"], a["one_frame_command"], 2, 1)


def test_stage_clock_adds_cpu_time_and_refuses_unknown_stages():
    clock = StageClock()
    with clock("labels"):
        sum(i * i for i in range(200_000))
    assert clock.seconds["labels"] > 0 and clock.seconds["cameras"] == 0
    with pytest.raises(KeyError, match="unknown stage 'render'"), clock("render"):
        pass
