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
    report = (tmp_path / "bench.md").read_text()
    assert "SimTown generation speed" in report and "frames per CPU-second, every town" in report
    assert "first command on a machine" in report


def test_stage_clock_adds_cpu_time_and_refuses_unknown_stages():
    clock = StageClock()
    with clock("labels"):
        sum(i * i for i in range(200_000))
    assert clock.seconds["labels"] > 0 and clock.seconds["cameras"] == 0
    with pytest.raises(KeyError, match="unknown stage 'render'"), clock("render"):
        pass
