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
    assert cold["frames"] == 4 and cold["cpu_s"] > command["cpu_s"] + 0.2 and section["worst_town_cold"] == "town_grid"
    assert set(stages) == {*(s for s in STAGES if s != "world"), "world_per_route"}
    assert stages["cameras"] > 0 and stages["lidar"] > 0 and stages["sumo"] > 0
    assert stages["world_per_route"] > 10  # milliseconds: building a town's renderer and ray-casting scene
    assert [run["frames"] for run in entry["command_runs"]] == [4] and len(section["host_probe_s"]) == 1  # quick: 1
    report = (tmp_path / "bench.md").read_text()
    assert "SimTown generation speed" in report and "frames per CPU-second, every town" in report
    assert "first command on a machine" in report and "median of 1 runs" in report and "runs" in report


def test_warm_runs_go_in_rounds_over_the_towns_and_the_median_is_reported(monkeypatch):
    from lfp_lightning.bench import simtown_speed

    calls = []
    cpu = {"a": iter([9.0, 4.0, 5.0, 2.0]), "b": iter([8.0, 3.0, 2.0, 2.5])}  # cold, then three warm runs

    def fake_command(town, routes, frames, width, height, seed):
        calls.append(town)
        seconds = next(cpu[town])
        return {"frames": 10, "cpu_s": seconds, "wall_s": seconds, "frames_per_cpu_s": 10 / seconds}

    monkeypatch.setattr(simtown_speed, "_whole_command", fake_command)
    monkeypatch.setattr(simtown_speed, "_stages", lambda *args: {"world_per_route": 1.0})
    section = simtown_speed.run_simtown_speed(["a", "b"], repeats=3)
    assert calls == ["a", "b", "a", "b", "a", "b", "a", "b"]  # the cold runs, then rounds
    assert section["towns"]["a"]["command"]["cpu_s"] == 4.0 and section["towns"]["b"]["command"]["cpu_s"] == 2.5
    assert [run["cpu_s"] for run in section["towns"]["a"]["command_runs"]] == [4.0, 5.0, 2.0]
    assert section["worst_town"] == "a" and section["worst_town_cold"] == "a" and len(section["host_probe_s"]) == 3
    with pytest.raises(ValueError, match="repeats must be >= 1"):
        simtown_speed.run_simtown_speed(["a"], repeats=0)


def test_stage_clock_adds_cpu_time_and_refuses_unknown_stages():
    clock = StageClock()
    with clock("labels"):
        sum(i * i for i in range(200_000))
    assert clock.seconds["labels"] > 0 and clock.seconds["cameras"] == 0
    with pytest.raises(KeyError, match="unknown stage 'render'"), clock("render"):
        pass
