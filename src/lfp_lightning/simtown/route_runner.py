"""One SimTown route in this process: the town's world (``WorldCache``) and the route's frames (``RouteRunner``).

``RouteRunner.run(job)`` starts SUMO with the route's seed, warms the traffic
up, inserts the ego and writes a frame (cameras, LiDAR, labels) every
``frame_interval_s``, each through a ``DatasetWriter`` route that is
published only when complete. ``lfp generate`` (``simtown.generate``) plans
the jobs and runs them in worker processes.
"""

from __future__ import annotations

import math
import shutil
import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from lfp_lightning.data.format import DatasetWriter, FrameRecord
from lfp_lightning.data.rig import SensorRig
from lfp_lightning.simtown.labels import LabelConfig, LabelMaker
from lfp_lightning.simtown.mesh_store import static_mesh
from lfp_lightning.simtown.perturb import PosePerturbation, perturb_snapshot
from lfp_lightning.simtown.stage_clock import StageClock
from lfp_lightning.simtown.towns import Town, load_network_town, load_opendrive_town, load_town
from lfp_lightning.simtown.traffic import PolledPoses, TrafficConfig, TrafficSimulation
from lfp_lightning.simtown.world_mesh import LightMount, traffic_light_mounts

__all__ = ["RouteJob", "RouteRunner", "WorldCache", "is_opendrive", "resolve_town", "town_label"]


def resolve_town(name: str, cache_dir: Path | None = None) -> Town:
    """A preset town by name (its network built once into ``towns.network_cache_dir()``), a SUMO network given
    as a path ending in ``.net.xml``, or an OpenDRIVE map ``.xodr`` (converted once into the same cache). A
    network without traffic-light programs gets them guessed (``netconvert --tls.guess``, into ``cache_dir``);
    one that has them keeps its own."""
    if is_opendrive(name):
        return load_opendrive_town(name, work_dir=cache_dir)
    if name.endswith(".net.xml"):
        town = load_network_town(name)
        if town.net.getTrafficLights():
            return town
        return load_network_town(name, guess_traffic_lights=True, work_dir=cache_dir)
    return load_town(name)


def is_opendrive(name: str) -> bool:
    """Whether a town argument names an OpenDRIVE file (``.xodr``)."""
    return name.lower().endswith(".xodr")


def town_label(name: str) -> str:
    """Name stored in the dataset for a town argument (a network or OpenDRIVE path becomes its file stem)."""
    if is_opendrive(name):
        return Path(name).stem
    return Path(name).name.removesuffix(".net.xml") if name.endswith(".net.xml") else name


@dataclass(frozen=True)
class RouteJob:
    """One route to generate."""

    name: str  # route folder, e.g. "route_0003"
    town: str  # preset name or .net.xml path
    weather: str
    seed: int
    frames: int


@dataclass
class WorldCache:
    """Per-process cache of each town's world: network, static mesh (``mesh_store``), sensors and label maker."""

    rig: SensorRig
    labels: LabelConfig
    cache_dir: Path = field(default_factory=lambda: Path(tempfile.mkdtemp(prefix="simtown-")))
    _worlds: dict[str, dict[str, Any]] = field(default_factory=dict)

    def world(self, town_name: str) -> dict[str, Any]:
        if town_name not in self._worlds:
            from lfp_lightning.simtown.camera import CameraRenderer
            from lfp_lightning.simtown.lidar import LidarSimulator

            for old in list(self._worlds):  # keep one town's renderer alive at a time
                self._worlds.pop(old)["camera"].close()
            town = resolve_town(town_name, self.cache_dir)
            static = static_mesh(town)
            self._worlds[town_name] = {
                "town": town,
                "static": static,
                "mounts": traffic_light_mounts(town),
                "camera": CameraRenderer(static, self.rig),
                "lidar": LidarSimulator(static, self.rig.lidar),
                "labels": LabelMaker(town, self.labels),
            }
        return self._worlds[town_name]

    def close(self) -> None:
        for world in self._worlds.values():
            world["camera"].close()
        self._worlds.clear()
        shutil.rmtree(self.cache_dir, ignore_errors=True)


def _retry_seed(seed: int, attempt: int) -> int:
    """The SUMO seed of a route's ``attempt``-th retry (derived from the route's seed)."""
    return int(np.random.SeedSequence([seed, attempt]).generate_state(1)[0])


@dataclass
class RouteRunner:
    """Runs ``RouteJob``s in this process and writes them with a ``DatasetWriter``."""

    writer: DatasetWriter
    cache: WorldCache
    traffic: TrafficConfig = field(default_factory=TrafficConfig)
    frame_interval_s: float = 0.5
    max_attempts: int = 3
    perturbation: PosePerturbation | None = None  # covariate-shift frames (``simtown.perturb``)
    clock: StageClock = field(default_factory=StageClock)  # CPU seconds per stage (``lfp bench --only simtown``)

    def run(self, job: RouteJob) -> int:
        """Generate one route (retrying with a derived seed if the ego leaves SUMO); returns frames written."""
        from lfp_lightning.simtown.weather import weather_by_name

        weather = weather_by_name(job.weather)
        last_error: Exception | None = None
        # numpy's BLAS on one thread: its products here are small (32k beams x 3), and a second BLAS thread,
        # once woken, spins for up to 0.1 s of CPU waiting for more work (the same numbers: OpenBLAS splits a
        # product's rows between threads, not its sums)
        with threadpool_limits(1, user_api="blas"):
            with self.clock("world"):
                world = self.cache.world(job.town)
            for attempt in range(self.max_attempts):
                seed = job.seed if attempt == 0 else _retry_seed(job.seed, attempt)
                try:
                    return self._run_once(job, seed, attempt, world, weather)
                except RuntimeError as err:  # ego vanished (teleport) or could not be inserted
                    last_error = err
        raise RuntimeError(f"{job.name} ({job.town}): failed after {self.max_attempts} attempts: {last_error}")

    def _run_once(self, job: RouteJob, seed: int, attempt: int, world: dict[str, Any], weather: Any) -> int:
        town: Town = world["town"]
        mounts: list[LightMount] = world["mounts"]
        labeler: LabelMaker = world["labels"]
        duration = self.traffic.warmup_s + (job.frames + 4) * self.frame_interval_s + 30.0
        work = Path(tempfile.mkdtemp(prefix=f"{job.name}-", dir=self.cache.cache_dir))
        meta = {
            "town": town_label(job.town),
            "weather": job.weather,
            "seed": job.seed,
            "sumo_seed": seed,
            "attempt": attempt,
            "frame_interval_s": self.frame_interval_s,
            "traffic": asdict(self.traffic),
            "ego_frame": "origin on the terrain under the ego footprint centre; x forward, y left, z up; yaw only",
            "label_stations": labeler.config.stations.to_json(),
            "pose_perturbation": None if self.perturbation is None else self.perturbation.to_json(),
        }
        targets_world: list[list[float]] = []
        offsets: list[list[float]] = []
        stop_distances: list[float | None] = []
        clock = self.clock
        try:
            sim = TrafficSimulation(town, seed, work, self.traffic, duration, PolledPoses())  # poses once a frame
            with clock("sumo"):
                sim.start()
            try:
                with clock("sumo"):
                    sim.advance(self.traffic.warmup_s)
                    sim.add_ego()
                    sim.advance(self.frame_interval_s)
                with self.writer.route(job.name, meta) as route:
                    pending = None
                    for index in range(job.frames + 1):
                        with clock("snapshot"):
                            ego = sim.ego_state()
                            snapshot = sim.snapshot(ego, mounts)
                            signal, _, _, signal_distance = sim.signal_ahead()
                        if pending is not None:
                            p_ego, p_snap, (p_signal, p_distance), p_index = pending
                            lateral, yaw = self._offset(seed, p_index)
                            with clock("labels"):
                                p_snap = perturb_snapshot(p_snap, lateral, yaw, town.lift)
                                offsets.append([round(lateral, 4), round(yaw, 4)])
                                labels = labeler.make(p_ego, p_snap.ego_to_world, p_snap.actors, ego.speed, p_signal)
                            frame = self._frame(world, weather, p_snap, labels, seed, p_index)
                            with clock("write"):
                                route.add_frame(frame)
                            clock.frames += 1
                            target = p_snap.ego_to_world @ np.array([*labels.target_point.tolist(), 0.0, 1.0])
                            targets_world.append([round(float(v), 3) for v in target[:2]])
                            stop_distances.append(round(p_distance, 2) if math.isfinite(p_distance) else None)
                        if index == job.frames:
                            break
                        pending = (ego, snapshot, (signal, signal_distance), index)
                        with clock("sumo"):
                            sim.advance(self.frame_interval_s)
                    route.meta["target_points_world"] = targets_world
                    route.meta["pose_offsets"] = offsets  # per frame: [metres to the left, degrees CCW]
                    # per frame: metres from the ego's front bumper to the stop line of the light its signal label
                    # names (null: no light within range), before any pose perturbation
                    route.meta["signal_distances_m"] = stop_distances
                    return route.num_frames
            finally:
                with clock("sumo"):
                    sim.close()
        finally:
            shutil.rmtree(work, ignore_errors=True)
        raise AssertionError("unreachable")

    def _offset(self, seed: int, index: int) -> tuple[float, float]:
        """This frame's pose perturbation ``(lateral m, yaw deg)``, from its own seeded stream."""
        if self.perturbation is None:
            return 0.0, 0.0
        return self.perturbation.draw(np.random.default_rng([seed, index, 3]))

    def _frame(
        self, world: dict[str, Any], weather: Any, snapshot: Any, labels: Any, seed: int, index: int
    ) -> FrameRecord:
        with self.clock("cameras"):
            images = world["camera"].render(snapshot, weather, np.random.default_rng([seed, index, 1]))
        with self.clock("lidar"):
            lidar = world["lidar"].scan(snapshot, np.random.default_rng([seed, index, 2]))
        return FrameRecord(images=images, lidar=np.asarray(lidar, dtype=np.float32), **labels.as_dict())
