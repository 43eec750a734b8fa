"""Closed-loop runner: an agent drives the ego through SUMO traffic in SimTown, scored by leaderboard-1.0 rules.

Simulation rate: 20 Hz (``vehicle.CONTROL_DT_S`` = SUMO's step length). Each
step:

1. the sensors the agent declared are produced in CARLA format from the
   current scene (``CarlaSensorSuite``; cameras and LiDAR only if asked for);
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
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from lfp_lightning.agents.carla_io import GeoReference, flip_y
from lfp_lightning.closed_loop.carla_sensors import CarlaSensorSuite, EgoKinematics
from lfp_lightning.closed_loop.ego_motion import EgoMotion, KinematicMotion
from lfp_lightning.closed_loop.routes import Route, net_offset, sumo_to_carla
from lfp_lightning.closed_loop.scoring import CollisionKind, ContactEvent, RouteScore, RouteScorer, StepObservation
from lfp_lightning.closed_loop.vehicle import CONTROL_DT_S, VehicleCommand, VehicleModel, VehicleState
from lfp_lightning.data.rig import SensorRig
from lfp_lightning.ego import EGO_SIZE
from lfp_lightning.planning.polyline import cumulative_length, project_to_polyline
from lfp_lightning.simtown.scene import ActorBox, SceneSnapshot
from lfp_lightning.simtown.towns import Town
from lfp_lightning.simtown.traffic import EGO_ID, EgoState, TrafficConfig, TrafficSimulation
from lfp_lightning.simtown.weather import weather_by_name
from lfp_lightning.simtown.world_mesh import LightMount, traffic_light_mounts
from lfp_lightning.structures import Agent

__all__ = ["ClosedLoopRunner", "RunnerConfig", "WorldView", "boxes_overlap"]


def boxes_overlap(a: NDArray[np.float64], b: NDArray[np.float64]) -> bool:
    """Separating-axis test of two convex polygons ``[4, 2]`` (oriented rectangles)."""
    for poly in (a, b):
        edges = np.roll(poly, -1, axis=0) - poly
        for edge in edges:
            axis = np.array([-edge[1], edge[0]])
            pa, pb = a @ axis, b @ axis
            if pa.max() < pb.min() or pb.max() < pa.min():
                return False
    return True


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


@dataclass
class WorldView:
    """Privileged read access for expert agents (``attach_world``): route, actors and light states."""

    route: Route
    api: Any
    offset: tuple[float, float]  # agent world (right-handed CARLA world) = SUMO frame − offset
    actors: list[ActorBox] = field(default_factory=list)
    actor_ids: list[str] = field(default_factory=list)  # SUMO ids, aligned with ``actors``
    lane_kinds: dict[str, str] = field(default_factory=dict)  # lane id -> towns.LaneShape.kind
    ego_arc_m: float = 0.0

    def pedestrian_on_road(self, actor_id: str) -> bool:
        """Whether SUMO walker ``actor_id`` is on a crossing or a car lane, or moving (not standing on a sidewalk
        or walking area, which SUMO lets overlap the kerb corners of car lanes)."""
        kind = self.lane_kinds.get(str(self.api.person.getLaneID(actor_id)), "")
        return kind in ("crossing", "vehicle") or float(self.api.person.getSpeed(actor_id)) > 0.1

    def light_ahead(self, horizon_m: float) -> tuple[str, float]:
        """(SUMO state char, distance m) of the next route stop line within ``horizon_m``; ``("", inf)`` if none."""
        for stop in self.route.stop_lines:
            distance = stop.arc_m - self.ego_arc_m
            if 0.0 <= distance <= horizon_m:
                state = self.api.trafficlight.getRedYellowGreenState(stop.tls_id)
                return (state[stop.link_index] if stop.link_index < len(state) else "o"), distance
        return "", math.inf


class _RouteLanes:
    """KD-tree of the lanes a route may use (centre points with half widths)."""

    def __init__(self, town: Town, route: Route, tolerance: float) -> None:
        net = town.net
        lane_ids: set[str] = set(route.lane_ids())
        for edge_id in route.edges:
            lane_ids.update(ln.getID() for ln in net.getEdge(edge_id).getLanes() if ln.allows("passenger"))
        for a, b in zip(route.edges[:-1], route.edges[1:], strict=True):
            for conn in net.getEdge(a).getOutgoing().get(net.getEdge(b), []):
                via = conn.getViaLaneID()
                while via and via in town.lanes and via not in lane_ids:
                    lane_ids.add(via)
                    outgoing = net.getLane(via).getOutgoing()
                    via = outgoing[0].getViaLaneID() if outgoing else ""
        points, widths = [], []
        for lane_id in sorted(lane_ids):
            if lane_id in town.lanes:
                lane = town.lanes[lane_id]
                points.append(lane.centre[:, :2])
                widths.append(np.full(len(lane.centre), lane.width / 2.0 + tolerance))
        self.tree = cKDTree(np.concatenate(points))
        self.half_width = np.concatenate(widths)

    def contains(self, xy: NDArray[np.float64]) -> bool:
        distances, index = self.tree.query(xy, k=4)
        return bool((np.atleast_1d(distances) <= self.half_width[np.atleast_1d(index)]).any())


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
            from lfp_lightning.simtown.world_mesh import build_static_mesh

            static = build_static_mesh(self.town, seed=self.config.seed)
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

    def _contacts(self, state: VehicleState, actors: list[ActorBox], actor_ids: list[str]) -> tuple[ContactEvent, ...]:
        ego = self._ego_box(state)
        corners = ego.footprint()
        found: list[ContactEvent] = []
        if not actors:
            return ()
        centres = np.array([a.center[:2] for a in actors])
        radii = np.array([0.5 * math.hypot(a.size[0], a.size[1]) for a in actors])
        near = np.linalg.norm(centres - ego.center[:2], axis=1) <= radii + 0.5 * math.hypot(*ego.size[:2])
        for k in np.flatnonzero(near):
            actor = actors[int(k)]
            if boxes_overlap(corners, actor.footprint()):
                kind = CollisionKind.PEDESTRIAN if actor.kind == int(Agent.PEDESTRIAN) else CollisionKind.VEHICLE
                found.append(ContactEvent(actor_ids[int(k)], kind))
        return tuple(found)

    def _insert_ego(self, sim: TrafficSimulation, route: Route, state: VehicleState, motion: EgoMotion) -> None:
        api = sim.raw()
        cx, cy = self.vehicle.centre(state)
        for vid in list(api.vehicle.getIDList()):
            x, y = api.vehicle.getPosition(vid)
            if math.hypot(x - cx, y - cy) < self.config.clear_radius_m:
                _remove_vehicle(api, vid)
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
        needs_scene = bool(suite.check(specs) & {"sensor.camera.rgb", "sensor.lidar.ray_cast"})
        route_arc = cumulative_length(route.points)
        scorer = RouteScorer(route.route_id, route.points, trajectory=trajectory)
        traffic = TrafficConfig(
            step_s=CONTROL_DT_S,
            warmup_s=cfg.warmup_s,
            vehicles_per_lane_km=cfg.vehicles_per_lane_km,
            pedestrians_per_km=cfg.pedestrians_per_km,
        )
        duration = cfg.warmup_s + scorer.timeout_s + 30.0
        sim = TrafficSimulation(self.town, cfg.seed * 1000 + index, self.work_dir / route.route_id, traffic, duration)
        start = route.points[1, :2] - route.points[0, :2]
        yaw = math.atan2(start[1], start[0])
        state = self.vehicle.from_centre(float(route.points[0, 0]), float(route.points[0, 1]), yaw)
        gps_plan, world_plan = self.global_plan(route)
        started = time.perf_counter()
        steps = 0
        with sim:
            if cfg.green_s is not None:
                _retime_lights(sim.raw(), cfg.green_s, cfg.yellow_s)
            sim.advance(cfg.warmup_s)
            self._insert_ego(sim, route, state, motion)
            state = motion.after_step(sim, state)
            api = sim.raw()
            lanes = _RouteLanes(self.town, route, cfg.lane_tolerance_m)
            view = WorldView(route, api, self.offset, lane_kinds={k: v.kind for k, v in self.town.lanes.items()})
            if hasattr(agent, "attach_world"):
                agent.attach_world(view)
            agent.set_global_plan(gps_plan, world_plan)
            t0 = sim.time_s
            prev_yaw, prev_speed = state.yaw, state.speed
            actor_ids, actors = sim.actors_with_ids()
            centre = self.vehicle.centre(state)
            arc = _ego_arc(route, route_arc, centre, 0.0)
            loop_started = time.perf_counter()
            while True:
                view.actors, view.actor_ids, view.ego_arc_m = actors, actor_ids, arc
                snapshot = self._snapshot(sim, state, route) if needs_scene else None
                z = float(np.interp(arc, route_arc, route.points[:, 2]))
                rh = flip_y(sumo_to_carla([centre[0], centre[1]], self.offset))
                kin = EgoKinematics(
                    float(rh[0]),
                    float(rh[1]),
                    z,
                    state.yaw,
                    state.speed,
                    (state.speed - prev_speed) / CONTROL_DT_S,
                    _wrap(state.yaw - prev_yaw) / CONTROL_DT_S,
                )
                input_data = suite.read(specs, steps, snapshot, kin)
                control = agent.run_step(input_data, sim.time_s - t0)
                command = VehicleCommand(float(control.steer), float(control.throttle), float(control.brake))
                prev_yaw, prev_speed = state.yaw, state.speed
                front_before = arc + EGO_SIZE[0] / 2.0
                state = motion.before_step(sim, state, command)
                sim.advance(CONTROL_DT_S)
                state = motion.after_step(sim, state)
                steps += 1
                if cfg.stuck_removal_s is not None and steps % 20 == 0:
                    self._remove_stuck(api, cfg.stuck_removal_s)
                actor_ids, actors = sim.actors_with_ids()
                centre = self.vehicle.centre(state)
                arc = _ego_arc(route, route_arc, centre, arc)
                red = self._red_lights(api, route, front_before, arc + EGO_SIZE[0] / 2.0)
                observation = StepObservation(
                    time_s=sim.time_s - t0,
                    position=(float(centre[0]), float(centre[1])),
                    speed=state.speed,
                    contacts=self._contacts(state, actors, actor_ids),
                    red_lights=red,
                    off_route_lanes=not lanes.contains(np.asarray(centre)),
                )
                ended = scorer.update(observation)
                if on_step is not None:
                    on_step(steps, scorer)
                if ended or (cfg.max_steps is not None and steps >= cfg.max_steps):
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
                "steps": steps,
                "steps_per_second": steps / max(loop_s, 1e-9),  # closed-loop steps only (no SUMO warm-up)
                "town": route.town,
                "final_position": [float(v) for v in self.vehicle.centre(state)],
                "final_speed": state.speed,
            }
        )
        return score

    @staticmethod
    def _remove_stuck(api: Any, limit_s: float) -> None:
        """Remove background vehicles caught in SUMO lane-change or junction deadlocks (never the ego)."""
        for vid in api.vehicle.getIDList():
            if vid == EGO_ID or api.vehicle.getWaitingTime(vid) < limit_s:
                continue
            lights = api.vehicle.getNextTLS(vid)
            if lights and lights[0][3] in "rRyY":
                continue
            _remove_vehicle(api, vid)

    def _snapshot(self, sim: TrafficSimulation, state: VehicleState, route: Route) -> SceneSnapshot:
        cx, cy = self.vehicle.centre(state)
        api = sim.raw()
        z_sumo = float(api.vehicle.getPosition3D(EGO_ID)[2])
        ego = EgoState(cx, cy, state.yaw, state.speed, "", 0.0, route.edges, 0, 0.0, z_sumo)
        return sim.snapshot(ego, self._mounts)

    @staticmethod
    def _red_lights(api: Any, route: Route, before: float, after: float) -> tuple[str, ...]:
        """Route stop lines the ego's front bumper crossed (arc ``before`` → ``after``) while SUMO showed red."""
        crossed = []
        for stop in route.stop_lines:
            if before < stop.arc_m <= after:
                state = api.trafficlight.getRedYellowGreenState(stop.tls_id)
                char = state[stop.link_index] if stop.link_index < len(state) else "o"
                if char in "rR":
                    crossed.append(f"{stop.tls_id}:{stop.link_index}")
        return tuple(crossed)


def _retime_lights(api: Any, green_s: float, yellow_s: float) -> None:
    """Set every signal programme's green phases to ``green_s`` and yellow phases to ``yellow_s`` seconds."""
    for tls in api.trafficlight.getIDList():
        logics = api.trafficlight.getAllProgramLogics(tls)
        if not logics:
            continue
        logic = logics[0]
        phases = []
        for phase in logic.phases:
            state = phase.state
            duration = yellow_s if "y" in state.lower() else green_s if "g" in state.lower() else phase.duration
            phases.append(api.trafficlight.Phase(duration, state, duration, duration))
        api.trafficlight.setProgramLogic(tls, api.trafficlight.Logic(logic.programID, logic.type, 0, phases))


def _remove_vehicle(api: Any, vid: str) -> None:
    if vid in api.vehicle.getAllSubscriptionResults():
        api.vehicle.unsubscribe(vid)
    api.vehicle.remove(vid)


def _ego_arc(route: Route, route_arc: NDArray[np.float64], xy: tuple[float, float], previous: float) -> float:
    """Arc length (m) of the ego's projection on the route (``route_arc``: its cumulative length), searched from
    10 m behind to 30 m ahead of the ``previous`` one."""
    window = (route_arc >= previous - 10.0) & (route_arc <= previous + 30.0)
    idx = np.flatnonzero(window)
    n = len(route_arc)
    lo, hi = max(int(idx[0]) if idx.size else 0, 0), min(int(idx[-1]) + 2 if idx.size else n, n)
    if hi - lo < 2:
        lo, hi = max(0, n - 2), n
    _, s = project_to_polyline(np.asarray([xy]), route.points[lo:hi])
    return float(route_arc[lo] + s[0])


def _wrap(angle: float) -> float:
    return math.atan2(math.sin(angle), math.cos(angle))
