"""``lfp generate``: drive the SUMO expert through SimTown towns and write a format-v1 dataset.

One *route* is one SUMO simulation of one town under one weather: traffic
warms up, the ego enters on a random route, and a frame (4 camera images,
a LiDAR scan, double-edge and driving labels) is taken every
``frame_interval_s`` (2 Hz, as the paper's CARLA collection). The expert's
target speed of a frame is the speed SUMO's driver has reached one frame
later.

Determinism: route ``i`` of a run gets the seed
``SeedSequence([master_seed, i])``; its town is ``towns[i % len(towns)]``
and its weather is drawn from that seed, so a route's bytes do not depend on
the number of workers or on resuming. Routes run in parallel in ``workers``
spawned processes (one SUMO simulation per process). Finished routes are
kept on a rerun; a half-written route is redone (``DatasetWriter``).
Routes of the held-out evaluation town form the ``test`` split; every tenth
other route is ``val``.
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lfp_lightning.core.folder_lock import hold_folder
from lfp_lightning.core.worker_lifetime import exit_with_parent
from lfp_lightning.data.format import MAX_IMAGE_PIXELS, DatasetInfo, DatasetWriter
from lfp_lightning.data.rig import SensorRig, signal_camera
from lfp_lightning.simtown.labels import (
    EqualArcStations,
    LabelConfig,
    NearestPointStations,
    StationPlacement,
)
from lfp_lightning.simtown.perturb import PosePerturbation
from lfp_lightning.simtown.route_runner import (
    RouteJob,
    RouteRunner,
    WorldCache,
    is_opendrive,
    resolve_town,
    town_label,
)
from lfp_lightning.simtown.towns import (
    EVAL_TOWN,
    TOWN_PRESETS,
    convert_opendrive,
)

__all__ = [
    "GenerateConfig",
    "RouteJob",
    "RouteRunner",
    "WorldCache",
    "by_town",
    "dataset_splits",
    "generate_dataset",
    "is_opendrive",
    "make_runner",
    "plan_routes",
    "resolve_town",
    "town_label",
]


def check_town_name(name: str) -> None:
    """``ValueError`` unless ``name`` is a preset, an existing ``.net.xml`` file or an OpenDRIVE file that
    converts (the conversion is cached, so the workers find it done)."""
    if is_opendrive(name):
        try:
            convert_opendrive(name)
        except ValueError as err:
            raise ValueError(f"--towns: {err}") from None
    elif name.endswith(".net.xml"):
        if not Path(name).is_file():
            raise ValueError(f"--towns: SUMO network file {name!r} does not exist")
    elif name not in TOWN_PRESETS:
        raise ValueError(
            f"--towns: unknown town {name!r}; known towns: {', '.join(TOWN_PRESETS)} (or a .net.xml / .xodr path)"
        )


MAX_ROUTES = 100_000
MAX_FRAMES = 10_000  # per route: 83 minutes of driving at 2 Hz


def plan_routes(towns: Sequence[str], weathers: Sequence[str], routes: int, frames: int, seed: int) -> list[RouteJob]:
    """The run's routes: town ``i % len(towns)``, weather and seed drawn from ``SeedSequence([seed, i])``."""
    jobs = []
    for i in range(routes):
        state = np.random.SeedSequence([seed, i]).generate_state(2)
        route_seed = int(state[0]) % (2**31 - 1)
        weather = weathers[int(state[1]) % len(weathers)]
        jobs.append(RouteJob(f"route_{i:04d}", towns[i % len(towns)], weather, route_seed, frames))
    return jobs


def by_town(jobs: Sequence[RouteJob]) -> list[RouteJob]:
    """``jobs`` grouped by town (towns in order of first appearance, routes in order within a town).

    A worker keeps one town's world (mesh, renderer, ray-casting scene) at a time and building one costs
    seconds, while ``plan_routes`` cycles through the towns; run in this order, each worker builds each town
    about once. A route's bytes depend only on its own job, so the order changes nothing that is written.
    """
    first = {town: index for index, town in reversed(list(enumerate(job.town for job in jobs)))}
    return sorted(jobs, key=lambda job: first[job.town])  # stable: route order kept within a town


def dataset_splits(jobs: Sequence[RouteJob], test_towns: Sequence[str] = (EVAL_TOWN,)) -> dict[str, list[str]]:
    """Route names per split: routes in ``test_towns`` are ``test``; every tenth other route is ``val`` (the
    last one when there are fewer than ten, so that a small dataset still validates; none of a single route)."""
    held_out = {town_label(t) for t in test_towns}
    test = [j.name for j in jobs if town_label(j.town) in held_out]
    rest = [j.name for j in jobs if town_label(j.town) not in held_out]
    val = rest[9::10] or rest[-1:] if len(rest) >= 2 else []
    train = [name for name in rest if name not in set(val)]
    return {"train": train, "val": val, "test": test}


@dataclass(frozen=True)
class GenerateConfig:
    """Arguments of ``lfp generate`` (see ``simtown.cli``)."""

    out: Path
    towns: tuple[str, ...] = tuple(TOWN_PRESETS)
    weathers: tuple[str, ...] = ()  # empty: the 13 CARLA presets (CARLA_WEATHERS)
    routes: int = 10
    frames_per_route: int = 20
    seed: int = 0
    workers: int = 1
    width: int = 256
    height: int = 128
    n_lanes: int = 12
    n_points: int = 20
    test_towns: tuple[str, ...] = (EVAL_TOWN,)
    progress: bool = True
    station_spacing_m: float | None = 4.0  # NearestPointStations spacing; None: EqualArcStations
    perturb_probability: float = 0.0  # share of frames rendered from a perturbed pose (0: none)
    perturb_lateral_m: float = 1.0
    perturb_yaw_deg: float = 10.0
    signal_camera: bool = False  # also render the narrow signal camera (``rig.signal_camera``)

    @classmethod
    def from_args(cls, args: Any, **fixed: Any) -> GenerateConfig:
        """The config a command line asks for: the ``lfp generate`` options ``args`` (an ``argparse.Namespace``)
        holds, ``fixed`` for the fields a command sets itself, the defaults above for the rest (the one place that
        maps option names to fields, for ``lfp generate`` and ``lfp quickstart``)."""
        given = vars(args)
        values: dict[str, Any] = {name: given[name] for name in _SAME_NAME if name in given}
        for option, field_name in _RENAMED.items():
            if option in given:
                values[field_name] = given[option]
        for name in ("towns", "weathers", "test_towns"):  # lists on the command line; None: the default
            if given.get(name) is not None:
                values[name] = tuple(given[name])
        if "no_progress" in given:
            values["progress"] = not given["no_progress"]
        if given.get("equal_arc_stations"):
            values["station_spacing_m"] = None
        return cls(**{**values, **fixed})

    def stations(self) -> StationPlacement:
        """The label station placement these arguments ask for."""
        if self.station_spacing_m is None:
            return EqualArcStations()
        return NearestPointStations(self.station_spacing_m)

    def perturbation(self) -> PosePerturbation | None:
        """The pose perturbation these arguments ask for (None when no frame is perturbed)."""
        if self.perturb_probability == 0.0:
            return None
        return PosePerturbation(self.perturb_probability, self.perturb_lateral_m, self.perturb_yaw_deg)

    def validate(self) -> GenerateConfig:
        from lfp_lightning.simtown.weather import WEATHERS

        if not self.towns:
            raise ValueError("--towns: give at least one town")
        for name in self.towns:
            check_town_name(name)
        for name in self.weathers:
            if name not in WEATHERS:
                raise ValueError(f"--weathers: unknown weather {name!r}; known: {', '.join(WEATHERS)}")
        labels = {town_label(t) for t in self.towns}
        for name in self.test_towns:
            if name not in labels:  # a town of --towns may be named by its label (``Town05`` for .../Town05.xodr)
                check_town_name(name)
        limits = (("--routes", self.routes, MAX_ROUTES), ("--frames-per-route", self.frames_per_route, MAX_FRAMES))
        for label, value, most in limits:
            if value <= 0:
                raise ValueError(f"{label}: must be a positive number, got {value}")
            if value > most:
                raise ValueError(f"{label}: at most {most} (days of generation beyond that), got {value}")
        if self.workers <= 0:
            raise ValueError(f"--workers: must be >= 1, got {self.workers}")
        if not 0 <= self.seed < 2**32:  # numpy's and SUMO's seed range
            raise ValueError(f"--seed: expected an integer in [0, 2**32), got {self.seed}")
        if self.n_lanes <= 0 or self.n_points < 4 or self.n_points % 2:
            raise ValueError(
                f"--n-lanes/--n-points: need n_lanes > 0 and an even n_points >= 4 (two edges of at least two "
                f"points), got {self.n_lanes} / {self.n_points}"
            )
        if self.width < 16 or self.height < 16:
            raise ValueError(f"--width/--height: images must be at least 16x16 pixels, got {self.width}x{self.height}")
        if self.width * self.height > MAX_IMAGE_PIXELS:  # the reader refuses larger images (format_schema)
            raise ValueError(
                f"--width/--height: at most {MAX_IMAGE_PIXELS} pixels a camera image, got {self.width}x{self.height}"
            )
        try:
            self.stations()
            # the sizes are checked even when no frame is perturbed (--perturb 0): a bad value is a mistake
            PosePerturbation(self.perturb_probability, self.perturb_lateral_m, self.perturb_yaw_deg)
        except ValueError as err:
            raise ValueError(f"--station-spacing/--perturb-*: {err}") from err
        return self


# ``lfp generate``'s option destinations that are GenerateConfig fields of the same name, and those renamed
_SAME_NAME = ("out", "routes", "frames_per_route", "seed", "workers", "width", "height", "n_lanes",
              "n_points", "signal_camera")  # fmt: skip
_RENAMED = {"station_spacing": "station_spacing_m", "perturb": "perturb_probability",
            "perturb_lateral": "perturb_lateral_m", "perturb_yaw": "perturb_yaw_deg"}  # fmt: skip

_WORKER: RouteRunner | None = None


def make_runner(config: GenerateConfig, writer: DatasetWriter, rig: SensorRig) -> RouteRunner:
    """The ``RouteRunner`` ``lfp generate`` uses for ``config`` (labels, stations, perturbation) and ``writer``."""
    labels = LabelConfig(config.n_lanes, config.n_points, bev=writer.info.bev_range, stations=config.stations())
    return RouteRunner(writer, WorldCache(rig, labels), perturbation=config.perturbation())


def _init_worker(config: GenerateConfig, rig_json: dict[str, Any]) -> None:
    global _WORKER
    exit_with_parent()  # a killed lfp generate must not leave workers writing routes
    rig = SensorRig.from_json(rig_json)
    writer = DatasetWriter(config.out, rig=rig, n_lanes=config.n_lanes, n_points=config.n_points)
    _WORKER = make_runner(config, writer, rig)


def _run_job(job: RouteJob) -> tuple[str, int]:
    assert _WORKER is not None
    return job.name, _WORKER.run(job)


def _check_resumed(writer: DatasetWriter, jobs: Sequence[RouteJob], config: GenerateConfig) -> set[str]:
    """Finished routes of an earlier run; ``ValueError`` if one was made with other arguments."""
    from lfp_lightning.data.format import read_route_meta

    done = writer.completed_routes()
    perturbation = config.perturbation()
    labelling = {
        "label_stations": config.stations().to_json(),
        "pose_perturbation": None if perturbation is None else perturbation.to_json(),
    }
    for job in jobs:
        if job.name in done:
            meta = read_route_meta(writer.info, job.name)
            expected = {"town": town_label(job.town), "weather": job.weather, "seed": job.seed, **labelling}
            found = {k: meta.get(k) for k in expected}
            if found != expected or meta.get("num_frames") != job.frames:
                raise ValueError(
                    f"{writer.root / job.name}: existing route was generated with {found} and "
                    f"{meta.get('num_frames')} frames, this run asks for {expected} and {job.frames}; use another --out"
                )
    return done


def generate_dataset(
    config: GenerateConfig,
    on_route: Callable[[str, int], None] | None = None,
    resume_command: str = "the same generation again (finished routes are kept)",
) -> DatasetInfo:
    """Generate (or resume) a dataset; returns the finalised ``DatasetInfo``. ``config.out`` is locked while it
    runs (``lfp_lightning.core.folder_lock``): a second generator on the same folder is refused. Until it finishes,
    ``dataset.json`` holds ``resume_command`` as ``unfinished``: a reader refuses the folder and says that."""
    config.validate()
    with hold_folder(config.out, "lfp generate"):
        return _generate_dataset(config, on_route, resume_command)


def _generate_dataset(
    config: GenerateConfig, on_route: Callable[[str, int], None] | None, resume_command: str
) -> DatasetInfo:
    """``generate_dataset`` once ``config.out`` is locked."""
    from lfp_lightning.simtown.weather import CARLA_WEATHERS

    weathers = config.weathers or CARLA_WEATHERS  # the paper's 13; ClearNight only when asked for
    rig = SensorRig.default(width=config.width, height=config.height)
    rig = rig.with_signal(signal_camera() if config.signal_camera else None)
    writer = DatasetWriter(
        config.out, rig=rig, n_lanes=config.n_lanes, n_points=config.n_points, resume_command=resume_command
    )
    jobs = plan_routes(config.towns, weathers, config.routes, config.frames_per_route, config.seed)
    done = _check_resumed(writer, jobs, config)
    todo = by_town([job for job in jobs if job.name not in done])
    progress = _progress(config, len(jobs) * config.frames_per_route, len(done) * config.frames_per_route)
    try:
        if config.workers == 1 or len(todo) <= 1:
            runner = make_runner(config, writer, rig)
            try:
                for job in todo:
                    frames = runner.run(job)
                    progress(job.name, frames, on_route)
            finally:
                runner.cache.close()
        else:
            context = multiprocessing.get_context("spawn")
            init_args = (config, rig.to_json())
            with context.Pool(min(config.workers, len(todo)), _init_worker, init_args) as pool:
                for name, frames in pool.imap_unordered(_run_job, todo):
                    progress(name, frames, on_route)
    finally:
        progress.close()  # type: ignore[attr-defined]
    return writer.finalize(splits=dataset_splits(jobs, config.test_towns))


def _progress(config: GenerateConfig, total: int, initial: int) -> Any:
    from lfp_lightning.core.progress import progress_bar

    bar = progress_bar(total=total, initial=initial, unit="frame", desc="lfp generate", disable=not config.progress)

    def update(name: str, frames: int, callback: Callable[[str, int], None] | None) -> None:
        bar.update(frames)
        bar.set_postfix_str(name)
        if callback is not None:
            callback(name, frames)

    update.close = bar.close  # type: ignore[attr-defined]
    return update
