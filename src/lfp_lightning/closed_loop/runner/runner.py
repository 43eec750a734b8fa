"""Closed-loop runner: an agent drives the ego through SUMO traffic in SimTown, scored by leaderboard-1.0 rules.

Simulation rate: 20 Hz (``vehicle.CONTROL_DT_S`` = SUMO's step length). Each
step:

1. the sensors the agent declared are produced in CARLA format from the
   current scene (``CarlaSensorSuite``; cameras and LiDAR only if asked for,
   and only on the steps an agent with ``wants_perception()`` says it reads
   them: ``LFPAgent(perception_period=N)`` runs its network every N steps);
2. ``agent.run_step(input_data, t)`` returns steer / throttle / brake;
3. the ego moves one step (``ego_motion``): by default (``KinematicMotion``)
   its ``VehicleModel`` (kinematic bicycle with actuator limits) advances under
   the agent's controls and the ego is placed in SUMO with
   ``vehicle.moveToXY(..., keepRoute=2)`` (its front bumper, SUMO's reference
   point), so SUMO maps it onto the nearest lane and the background traffic
   (``simtown.traffic.TrafficSimulation``: random trips and walks) follows,
   yields to and brakes for it; with ``SumoDriverMotion`` SUMO's own driver
   moves it instead (the SUMO-expert reference). Then SUMO steps once;
4. the world is checked for the scorer (``scoring.RouteScorer``): contacts of
   the ego's footprint with vehicle and pedestrian footprints (separating-axis
   test on oriented rectangles), red lights (the ego's front bumper crosses a
   route stop line while SUMO shows red for that link), and whether the ego's
   centre is on a lane the route allows (every passenger lane of the route's
   edges and the junction lanes between them — same direction only).

What it does **not** model (honest limits): no static-object collisions
(buildings, poles, parked props are not tested: ``collisions_layout`` never
fires); no stop signs (SUMO towns have none); SUMO background vehicles can
still run into the ego from behind when it brakes harder than SUMO's driver
model expects (that counts as a collision, as in CARLA); pedestrians are SUMO
walkers on sidewalks and crossings only; the ego's physics is kinematic
(no tyre slip, no suspension, no pitch on slopes). SUMO's random trips
sometimes deadlock (a vehicle waiting forever for a lane change); background
vehicles that have stood still for ``stuck_removal_s`` without a red light
ahead are removed, as SUMO's own teleporting would do after 120 s. SUMO's
default signal plans (31 s greens, cycles of up to ~90 s) would often make a
0.8 s/m time budget unreachable; the runner retimes every green phase to
``green_s`` (10 s) and yellow to ``yellow_s`` (3 s), CARLA's default
light timings.

Agents: anything with ``sensors()``, ``set_global_plan(gps, world)``,
``run_step(input_data, timestamp)`` returning an object with ``steer``,
``throttle``, ``brake``, and optionally ``setup`` / ``destroy``. An agent with
``attach_world(view)`` also gets a ``WorldView`` (privileged: the expert).
"""

from __future__ import annotations

import math
import shutil
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lfp_lightning.agents.carla_io import GeoReference, flip_y
from lfp_lightning.closed_loop.carla.carla_frame import net_offset, sumo_to_carla
from lfp_lightning.closed_loop.carla.carla_sensors import CarlaSensorSuite, EgoKinematics
from lfp_lightning.closed_loop.routes.route_types import Route
from lfp_lightning.closed_loop.runner.ego_motion import EgoMotion, KinematicMotion
from lfp_lightning.closed_loop.runner.sumo_upkeep import remove_stuck, remove_vehicle, retime_lights
from lfp_lightning.closed_loop.runner.world_checks import (
    RouteLanes,
    boxes_overlap,
    contacts,
    ego_arc,
    red_lights_crossed,
)
from lfp_lightning.closed_loop.runner.world_view import WorldView
from lfp_lightning.closed_loop.scoring.score_types import RouteScore, StepObservation
from lfp_lightning.closed_loop.scoring.scoring import RouteScorer
from lfp_lightning.core.ego import EGO_SIZE
from lfp_lightning.core.label_classes import Agent
from lfp_lightning.core.polyline import cumulative_length
from lfp_lightning.data.rig import SensorRig
from lfp_lightning.planning.vehicle import CONTROL_DT_S, VehicleControl, VehicleModel, VehicleState
from lfp_lightning.simtown.scene import ActorBox, SceneSnapshot
from lfp_lightning.simtown.towns import Town
from lfp_lightning.simtown.traffic import EGO_ID, EgoState, TrafficConfig, TrafficSimulation
from lfp_lightning.simtown.weather import weather_by_name
from lfp_lightning.simtown.world_mesh import LightMount, traffic_light_mounts

__all__ = ["SCENE_SENSOR_TYPES", "ClosedLoopRunner", "RunnerConfig", "WorldView", "boxes_overlap"]

SCENE_SENSOR_TYPES = frozenset({"sensor.camera.rgb", "sensor.lidar.ray_cast"})  # rendered from the scene


@dataclass(frozen=True)
class RunnerConfig:
    """Simulation settings of a closed-loop run."""

    seed: int = 0
    weather: str = "ClearNoon"
    warmup_s: float = 20.0  # background traffic runs this long before the ego enters
    vehicles_per_lane_km: float = 10.0
    pedestrians_per_km: float = 6.0
    clear_radius_m: float = 12.0  # background vehicles this close to the ego's start are removed
    max_steps: int | None = None  # stop early (tests, benchmarks); the route is then scored as it stands
    lane_tolerance_m: float = 0.3  # extra half-width when testing "on a route lane"
    green_s: float | None = 10.0  # CARLA-like light timings: every green phase lasts this long (None: SUMO's)
    yellow_s: float = 3.0
    stuck_removal_s: float | None = 15.0  # remove background vehicles standing this long, not queued at a red light

    def __post_init__(self) -> None:
        if self.max_steps is not None and self.max_steps <= 0:
            raise ValueError(f"max_steps: must be > 0 steps (or None for no limit), got {self.max_steps}")
        densities = {"vehicles_per_lane_km": self.vehicles_per_lane_km, "pedestrians_per_km": self.pedestrians_per_km}
        for name, value in densities.items():
            if not (math.isfinite(value) and 0 <= value <= 1000):
                raise ValueError(f"{name}: must lie in [0, 1000], got {value}")
        if not (math.isfinite(self.warmup_s) and self.warmup_s >= 0):
            raise ValueError(f"warmup_s: must be >= 0 s, got {self.warmup_s}")
        weather_by_name(self.weather)  # an unknown preset is refused before any route starts


@dataclass
class _RouteLoop:
    """One route's closed loop once the ego is in SUMO: what every step reads, and the ego state it updates."""

    route: Route
    route_arc: NDArray[np.float64]  # cumulative length of ``route.points`` (m)
    sim: TrafficSimulation
    agent: Any
    motion: EgoMotion
    suite: CarlaSensorSuite
    specs: list[dict[str, Any]]
    needs_scene: bool  # cameras or LiDAR asked for: a scene snapshot is rendered each step
    view: WorldView
    lanes: RouteLanes
    scorer: RouteScorer
    t0: float  # SUMO time (s) of the first closed-loop step
    state: VehicleState
    prev_yaw: float
    prev_speed: float
    actor_ids: list[str]
    actors: list[ActorBox]
    centre: tuple[float, float]
    arc: float  # the ego's arc length along the route (m)
    steps: int = 0

    @property
    def api(self) -> Any:
        return self.sim.raw()


class ClosedLoopRunner:
    """Drive routes of one town with an agent (see module docstring).

    Args:
        town: the SimTown town (its SUMO network).
        rig: the sensor rig (cameras and LiDAR are built lazily, only if an agent asks for them).
        vehicle: the ego's vehicle model.
        config: simulation settings.
        work_dir: SUMO demand files (a temporary folder by default).
    """

    def __init__(
        self,
        town: Town,
        rig: SensorRig | None = None,
        vehicle: VehicleModel | None = None,
        config: RunnerConfig | None = None,
        work_dir: str | Path | None = None,
    ) -> None:
        self.town = town
        self.rig = rig or SensorRig.default()
        self.vehicle = vehicle or VehicleModel()
        self.config = config or RunnerConfig()
        # a temporary folder is removed with the runner (and each route's files after its route); a given one is kept
        self._temp = tempfile.TemporaryDirectory(prefix="lfp-closed-loop-") if work_dir is None else None
        self.work_dir = Path(work_dir) if work_dir is not None else Path(self._temp.name)  # type: ignore[union-attr]
        self.offset = net_offset(town)
        self.geo = GeoReference()
        self._mounts: list[LightMount] = traffic_light_mounts(town)
        self._cameras: Any = None
        self._lidar: Any = None

    # ---------------------------------------------------------------- sensors
    def _sensor_suite(self, types: set[str]) -> CarlaSensorSuite:
        static = None
        if ("sensor.camera.rgb" in types and self._cameras is None) or (
            "sensor.lidar.ray_cast" in types and self._lidar is None
        ):
            from lfp_lightning.simtown.mesh_store import static_mesh

            static = static_mesh(self.town, seed=self.config.seed)
        if "sensor.camera.rgb" in types and self._cameras is None:
            from lfp_lightning.simtown.camera import CameraRenderer

            self._cameras = CameraRenderer(static, self.rig)  # type: ignore[arg-type]
        if "sensor.lidar.ray_cast" in types and self._lidar is None:
            from lfp_lightning.simtown.lidar import LidarSimulator

            self._lidar = LidarSimulator(static, self.rig.lidar)  # type: ignore[arg-type]
        return CarlaSensorSuite(
            self.rig, self._cameras, self._lidar, weather_by_name(self.config.weather), self.geo, self.config.seed
        )

    def close(self) -> None:
        """Release the renderer (and the temporary SUMO folder, if the runner made it)."""
        if self._cameras is not None:
            self._cameras.close()
            self._cameras = None
        if self._temp is not None:
            self._temp.cleanup()
            self._temp = None

    # ---------------------------------------------------------------- helpers
    def global_plan(self, route: Route) -> tuple[list[tuple[dict[str, float], int]], list[tuple[NDArray, int]]]:
        """Leaderboard-style global plan: GNSS dicts and CARLA world points (road option 4 = LANEFOLLOW)."""
        carla = sumo_to_carla(route.points, self.offset)
        gps = []
        for x, y, z in carla:
            lat, lon, alt = self.geo.to_gnss(float(x), float(y), float(z))
            gps.append(({"lat": lat, "lon": lon, "z": alt}, 4))
        return gps, [(p, 4) for p in carla]

    def _ego_box(self, state: VehicleState) -> ActorBox:
        cx, cy = self.vehicle.centre(state)
        centre = np.array([cx, cy, EGO_SIZE[2] / 2])
        return ActorBox(int(Agent.VEHICLE), centre, state.yaw, np.array(EGO_SIZE), (255, 255, 255))

    def _insert_ego(self, sim: TrafficSimulation, route: Route, state: VehicleState, motion: EgoMotion) -> None:
        api = sim.raw()
        cx, cy = self.vehicle.centre(state)
        for vid in list(api.vehicle.getIDList()):
            x, y = api.vehicle.getPosition(vid)
            if math.hypot(x - cx, y - cy) < self.config.clear_radius_m:
                remove_vehicle(api, vid)
        route_name = f"lfp_{route.route_id}"
        api.route.add(route_name, list(route.edges))
        first_lane = self.town.lanes[route.segments[0].lane_id]
        api.vehicle.add(
            EGO_ID,
            route_name,
            typeID="ego_type",
            depart="now",
            departLane=str(first_lane.index) if not first_lane.internal else "best",
            departPos=f"{max(route.start_pos_m, 0.0):.2f}",
            departSpeed="0",
        )
        motion.configure(sim, state)
        sim.advance(CONTROL_DT_S)
        if EGO_ID not in api.vehicle.getIDList():
            raise RuntimeError(f"route {route.route_id!r}: SUMO did not insert the ego vehicle")

    # ---------------------------------------------------------------- main loop
    def run_route(
        self,
        route: Route,
        agent: Any,
        index: int = 0,
        on_step: Callable[[int, RouteScorer], None] | None = None,
        motion: EgoMotion | None = None,
        trajectory: NDArray[np.float64] | None = None,
    ) -> RouteScore:
        """Drive ``route`` with ``agent`` until the scorer ends it (or ``config.max_steps``); return its score.

        ``motion`` moves the ego (``ego_motion``): the agent's controls through the vehicle model by default,
        or SUMO's own driver (``SumoDriverMotion``). ``index`` seeds the route's traffic
        (``config.seed * 1000 + index``), so a route's run does not depend on which routes ran before it.
        ``trajectory`` ``[W, 3]`` (SUMO frame): the waypoints the route was built from (a leaderboard XML route's),
        whose length the score records as ``route_length_m``; default: the dense route.
        """
        cfg = self.config
        motion = motion or KinematicMotion(self.vehicle)
        specs = list(agent.sensors())
        suite = self._sensor_suite(set(t for t in (s.get("type") for s in specs) if t))
        needs_scene = bool(suite.check(specs) & SCENE_SENSOR_TYPES)
        scorer = RouteScorer(route.route_id, route.points, trajectory=trajectory)
        sim = self._traffic(route, index, scorer.timeout_s)
        start = route.points[1, :2] - route.points[0, :2]
        yaw = math.atan2(start[1], start[0])
        state = self.vehicle.from_centre(float(route.points[0, 0]), float(route.points[0, 1]), yaw)
        started = time.perf_counter()
        with sim:
            loop = self._start_loop(sim, route, state, motion, agent, suite, specs, needs_scene, scorer)
            loop_started = time.perf_counter()
            while True:
                ended = self._step(loop)
                if on_step is not None:
                    on_step(loop.steps, scorer)
                if ended or (cfg.max_steps is not None and loop.steps >= cfg.max_steps):
                    break
            loop_s = time.perf_counter() - loop_started
        if self._temp is not None:
            shutil.rmtree(self.work_dir / route.route_id, ignore_errors=True)
        if hasattr(agent, "destroy"):
            agent.destroy()
        wall = time.perf_counter() - started
        score = scorer.finish()
        score.meta.update(
            {
                "duration_system": wall,
                "steps": loop.steps,
                "steps_per_second": loop.steps / max(loop_s, 1e-9),  # closed-loop steps only (no SUMO warm-up)
                "town": route.town,
                "final_position": [float(v) for v in self.vehicle.centre(loop.state)],
                "final_speed": loop.state.speed,
            }
        )
        return score

    def _traffic(self, route: Route, index: int, timeout_s: float) -> TrafficSimulation:
        """The route's SUMO traffic, seeded ``config.seed * 1000 + index``, long enough for warm-up and timeout."""
        cfg = self.config
        traffic = TrafficConfig(
            step_s=CONTROL_DT_S,
            warmup_s=cfg.warmup_s,
            vehicles_per_lane_km=cfg.vehicles_per_lane_km,
            pedestrians_per_km=cfg.pedestrians_per_km,
        )
        duration = cfg.warmup_s + timeout_s + 30.0
        return TrafficSimulation(self.town, cfg.seed * 1000 + index, self.work_dir / route.route_id, traffic, duration)

    def _start_loop(
        self,
        sim: TrafficSimulation,
        route: Route,
        state: VehicleState,
        motion: EgoMotion,
        agent: Any,
        suite: CarlaSensorSuite,
        specs: list[dict[str, Any]],
        needs_scene: bool,
        scorer: RouteScorer,
    ) -> _RouteLoop:
        """Warm the traffic up, insert the ego at ``state``, hand the agent its world view and global plan."""
        cfg = self.config
        gps_plan, world_plan = self.global_plan(route)
        if cfg.green_s is not None:
            retime_lights(sim.raw(), cfg.green_s, cfg.yellow_s)
        sim.advance(cfg.warmup_s)
        self._insert_ego(sim, route, state, motion)
        state = motion.after_step(sim, state)
        lanes = RouteLanes(self.town, route, cfg.lane_tolerance_m)
        view = WorldView(route, sim.raw(), self.offset, lane_kinds={k: v.kind for k, v in self.town.lanes.items()})
        if hasattr(agent, "attach_world"):
            agent.attach_world(view)
        agent.set_global_plan(gps_plan, world_plan)
        actor_ids, actors = sim.actors_with_ids()
        centre = self.vehicle.centre(state)
        route_arc = cumulative_length(route.points)
        return _RouteLoop(
            route=route,
            route_arc=route_arc,
            sim=sim,
            agent=agent,
            motion=motion,
            suite=suite,
            specs=specs,
            needs_scene=needs_scene,
            view=view,
            lanes=lanes,
            scorer=scorer,
            t0=sim.time_s,
            state=state,
            prev_yaw=state.yaw,
            prev_speed=state.speed,
            actor_ids=actor_ids,
            actors=actors,
            centre=centre,
            arc=ego_arc(route, route_arc, centre, 0.0),
        )

    def _step(self, loop: _RouteLoop) -> bool:
        """One 20 Hz step: sense, let the agent act, move the ego and SUMO, score; whether the scorer ended it."""
        command = self._act(loop)
        loop.prev_yaw, loop.prev_speed = loop.state.yaw, loop.state.speed
        front_before = loop.arc + EGO_SIZE[0] / 2.0
        loop.state = loop.motion.before_step(loop.sim, loop.state, command)
        loop.sim.advance(CONTROL_DT_S)
        loop.state = loop.motion.after_step(loop.sim, loop.state)
        loop.steps += 1
        if self.config.stuck_removal_s is not None and loop.steps % 20 == 0:
            remove_stuck(loop.api, self.config.stuck_removal_s)
        loop.actor_ids, loop.actors = loop.sim.actors_with_ids()
        loop.centre = self.vehicle.centre(loop.state)
        loop.arc = ego_arc(loop.route, loop.route_arc, loop.centre, loop.arc)
        red = red_lights_crossed(loop.api, loop.route, front_before, loop.arc + EGO_SIZE[0] / 2.0)
        observation = StepObservation(
            time_s=loop.sim.time_s - loop.t0,
            position=(float(loop.centre[0]), float(loop.centre[1])),
            speed=loop.state.speed,
            contacts=contacts(self._ego_box(loop.state), loop.actors, loop.actor_ids),
            red_lights=red,
            off_route_lanes=not loop.lanes.contains(np.asarray(loop.centre)),
        )
        return loop.scorer.update(observation)

    def _act(self, loop: _RouteLoop) -> VehicleControl:
        """The agent's command for the current state: its sensors (CARLA format) and ego kinematics first."""
        state = loop.state
        loop.view.actors, loop.view.actor_ids, loop.view.ego_arc_m = loop.actors, loop.actor_ids, loop.arc
        perceive = bool(getattr(loop.agent, "wants_perception", lambda: True)())
        specs = loop.specs if perceive else [s for s in loop.specs if s.get("type") not in SCENE_SENSOR_TYPES]
        snapshot = self._snapshot(loop.sim, state, loop.route) if loop.needs_scene and perceive else None
        z = float(np.interp(loop.arc, loop.route_arc, loop.route.points[:, 2]))
        rh = flip_y(sumo_to_carla([loop.centre[0], loop.centre[1]], self.offset))
        kin = EgoKinematics(
            float(rh[0]),
            float(rh[1]),
            z,
            state.yaw,
            state.speed,
            (state.speed - loop.prev_speed) / CONTROL_DT_S,
            _wrap(state.yaw - loop.prev_yaw) / CONTROL_DT_S,
        )
        input_data = loop.suite.read(specs, loop.steps, snapshot, kin)
        control = loop.agent.run_step(input_data, loop.sim.time_s - loop.t0)
        return VehicleControl(float(control.steer), float(control.throttle), float(control.brake))

    def _snapshot(self, sim: TrafficSimulation, state: VehicleState, route: Route) -> SceneSnapshot:
        cx, cy = self.vehicle.centre(state)
        api = sim.raw()
        z_sumo = float(api.vehicle.getPosition3D(EGO_ID)[2])
        ego = EgoState(cx, cy, state.yaw, state.speed, "", 0.0, route.edges, 0, 0.0, z_sumo)
        return sim.snapshot(ego, self._mounts)


def _wrap(angle: float) -> float:
    return math.atan2(math.sin(angle), math.cos(angle))
