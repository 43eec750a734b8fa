"""Closed-loop evaluation of several agents on one route suite, one table row per agent (``lfp evaluate``).

A row is an ``AgentSpec``: an LFP checkpoint, an untrained tiny variant (speed
checks only), ``prior`` (the constant per-slot prior of ``lfp baseline``, an
``.npz`` file, driven by ``LFPAgent`` like a network: what a prediction that
ignores its inputs drives), or a reference agent — ``expert`` (privileged route follower,
``expert.RouteExpertAgent``, driving through the vehicle model like LFP),
``sumo`` (SUMO's own driver moves the ego: ``ego_motion.SumoDriverMotion``,
the driver that produced SimTown's training labels) or ``brake`` (never moves).
Every (row, route) pair is one job; ``evaluate`` runs the jobs in this process
or in ``workers`` spawned processes (libsumo runs one simulation per process).
A route's traffic is seeded by its index (``RunnerConfig.seed * 1000 +
index``), so the scores do not depend on the number of workers or the order in
which jobs finish.

Specs are small frozen dataclasses so that they pickle to worker processes;
each process keeps its own town, runner and loaded networks.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import queue
import re
import traceback
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lfp_lightning import accel
from lfp_lightning.closed_loop.runner.ego_motion import EgoMotion, SumoDriverMotion
from lfp_lightning.closed_loop.runner.runner import ClosedLoopRunner, RunnerConfig
from lfp_lightning.closed_loop.scoring.score_types import RouteScore
from lfp_lightning.data.rig import SensorRig
from lfp_lightning.planning.vehicle import VehicleModel

__all__ = [
    "REFERENCE_AGENTS",
    "AgentSpec",
    "EvaluationSetup",
    "RouteSource",
    "evaluate",
    "load_rig",
    "route_ids",
    "run_job",
    "skipped_routes",
]

REFERENCE_AGENTS = {
    "expert": "privileged route follower (PID, vehicle model)",
    "sumo": "SUMO driver (Krauss car following, SUMO's own motion)",
    "brake": "always brakes (sanity check)",
}
_KINDS = ("lfp", "prior", *REFERENCE_AGENTS)
_DRIVEN_BY_LFP_AGENT = ("lfp", "prior")  # rows whose outputs LFPAgent interprets (they have a perception period)
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._+-]*$")


@dataclass(frozen=True)
class RouteSource:
    """Which routes: ``long`` / ``short`` on the held-out town, or a leaderboard XML file on network ``net``
    (a SUMO ``.net.xml``, or an OpenDRIVE ``.xodr`` map converted as ``lfp generate --towns`` does)."""

    suite: str
    net: str | None = None
    limit: int | None = None  # only the first ``limit`` routes

    def __post_init__(self) -> None:
        if self.suite not in ("long", "short") and not self.is_xml:
            raise ValueError(f"--suite: expected long, short or xml:PATH, got {self.suite!r}")
        if self.is_xml and not self.net:
            raise ValueError("--suite xml:PATH needs --net NETWORK.net.xml")
        if self.limit is not None and self.limit < 1:
            raise ValueError(f"--routes: expected at least 1, got {self.limit}")

    @property
    def is_xml(self) -> bool:
        return self.suite.startswith("xml:") or self.suite.endswith(".xml")

    def load(self) -> tuple[Any, list[Any], dict[str, str]]:
        """``(Town, [Route], {skipped XML route id: reason})``, deterministic.

        An XML route whose waypoints the network does not cover (CARLA maps have parts their SUMO networks leave
        out) is skipped, with the reason, instead of ending the evaluation; if none fits, ``ValueError``."""
        town, routes, skipped, _ = self.load_with_trajectories()
        return town, routes, skipped

    def load_with_trajectories(self) -> tuple[Any, list[Any], dict[str, str], dict[str, Any]]:
        """``load()`` plus ``{route id: [W, 3] waypoints}`` (SUMO frame) of each XML route: the leaderboard's
        ``config.trajectory``, whose length the results record as ``route_length`` (empty for generated suites)."""
        from lfp_lightning.closed_loop.routes.route_xml import load_route_xml, xml_waypoints
        from lfp_lightning.closed_loop.routes.suites import generate_suite
        from lfp_lightning.simtown.towns import EVAL_TOWN, load_network_town, load_opendrive_town, load_town

        skipped: dict[str, str] = {}
        trajectories: dict[str, Any] = {}
        if self.is_xml:
            assert self.net is not None
            path = self.suite.removeprefix("xml:")
            if self.net.lower().endswith(".xodr"):
                town = load_opendrive_town(self.net)  # converted and cached as lfp generate --towns does
            else:
                town = load_network_town(self.net)
                if not town.net.getTrafficLights():
                    town = load_network_town(self.net, guess_traffic_lights=True)
            routes = []
            for route_id, waypoints in xml_waypoints(path, town).items():
                try:
                    loaded = load_route_xml(path, town, [route_id])
                except ValueError as err:
                    skipped[route_id] = str(err)
                    continue
                routes += loaded
                trajectories.update({r.route_id: waypoints for r in loaded})
            if not routes:
                raise ValueError(f"--suite {self.suite}: no route fits the network {self.net}: {skipped}")
        else:
            town = load_town(EVAL_TOWN)
            routes = generate_suite(town, self.suite)
        return town, routes[: self.limit] if self.limit is not None else routes, skipped, trajectories


@dataclass(frozen=True)
class AgentSpec:
    """One table row (see module docstring). ``kind`` is ``lfp``, ``prior`` or a ``REFERENCE_AGENTS`` key."""

    name: str
    kind: str
    checkpoint: str | None = None  # an LFP checkpoint, or the ``.npz`` file of a ``prior`` row
    variant: str | None = None  # untrained tiny model of this variant (``kind == "lfp"`` only)
    device: str = "cpu"
    seed: int = 0
    perception_period: int = 1  # an LFP row's network runs every this many 20 Hz steps (``LFPAgent``)
    occupancy_threshold: float = 0.5  # an LFP row stops for stations whose occupancy probability exceeds this

    def __post_init__(self) -> None:
        if not 0.0 < self.occupancy_threshold < 1.0 or (self.kind != "lfp" and self.occupancy_threshold != 0.5):
            raise ValueError(
                f"agent {self.name!r}: occupancy_threshold must be a probability in (0, 1) for an LFP row and 0.5 "
                f"for the others, got {self.occupancy_threshold}"
            )
        if self.perception_period < 1 or (self.kind not in _DRIVEN_BY_LFP_AGENT and self.perception_period != 1):
            raise ValueError(
                f"agent {self.name!r}: perception_period must be >= 1 for an LFP or prior row and 1 for a reference "
                f"row, got {self.perception_period}"
            )
        if self.kind not in _KINDS:
            raise ValueError(f"agent {self.name!r}: kind must be one of {list(_KINDS)}, got {self.kind!r}")
        if not _NAME.match(self.name):
            raise ValueError(f"agent name {self.name!r}: use letters, digits and . _ + - (it names files)")
        if self.kind == "lfp" and (self.checkpoint is None) == (self.variant is None):
            raise ValueError(f"agent {self.name!r}: an LFP row needs exactly one of a checkpoint or a variant")
        if self.kind == "prior" and (self.checkpoint is None or self.variant is not None):
            raise ValueError(f"agent {self.name!r}: a prior row needs the prior's .npz file as checkpoint")
        if self.checkpoint is not None and not Path(self.checkpoint).is_file():
            raise ValueError(f"agent {self.name!r}: checkpoint {self.checkpoint} does not exist")

    @classmethod
    def from_checkpoint(
        cls,
        text: str,
        device: str = "cpu",
        perception_period: int = 1,
        kind: str = "lfp",
        occupancy_threshold: float = 0.5,
    ) -> AgentSpec:
        """``[NAME=]PATH`` → an LFP row, or with ``kind="prior"`` a prior row (name defaults to
        ``<kind>-<file stem>``). A path that exists as given is taken whole: Lightning's checkpoint names hold
        ``=`` (``epoch=5-step=138.ckpt``)."""
        name, sep, path = text.partition("=")
        if not sep or Path(text).is_file():
            name, path = f"{kind}-{Path(text).stem}", text
        return cls(
            _safe_name(name),
            kind,
            checkpoint=path,
            device=device,
            perception_period=perception_period,
            occupancy_threshold=occupancy_threshold,
        )

    @property
    def description(self) -> str:
        if self.kind == "prior":
            text = f"constant per-slot prior {self.checkpoint}"
        elif self.kind != "lfp":
            return REFERENCE_AGENTS[self.kind]
        else:
            text = f"LFP {self.checkpoint}" if self.checkpoint else f"LFP untrained tiny {self.variant} (speed only)"
        if self.occupancy_threshold != 0.5:
            text = f"{text}, stops for occupancy > {self.occupancy_threshold:g}"
        return text if self.perception_period == 1 else f"{text}, network every {self.perception_period} steps"

    def check_rig(self, rig: SensorRig) -> None:
        """Refuse (``ValueError``) a rig this row's network cannot read, before any route starts."""
        if self.kind != "lfp":
            return
        mismatch = getattr(_network(self), "rig_mismatch", None)
        problem = mismatch(rig) if mismatch is not None else None
        if problem is not None:
            raise ValueError(f"--rig: agent {self.name!r}: {problem}")

    def make_agent(self, rig: SensorRig) -> Any:
        """A fresh agent for one route (as the leaderboard does); networks are loaded once per process."""
        from lfp_lightning.closed_loop.runner.expert import AlwaysBrakeAgent, RouteExpertAgent, SumoPassengerAgent

        if self.kind == "expert":
            return RouteExpertAgent()
        if self.kind == "sumo":
            return SumoPassengerAgent()
        if self.kind == "brake":
            return AlwaysBrakeAgent()
        from lfp_lightning.agents.lfp_agent import LFPAgent
        from lfp_lightning.planning.interpreter import DoubleEdgeInterpreter

        return LFPAgent(
            net=_network(self),
            rig=rig,
            interpreter=DoubleEdgeInterpreter(occupancy_threshold=self.occupancy_threshold),
            device=self.device,
            perception_period=self.perception_period,
        )

    def make_motion(self, vehicle: VehicleModel) -> EgoMotion | None:
        """SUMO's driver for the ``sumo`` row; ``None`` (the runner's vehicle model) for the others."""
        return SumoDriverMotion(vehicle) if self.kind == "sumo" else None


def _safe_name(text: str) -> str:
    cleaned = re.sub(r"[^A-Za-z0-9._+-]+", "-", text).strip("-.") or "lfp"
    return cleaned if _NAME.match(cleaned) else f"lfp-{cleaned}"


_NETWORKS: dict[tuple[str | None, str | None, str, int], Any] = {}


def _network(spec: AgentSpec) -> Any:
    """The row's network, loaded once per process (rows that differ only in their perception period share it)."""
    key = (spec.checkpoint, spec.variant, spec.device, spec.seed)
    if key not in _NETWORKS:
        import torch

        from lfp_lightning.agents.lfp_agent import load_net
        from lfp_lightning.training.baseline import ConstantPrior, ConstantPriorNet
        from lfp_lightning.variants import build

        if spec.kind == "prior":
            _NETWORKS[key] = ConstantPriorNet(ConstantPrior.load(str(spec.checkpoint)))
        elif spec.checkpoint is not None:
            _NETWORKS[key] = load_net(spec.checkpoint, map_location=spec.device)
        else:
            torch.manual_seed(spec.seed)
            _NETWORKS[key] = build(str(spec.variant), "tiny")
    return _NETWORKS[key]


def load_rig(source: str | None) -> SensorRig:
    """The sensor rig of a dataset folder (its ``dataset.json``), a rig JSON file or a checkpoint that stores one
    (``lfp export --rig``); SimTown's default if None."""
    if source is None:
        return SensorRig.default()
    import json

    from lfp_lightning.cli.export import checkpoint_rig
    from lfp_lightning.data.format import read_dataset_info

    path = Path(source)
    if path.is_dir():
        return read_dataset_info(path).rig
    if path.suffix == ".ckpt":
        rig = checkpoint_rig(path)
        if rig is None:
            raise ValueError(f"--rig {source}: the checkpoint stores no sensor rig (see lfp export --rig)")
        return rig
    try:
        return SensorRig.from_json(json.loads(path.read_text()))
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise ValueError(f"--rig {source}: expected a dataset folder or a rig JSON file ({err})") from err


@dataclass(frozen=True)
class EvaluationSetup:
    """Everything a job needs besides its row and route (pickled to workers)."""

    routes: RouteSource
    config: RunnerConfig = field(default_factory=RunnerConfig)
    rig: str | None = None  # dataset folder or rig JSON (``load_rig``)
    record_dir: str | None = None  # one video per (row, route): ``record_dir/<row>/<route>.mp4``


class _ProcessState:
    """Town, routes and runner of one setup, built once per process."""

    def __init__(self, setup: EvaluationSetup) -> None:
        self.town, self.routes, self.skipped, self.trajectories = setup.routes.load_with_trajectories()
        self.rig = load_rig(setup.rig)
        self.runner = ClosedLoopRunner(self.town, rig=self.rig, config=setup.config)
        self._lanes: Any = None

    def lanes(self) -> Any:
        """The town's ``bev.LaneIndex`` for recordings (built on first use)."""
        if self._lanes is None:
            from lfp_lightning.closed_loop.recording.bev import LaneIndex

            self._lanes = LaneIndex(self.town)
        return self._lanes


_STATES: dict[EvaluationSetup, _ProcessState] = {}


def _state(setup: EvaluationSetup) -> _ProcessState:
    if setup not in _STATES:
        _STATES[setup] = _ProcessState(setup)
    return _STATES[setup]


def route_ids(setup: EvaluationSetup) -> list[str]:
    """The ids of the setup's routes (loads them in this process)."""
    return [r.route_id for r in _state(setup).routes]


def skipped_routes(setup: EvaluationSetup) -> dict[str, str]:
    """XML routes of the setup left out because the network does not cover them (id → reason)."""
    return dict(_state(setup).skipped)


def run_job(
    setup: EvaluationSetup, spec: AgentSpec, index: int, on_step: Callable[[int], None] | None = None
) -> RouteScore:
    """Drive route ``index`` of ``setup`` with a fresh agent of row ``spec``; ``on_step(steps)`` after each step."""
    state = _state(setup)
    route = state.routes[index]
    agent = spec.make_agent(state.rig)
    recorder = None
    if setup.record_dir is not None:
        from lfp_lightning.closed_loop.recording.recorder import RecordingAgent

        path = Path(setup.record_dir) / spec.name / f"{route.route_id}.mp4"
        path.parent.mkdir(parents=True, exist_ok=True)
        agent = recorder = RecordingAgent(agent, path, rig=state.rig, lanes=state.lanes())
    progress = (lambda steps, _scorer: on_step(steps)) if on_step is not None else None
    try:
        score = state.runner.run_route(
            route,
            agent,
            index,
            on_step=progress,
            motion=spec.make_motion(state.runner.vehicle),
            trajectory=state.trajectories.get(route.route_id),
        )
    except BaseException:
        if recorder is not None:
            recorder.abort()
        raise
    score.meta["agent"] = spec.name
    if spec.variant is not None:
        score.meta["untrained_variant"] = spec.variant
    return score


# ------------------------------------------------------------------ parallel execution
_PROGRESS: Any = None  # the worker's progress queue


def _init_worker(progress: Any, threads: int, accel_on: bool) -> None:
    """A spawned worker: progress queue, exit with the parent, its share of threads, the parent's opt-in CPU
    kernels (``lfp_lightning.accel``) or not."""
    global _PROGRESS
    _PROGRESS = progress
    from lfp_lightning import accel
    from lfp_lightning.core.worker_lifetime import exit_with_parent

    exit_with_parent()
    accel.enable(accel_on)
    import torch

    torch.set_num_threads(threads)


def _worker_job(setup: EvaluationSetup, spec: AgentSpec, index: int) -> RouteScore:
    key = (spec.name, index)
    _PROGRESS.put(("start", key, 0))

    def report(steps: int) -> None:
        if steps % 10 == 0:
            _PROGRESS.put(("steps", key, steps))

    try:
        return run_job(setup, spec, index, report)
    except BaseException as err:  # SUMO's exceptions do not pickle: send back their type, message and traceback
        trace = "".join(traceback.format_exception(err))
        raise RuntimeError(f"row {spec.name!r}, route {index}: {type(err).__name__}: {err}\n{trace}") from None
    finally:
        _PROGRESS.put(("end", key, 0))


Done = Callable[[AgentSpec, int, RouteScore], None]
Progress = Callable[[str, tuple[str, int], int], None]  # event ("start" | "steps" | "end"), (row, route index), steps


def evaluate(
    setup: EvaluationSetup,
    specs: Sequence[AgentSpec],
    route_count: int,
    workers: int = 1,
    on_done: Done | None = None,
    on_progress: Progress | None = None,
    finished: dict[str, dict[int, RouteScore]] | None = None,
) -> dict[str, list[RouteScore]]:
    """Scores per row name (routes in order); ``on_done`` as each job finishes, ``on_progress`` per step event.

    ``finished`` holds scores of an earlier, interrupted evaluation (row name → route index → score): those jobs
    are not run again."""
    names = [s.name for s in specs]
    if len(set(names)) != len(names):
        raise ValueError(f"agent rows need distinct names, got {names}")
    if workers < 1:
        raise ValueError(f"--workers: expected at least 1, got {workers}")
    results: dict[str, dict[int, RouteScore]] = {s.name: dict((finished or {}).get(s.name, {})) for s in specs}
    jobs = [(spec, index) for spec in specs for index in range(route_count) if index not in results[spec.name]]

    def finish(spec: AgentSpec, index: int, score: RouteScore) -> None:
        results[spec.name][index] = score
        if on_done is not None:
            on_done(spec, index, score)

    if workers == 1:
        for spec, index in jobs:
            key = (spec.name, index)
            if on_progress is not None:
                on_progress("start", key, 0)
            step_cb = (lambda steps, key=key: on_progress("steps", key, steps)) if on_progress is not None else None
            try:
                score = run_job(setup, spec, index, step_cb)
            finally:
                if on_progress is not None:
                    on_progress("end", key, 0)
            finish(spec, index, score)
    else:
        for spec, index, score in _run_in_workers(setup, jobs, workers, on_progress):
            finish(spec, index, score)
    return {name: [scores[i] for i in sorted(scores)] for name, scores in results.items()}


def _run_in_workers(
    setup: EvaluationSetup, jobs: list[tuple[AgentSpec, int]], workers: int, on_progress: Progress | None
) -> Iterator[tuple[AgentSpec, int, RouteScore]]:
    context = mp.get_context("spawn")  # torch and libsumo state must not be forked
    # a plain queue, handed to each worker as it starts: a Manager would be one more process, which outlived a
    # parent killed with SIGKILL (the workers end with their parent, see ``_init_worker``)
    progress = context.Queue()
    threads = max(1, (os.cpu_count() or 1) // workers)
    try:
        with ProcessPoolExecutor(
            workers, mp_context=context, initializer=_init_worker, initargs=(progress, threads, accel.enabled())
        ) as pool:
            pending: dict[Future[RouteScore], tuple[AgentSpec, int]] = {
                pool.submit(_worker_job, setup, spec, index): (spec, index) for spec, index in jobs
            }
            while pending:
                done, _ = wait(list(pending), timeout=0.2, return_when=FIRST_COMPLETED)
                _drain(progress, on_progress)
                for future in done:
                    spec, index = pending.pop(future)
                    yield spec, index, future.result()
            _drain(progress, on_progress)
    finally:
        progress.close()
        progress.join_thread()


def _drain(progress: Any, on_progress: Progress | None) -> None:
    while True:
        try:
            event, key, steps = progress.get_nowait()
        except queue.Empty:
            return
        if on_progress is not None:
            on_progress(event, tuple(key), int(steps))  # type: ignore[arg-type]
