"""SimTown generation speed: frames per CPU-second of whole ``lfp generate`` commands, and where the time goes.

For each town, ``lfp generate --towns TOWN --routes R --frames-per-route F
--workers 1`` runs as a child process into a temporary folder, with
``$LFP_CACHE_DIR`` a fresh folder of this benchmark: ``cold`` (once) finds the
cache empty and builds the town's SUMO network (``netgenerate``), lanes and
static mesh (``mesh_store``), as the first command on a machine does; ``warm``
(``repeats`` times, in rounds over the towns; the median is reported) finds
them built, as every later command does. Its CPU time (user + system, from
``resource.getrusage(RUSAGE_CHILDREN)``: the command and anything it started)
and wall time give ``frames / CPU-second`` as a user gets it, start-up, world
building, SUMO warm-up and writing included (with Python's bytecode cache on,
as by default, whatever ``PYTHONDONTWRITEBYTECODE`` the caller has). In each
round the same command with one frame a route runs too: the difference gives
the CPU time a frame costs beyond what every command pays once (imports, the
town's world) and every route once (SUMO's start and warm-up), and that fixed
part itself (``split``). Then one
route of the town runs in this process through ``RouteRunner`` (warm cache), whose ``StageClock``
splits its CPU time by stage (``stage_clock.STAGES``), reported in
milliseconds per frame (``world`` per route).
"""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ["GOAL_FRAMES_PER_CPU_S", "fixed_and_per_frame", "host_probe_s", "run_simtown_speed"]

GOAL_FRAMES_PER_CPU_S = 20.0


def _children_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def _whole_command(town: str, routes: int, frames: int, width: int, height: int, seed: int) -> dict[str, float]:
    """One ``lfp generate`` child process (it inherits ``$LFP_CACHE_DIR`` from ``run_simtown_speed``)."""
    with tempfile.TemporaryDirectory(prefix="lfp-bench-simtown-") as tmp:
        command = [sys.executable, "-c", "from lfp_lightning.cli import console_main; console_main()",
                   "generate", "--out", str(Path(tmp) / "data"), "--towns", town, "--test-towns", town,
                   "--routes", str(routes), "--frames-per-route", str(frames), "--width", str(width),
                   "--height", str(height), "--seed", str(seed), "--workers", "1", "--no-progress"]  # fmt: skip
        # Python's default bytecode cache: a PYTHONDONTWRITEBYTECODE of the calling shell would make every
        # command compile the package from source (about 0.1 s), which a user's command does not do
        env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
        cpu, wall = _children_cpu_s(), time.perf_counter()
        done = subprocess.run(command, capture_output=True, text=True, env=env)
        cpu, wall = _children_cpu_s() - cpu, time.perf_counter() - wall
    if done.returncode != 0:
        raise RuntimeError(f"lfp generate --towns {town} failed ({done.returncode}): {done.stderr.strip()[-400:]}")
    total = routes * frames
    return {"frames": total, "cpu_s": cpu, "wall_s": wall, "frames_per_cpu_s": total / cpu}


def _stages(town: str, frames: int, width: int, height: int, seed: int) -> dict[str, float]:
    """Milliseconds of CPU per frame per stage for one route in this process (``world``: per route)."""
    from lfp_lightning.data.format import DatasetWriter
    from lfp_lightning.data.rig import SensorRig
    from lfp_lightning.simtown.generate import GenerateConfig, make_runner, plan_routes
    from lfp_lightning.simtown.weather import CARLA_WEATHERS

    with tempfile.TemporaryDirectory(prefix="lfp-bench-simtown-") as tmp:
        config = GenerateConfig(out=Path(tmp) / "data", towns=(town,), test_towns=(town,), routes=1,
                                frames_per_route=frames, width=width, height=height, progress=False)  # fmt: skip
        rig = SensorRig.default(width=width, height=height)
        writer = DatasetWriter(config.out, rig=rig, n_lanes=config.n_lanes, n_points=config.n_points)
        runner = make_runner(config, writer, rig)
        try:
            runner.run(plan_routes((town,), CARLA_WEATHERS, 1, frames, seed)[0])
        finally:
            runner.cache.close()
    clock = runner.clock
    out = {stage: 1000.0 * seconds / clock.frames for stage, seconds in clock.seconds.items() if stage != "world"}
    out["world_per_route"] = 1000.0 * clock.seconds["world"]
    return out


def _median_run(runs: Sequence[dict[str, float]]) -> dict[str, float]:
    """The run of median CPU time (of an even count, the slower of the middle two)."""
    return sorted(runs, key=lambda run: run["cpu_s"])[len(runs) // 2]


def fixed_and_per_frame(
    command: dict[str, float], one_frame: dict[str, float], routes: int, frames: int
) -> dict[str, float | None]:
    """Split a command's CPU time into a fixed part and a cost per frame, from the same command with ``frames``
    and with 1 frame a route: ``per_frame_ms``, ``frames_per_cpu_s_beyond_fixed`` (its inverse) and
    ``fixed_cpu_s`` (imports, the town's world, SUMO's start and warm-up of every route, all but the frames).
    The rate is None when host noise made the longer command no dearer.
    """
    if frames < 2:
        raise ValueError(f"fixed_and_per_frame: needs frames >= 2 a route, got {frames}")
    per_frame = (command["cpu_s"] - one_frame["cpu_s"]) / (routes * (frames - 1))
    return {
        "per_frame_ms": 1000.0 * per_frame,
        "frames_per_cpu_s_beyond_fixed": 1.0 / per_frame if per_frame > 0 else None,
        "fixed_cpu_s": one_frame["cpu_s"] - routes * per_frame,
    }


def host_probe_s() -> float:
    """CPU seconds of a fixed pure-Python loop: how fast the host runs now (shared hosts drift by 2x and more)."""
    start = time.process_time()
    sum(i * i for i in range(1_000_000))
    return time.process_time() - start


def run_simtown_speed(
    towns: Sequence[str],
    routes: int = 2,
    frames: int = 40,
    width: int = 256,
    height: int = 128,
    seed: int = 5,
    repeats: int = 3,
) -> dict[str, Any]:
    """Per town: the whole command's frames per CPU-second with an empty (``cold``, once) and a filled
    (``warm``, ``repeats`` times) SimTown cache, its fixed and per-frame parts (``split``, from the same command
    with one frame a route, run in the same rounds), and one route's per-stage milliseconds per frame (warm).

    The warm runs go in rounds over all towns, so that a slow spell of the host falls on every town alike;
    ``command`` is each town's median run, ``command_runs`` all of them, and ``host_probe_s`` the CPU seconds of
    a fixed probe (``host_probe_s()``) before each round, which shows how much the host's speed moved meanwhile.
    """
    if repeats < 1:
        raise ValueError(f"run_simtown_speed: repeats must be >= 1, got {repeats}")
    per_town: dict[str, dict[str, Any]] = {town: {"command_runs": [], "one_frame_runs": []} for town in towns}
    probes = []
    with tempfile.TemporaryDirectory(prefix="lfp-bench-simtown-cache-") as cache:
        previous = os.environ.get("LFP_CACHE_DIR")
        os.environ["LFP_CACHE_DIR"] = cache  # the child commands and the in-process stage run share it
        try:
            for town in towns:
                per_town[town]["cold_command"] = _whole_command(town, routes, frames, width, height, seed)
            for _ in range(repeats):
                probes.append(host_probe_s())
                for town in towns:
                    per_town[town]["command_runs"].append(_whole_command(town, routes, frames, width, height, seed))
                    per_town[town]["one_frame_runs"].append(_whole_command(town, routes, 1, width, height, seed))
            for town in towns:
                entry = per_town[town]
                entry["command"] = _median_run(entry["command_runs"])
                entry["one_frame_command"] = _median_run(entry["one_frame_runs"])
                entry["split"] = fixed_and_per_frame(entry["command"], entry["one_frame_command"], routes, frames)
                entry["stage_ms_per_frame"] = _stages(town, frames, width, height, seed)
        finally:
            if previous is None:
                os.environ.pop("LFP_CACHE_DIR", None)
            else:
                os.environ["LFP_CACHE_DIR"] = previous
    worst = min(per_town, key=lambda t: per_town[t]["command"]["frames_per_cpu_s"])
    worst_cold = min(per_town, key=lambda t: per_town[t]["cold_command"]["frames_per_cpu_s"])
    return {
        "command": f"lfp generate --towns TOWN --routes {routes} --frames-per-route {frames} --width {width} "
        f"--height {height} --seed {seed} --workers 1",
        "image_size": [height, width],
        "repeats": repeats,
        "host_probe_s": probes,
        "towns": per_town,
        "worst_town": worst,
        "worst_town_cold": worst_cold,
        "goal_frames_per_cpu_s": GOAL_FRAMES_PER_CPU_S,
    }
