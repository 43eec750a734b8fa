"""SUMO traffic of a SimTown route: background vehicles, pedestrians and the expert ego.

The simulation runs in SUMO through ``libsumo`` (one simulation per process;
``traci`` is used when libsumo is missing). Demand is random SUMO trips and
walks between random edges (SUMO routes them itself), drawn from the route's
seed; SUMO's own ``--seed`` fixes its driver randomness, so a seed gives the
same traffic every time. The ego is a SUMO vehicle with a perfect driver
(``sigma=0``): SUMO's car-following and junction model is the expert that
obeys lights, yields and keeps distance. When less than ``min_route_ahead_m``
of its route remains, the route is extended towards a new random destination,
so a route can be sampled for as many frames as asked.

Positions are lifted onto the terrain (``Town.lift``) when turned into a
``scene.SceneSnapshot``; SUMO itself runs in the plane.
"""

from __future__ import annotations

import contextlib
import math
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol
from xml.sax.saxutils import quoteattr

import numpy as np

from lfp_lightning.core.ego import EGO_SIZE
from lfp_lightning.core.label_classes import Agent, Signal
from lfp_lightning.simtown.scene import ActorBox, LightHead, SceneSnapshot, pose_matrix
from lfp_lightning.simtown.sumo_tools import sumo_binary
from lfp_lightning.simtown.towns import Town
from lfp_lightning.simtown.world_mesh import LightMount

try:
    import libsumo as sumo_api
except ImportError:  # pragma: no cover - traci is the slow fallback
    import traci as sumo_api

__all__ = [
    "EGO_ID",
    "EgoState",
    "PolledPoses",
    "PoseReader",
    "SubscribedPoses",
    "TrafficConfig",
    "TrafficSimulation",
    "signal_from_state",
]

EGO_ID = "ego"
VEHICLE_TYPES = (  # id, length, width, height, probability
    ("car", 4.5, 1.8, 1.5, 0.55),
    ("suv", 4.8, 1.95, 1.75, 0.25),
    ("van", 5.3, 2.05, 2.3, 0.12),
    ("truck", 8.0, 2.45, 3.3, 0.08),
)
PALETTE = ((200, 30, 30), (30, 60, 170), (230, 230, 230), (25, 25, 25), (140, 140, 145), (200, 160, 30), (40, 120, 60))
PED_PALETTE = ((180, 60, 60), (60, 80, 160), (70, 70, 70), (200, 180, 120), (90, 140, 90))
_POS3D = sumo_api.constants.VAR_POSITION3D
_ANGLE = sumo_api.constants.VAR_ANGLE
_POSE_VARS = (_POS3D, _ANGLE)
Pose = tuple[str, tuple[float, float, float], float]  # SUMO id, position (x, y, z; front bumper for vehicles), angle
Near = Callable[[float, float], bool]  # whether an actor at planar (x, y) is wanted


class PoseReader(Protocol):
    """How ``TrafficSimulation`` reads actor poses: ``SubscribedPoses`` or ``PolledPoses``."""

    def after_step(self) -> None:
        """Called after every SUMO step."""

    def read(self, domain: Any, near: Near | None = None) -> list[Pose]:
        """Poses of ``domain`` (``vehicle`` or ``person``) sorted by id, only those ``near`` admits if given."""


class SubscribedPoses:
    """Actor poses by subscription: every vehicle and person is subscribed to its position and angle when it
    departs, SUMO computes them after every step, and they are read in one call.

    For a caller that reads poses every step (the closed loop). A vehicle removed by TraCI in a step stays in
    that step's results (so in the actors) until the next step; unsubscribe it first (libsumo refuses a
    subscribed vehicle that is gone).
    """

    def after_step(self) -> None:
        for vid in sumo_api.simulation.getDepartedIDList():
            sumo_api.vehicle.subscribe(vid, _POSE_VARS)
        for pid in sumo_api.simulation.getDepartedPersonIDList():
            sumo_api.person.subscribe(pid, _POSE_VARS)

    def read(self, domain: Any, near: Near | None = None) -> list[Pose]:
        results = domain.getAllSubscriptionResults()
        poses = [(i, results[i][_POS3D], results[i][_ANGLE]) for i in sorted(results)]
        return poses if near is None else [pose for pose in poses if near(pose[1][0], pose[1][1])]


class PolledPoses:
    """Actor poses read by getters when asked, for the actors SUMO has on the road (``getIDList``).

    For a caller that reads poses once in several steps (dataset generation, once in five): a subscription
    costs SUMO about 0.2 ms of each 0.7 ms step with ~280 actors in ``town_eval``, read or not. The actors
    are the subscribed ones within any radius: a vehicle being teleported is off the road, and its subscribed
    position is SUMO's invalid value.
    """

    def after_step(self) -> None:
        pass

    def read(self, domain: Any, near: Near | None = None) -> list[Pose]:
        poses = []
        for actor_id in sorted(domain.getIDList()):
            position = domain.getPosition3D(actor_id)
            if near is None or near(position[0], position[1]):  # the angle only of the actors kept
                poses.append((actor_id, position, domain.getAngle(actor_id)))
        return poses


def signal_from_state(char: str) -> Signal:
    """SUMO link state character → ``Signal`` (``G g``: green, ``y Y u``: yellow, ``r R s``: red, else none)."""
    if char in "Gg":
        return Signal.GREEN
    if char in "yYu":
        return Signal.YELLOW
    if char in "rRs":
        return Signal.RED
    return Signal.NONE


@dataclass(frozen=True)
class TrafficConfig:
    """Demand and stepping of one route's simulation."""

    step_s: float = 0.1  # SUMO step length
    warmup_s: float = 40.0  # traffic runs this long before the ego enters
    vehicles_per_lane_km: float = 6.0  # sets the insertion rate (SUMO queues make the active count higher)
    pedestrians_per_km: float = 4.0  # per km of sidewalk
    vehicle_trip_s: float | None = None  # mean trip duration (sets the insertion rate); None: from the town size
    pedestrian_trip_s: float | None = None
    min_route_ahead_m: float = 250.0  # the ego's route is extended below this
    signal_range_m: float = 45.0  # a light further ahead than this does not govern the ego yet
    actor_radius_m: float = 160.0  # snapshots keep actors this close to the ego (the cameras' far plane)


@dataclass
class EgoState:
    """The ego as SUMO sees it (world frame, planar position of the footprint centre)."""

    x: float
    y: float
    yaw: float  # radians CCW from +x
    speed: float  # m/s
    lane_id: str
    lane_pos: float  # metres along the lane (SUMO lane position of the front bumper)
    route: tuple[str, ...]
    route_index: int
    odometer: float  # metres driven since insertion
    z_sumo: float = 0.0


@dataclass
class TrafficSimulation:
    """A running SUMO simulation of one town (use as a context manager)."""

    town: Town
    seed: int
    work_dir: Path
    config: TrafficConfig = field(default_factory=TrafficConfig)
    duration_s: float = 600.0
    poses: PoseReader = field(default_factory=SubscribedPoses)  # how actor poses are read
    _rng: np.random.Generator = field(init=False, repr=False)
    _started: bool = field(default=False, init=False)
    _ego_route_counter: int = field(default=0, init=False)
    _sizes: dict[str, tuple[float, float, float]] = field(default_factory=dict, init=False, repr=False)

    def __post_init__(self) -> None:
        self._rng = np.random.default_rng([self.seed, 0x5EED])
        self._vehicle_edges = sorted(
            {
                lane.edge_id
                for lane in self.town.vehicle_lanes()
                if not lane.internal and self.town.net.getEdge(lane.edge_id).allows("passenger")
            }
        )
        self._walk_edges = sorted(
            {lane.edge_id for lane in self.town.lanes.values() if lane.kind == "sidewalk" and not lane.internal}
        )
        if not self._vehicle_edges:
            raise ValueError(f"town {self.town.name!r}: the network has no edges that allow passenger cars")

    # ---------------------------------------------------------------- demand
    def _demand_xml(self) -> str:
        rng = self._rng
        lane_km = sum(lane.arc[-1] for lane in self.town.vehicle_lanes() if not lane.internal) / 1000.0
        walk_km = sum(lane.arc[-1] for lane in self.town.lanes.values() if lane.kind == "sidewalk") / 1000.0
        cfg = self.config
        items: list[tuple[float, str]] = []
        x0, y0, x1, y1 = self.town.bounds()
        crossing_m = 0.5 * math.hypot(x1 - x0, y1 - y0)  # typical distance between two random edges
        vehicle_trip_s = cfg.vehicle_trip_s or 30.0 + crossing_m / 6.0
        pedestrian_trip_s = cfg.pedestrian_trip_s or crossing_m / 1.2
        n_veh = round(cfg.vehicles_per_lane_km * lane_km * (1 + self.duration_s / vehicle_trip_s))
        initial = round(cfg.vehicles_per_lane_km * lane_km)
        edges = self._vehicle_edges
        for k in range(n_veh):
            depart = rng.uniform(0, 5.0) if k < initial else rng.uniform(0, self.duration_s)
            a, b = rng.choice(len(edges), 2, replace=len(edges) < 2)
            items.append(
                (
                    depart,
                    f'<trip id="v{k}" type="traffic" depart="{depart:.1f}" from={quoteattr(edges[a])}'
                    f' to={quoteattr(edges[b])} departLane="random" departPos="random" departSpeed="max"/>',
                )
            )
        if self._walk_edges:
            walks = self._walk_edges
            n_ped = round(cfg.pedestrians_per_km * walk_km * (1 + self.duration_s / pedestrian_trip_s))
            initial_ped = round(cfg.pedestrians_per_km * walk_km)
            for k in range(n_ped):
                depart = rng.uniform(0, 5.0) if k < initial_ped else rng.uniform(0, self.duration_s)
                a, b = rng.choice(len(walks), 2, replace=len(walks) < 2)
                items.append(
                    (
                        depart,
                        f'<person id="p{k}" type="walker" depart="{depart:.1f}" departPos="random">'
                        f"<walk from={quoteattr(walks[a])} to={quoteattr(walks[b])}/></person>",
                    )
                )
        items.sort(key=lambda item: item[0])
        vtypes = [
            f'<vType id="{name}" vClass="passenger" length="{length}" width="{width}" height="{height}"'
            f' probability="{p}" speedFactor="normc(1.0,0.1,0.7,1.3)"/>'
            for name, length, width, height, p in VEHICLE_TYPES
        ]
        length, width, height = EGO_SIZE
        return "\n".join(
            [
                "<routes>",
                '<vTypeDistribution id="traffic">',
                *vtypes,
                "</vTypeDistribution>",
                f'<vType id="ego_type" vClass="passenger" length="{length}" width="{width}" height="{height}"'
                ' sigma="0" speedFactor="1.0" minGap="2.5"/>',
                '<vType id="walker" vClass="pedestrian" width="0.5" length="0.3" height="1.75"/>',
                *(text for _, text in items),
                "</routes>",
            ]
        )

    # ---------------------------------------------------------------- lifecycle
    def start(self) -> TrafficSimulation:
        if self._started:
            raise RuntimeError("TrafficSimulation.start: already started")
        self.work_dir.mkdir(parents=True, exist_ok=True)
        demand = self.work_dir / "demand.rou.xml"
        demand.write_text(self._demand_xml())
        cmd = [
            str(sumo_binary("sumo")),
            "--net-file",
            str(self.town.net_file),
            "--route-files",
            str(demand),
            "--step-length",
            f"{self.config.step_s}",
            "--seed",
            str(self.seed % (2**31 - 1)),
            "--ignore-route-errors",
            "--no-step-log",
            "--no-warnings",
            "--time-to-teleport",
            "90",
            "--ignore-junction-blocker",
            "20",
            "--collision.action",
            "warn",
            "--end",
            f"{self.duration_s + 3600:.0f}",
        ]
        sumo_api.start(cmd)
        self._started = True
        return self

    def close(self) -> None:
        if self._started:
            sumo_api.close()
            self._started = False

    def __enter__(self) -> TrafficSimulation:
        return self.start() if not self._started else self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _step(self) -> None:
        """One SUMO step (and what ``poses`` does after one)."""
        sumo_api.simulationStep()
        self.poses.after_step()

    @property
    def time_s(self) -> float:
        return float(sumo_api.simulation.getTime())

    def advance(self, seconds: float) -> None:
        """Run SUMO for ``seconds`` (whole steps), extending the ego's route as needed."""
        steps = round(seconds / self.config.step_s)
        for _ in range(steps):
            self._step()
        if self.ego_present():
            self._extend_ego_route()

    # ---------------------------------------------------------------- ego
    def _random_route(self, from_edge: str, min_length: float) -> list[str] | None:
        for _ in range(30):
            to_edge = self._vehicle_edges[int(self._rng.integers(len(self._vehicle_edges)))]
            if to_edge == from_edge:
                continue
            stage = sumo_api.simulation.findRoute(from_edge, to_edge, vType="ego_type")
            edges = list(stage.edges)
            if edges and stage.length >= min_length:
                return edges
        return None

    def add_ego(self, max_wait_s: float = 60.0) -> None:
        """Insert the ego on a random route and run until SUMO has placed it on the road."""
        for _attempt in range(20):
            start = self._vehicle_edges[int(self._rng.integers(len(self._vehicle_edges)))]
            edges = self._random_route(start, self.config.min_route_ahead_m)
            if edges is None:
                continue
            route_id = f"ego_route_{self._ego_route_counter}"
            self._ego_route_counter += 1
            sumo_api.route.add(route_id, edges)
            length = self.town.net.getEdge(start).getLength()
            pos = float(self._rng.uniform(0.2, 0.6) * length)
            sumo_api.vehicle.add(
                EGO_ID,
                route_id,
                typeID="ego_type",
                depart="now",
                departLane="best",
                departPos=f"{pos:.2f}",
                departSpeed="0",
            )
            sumo_api.vehicle.setColor(EGO_ID, (255, 255, 255, 255))
            waited = 0.0
            while waited < max_wait_s:
                self._step()
                waited += self.config.step_s
                if self.ego_present():
                    return
            sumo_api.vehicle.remove(EGO_ID)
            self._step()
        raise RuntimeError(f"town {self.town.name!r}: could not insert the ego vehicle after 20 attempts")

    def ego_present(self) -> bool:
        return EGO_ID in sumo_api.vehicle.getIDList()

    def _extend_ego_route(self) -> None:
        route = list(sumo_api.vehicle.getRoute(EGO_ID))
        index = int(sumo_api.vehicle.getRouteIndex(EGO_ID))
        if index < 0:
            return
        ahead = sum(self.town.net.getEdge(e).getLength() for e in route[index + 1 :])
        if ahead >= self.config.min_route_ahead_m:
            return
        extension = self._random_route(route[-1], self.config.min_route_ahead_m)
        if extension is not None:
            # SUMO refuses while the ego is on a junction lane leading elsewhere: it is tried again next step
            with contextlib.suppress(sumo_api.TraCIException):
                sumo_api.vehicle.setRoute(EGO_ID, route[index:] + extension[1:])

    def ego_state(self) -> EgoState:
        """The ego's pose, speed, lane and route (raises ``RuntimeError`` if it left the simulation)."""
        if not self.ego_present():
            raise RuntimeError("the ego vehicle is not in the simulation (arrived or teleported away)")
        x, y, z = sumo_api.vehicle.getPosition3D(EGO_ID)
        yaw = math.radians(90.0 - sumo_api.vehicle.getAngle(EGO_ID))
        half = EGO_SIZE[0] / 2
        return EgoState(
            x=x - half * math.cos(yaw),
            y=y - half * math.sin(yaw),
            yaw=yaw,
            speed=float(sumo_api.vehicle.getSpeed(EGO_ID)),
            lane_id=sumo_api.vehicle.getLaneID(EGO_ID),
            lane_pos=float(sumo_api.vehicle.getLanePosition(EGO_ID)),
            route=tuple(sumo_api.vehicle.getRoute(EGO_ID)),
            route_index=int(sumo_api.vehicle.getRouteIndex(EGO_ID)),
            odometer=float(sumo_api.vehicle.getDistance(EGO_ID)),
            z_sumo=float(z),
        )

    def signal_ahead(self) -> tuple[Signal, str, int, float]:
        """State of the next traffic light on the ego's route: ``(signal, tls_id, link_index, distance_m)``.

        ``Signal.NONE`` with an empty id when no light lies within ``signal_range_m``.
        """
        for tls_id, link_index, distance, state in sumo_api.vehicle.getNextTLS(EGO_ID):
            if distance <= self.config.signal_range_m:
                return signal_from_state(state), tls_id, int(link_index), float(distance)
            break
        return Signal.NONE, "", -1, math.inf

    # ---------------------------------------------------------------- snapshot
    def _box(self, kind: int, x: float, y: float, z_sumo: float, yaw: float, size: tuple, color: tuple) -> ActorBox:
        ground = float(self.town.lift(x, y, z_sumo))
        return ActorBox(kind, np.array([x, y, ground + size[2] / 2]), yaw, np.asarray(size, dtype=np.float64), color)

    def _size(self, domain: Any, actor_id: str) -> tuple[float, float, float]:
        size = self._sizes.get(actor_id)
        if size is None:
            size = (
                float(domain.getLength(actor_id)),
                float(domain.getWidth(actor_id)),
                float(domain.getHeight(actor_id)),
            )
            self._sizes[actor_id] = size
        return size

    def actors(self, around: tuple[float, float] | None = None) -> list[ActorBox]:
        """Vehicles (not the ego) then pedestrians, each sorted by id, as world-frame boxes.

        With ``around`` only actors within ``actor_radius_m`` of that point are returned.
        """
        return self.actors_with_ids(around)[1]

    def actors_with_ids(self, around: tuple[float, float] | None = None) -> tuple[list[str], list[ActorBox]]:
        """``(SUMO ids, boxes)`` aligned one to one, in the order of ``actors``."""
        ids: list[str] = []
        rows = []  # kind, x, y, z_sumo, yaw, size, color
        radius2 = self.config.actor_radius_m**2
        near = None if around is None else lambda x, y: (x - around[0]) ** 2 + (y - around[1]) ** 2 <= radius2
        for kind, domain in ((Agent.VEHICLE, sumo_api.vehicle), (Agent.PEDESTRIAN, sumo_api.person)):
            for actor_id, (x, y, z), angle in self.poses.read(domain, near):
                if actor_id == EGO_ID:
                    continue
                yaw = math.radians(90.0 - angle)
                size = self._size(domain, actor_id)
                if kind == Agent.VEHICLE:
                    color = PALETTE[zlib.crc32(actor_id.encode()) % len(PALETTE)]
                    half = size[0] / 2  # SUMO vehicle positions are front-bumper centres
                    x, y = x - half * math.cos(yaw), y - half * math.sin(yaw)
                else:
                    color = PED_PALETTE[zlib.crc32(actor_id.encode()) % len(PED_PALETTE)]
                ids.append(actor_id)
                rows.append((int(kind), x, y, z, yaw, size, color))
        if not rows:
            return [], []
        xyz = np.array([(r[1], r[2], r[3]) for r in rows])
        ground = self.town.lift(xyz[:, 0], xyz[:, 1], xyz[:, 2])
        return ids, [
            ActorBox(r[0], np.array([r[1], r[2], g + r[5][2] / 2]), r[4], np.asarray(r[5], dtype=np.float64), r[6])
            for r, g in zip(rows, ground, strict=True)
        ]

    def lights(self, mounts: list[LightMount]) -> list[LightHead]:
        states: dict[str, str] = {}
        heads = []
        for mount in mounts:
            if mount.tls_id not in states:
                states[mount.tls_id] = sumo_api.trafficlight.getRedYellowGreenState(mount.tls_id)
            state = states[mount.tls_id]
            char = state[mount.link_index] if mount.link_index < len(state) else "o"
            heads.append(LightHead(mount.position.copy(), mount.yaw, int(signal_from_state(char))))
        return heads

    def snapshot(self, ego: EgoState, mounts: list[LightMount]) -> SceneSnapshot:
        """The scene now, with the ego frame on the ground under the ego's footprint centre."""
        ground = float(self.town.lift(ego.x, ego.y, ego.z_sumo))
        ego_box = self._box(int(Agent.VEHICLE), ego.x, ego.y, ego.z_sumo, ego.yaw, EGO_SIZE, (255, 255, 255))
        return SceneSnapshot(
            time_s=self.time_s,
            ego_to_world=pose_matrix(ego.x, ego.y, ground, ego.yaw),
            actors=self.actors(around=(ego.x, ego.y)),
            lights=self.lights(mounts),
            ego_box=ego_box,
        )

    def raw(self) -> Any:
        """The underlying libsumo/traci module (for tests and diagnostics)."""
        return sumo_api
