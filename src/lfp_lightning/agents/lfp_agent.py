"""LFPAgent: the CARLA leaderboard (1.0) agent that drives with LFP (paper Sec. III-E).

The same class runs under CARLA's ``leaderboard_evaluator.py`` (``get_entry_point``
returns its name) and in SimTown's closed-loop runner, which produces the same
CARLA-format ``input_data``: ``{sensor id: (frame, data)}`` with BGRA images
``rgb_<camera>``, a ``lidar`` point cloud ``[N, 4]`` in CARLA's left-handed
sensor frame, ``gps`` ``[lat, lon, alt]``, ``imu`` ``[ax, ay, az, gx, gy, gz,
compass]`` and ``speed`` ``{"speed": m/s}``.

Per step: GNSS + compass → ego pose (``carla_io``), the route planner →
target point in the ego frame, sensors → ``SensorBatch`` (B = 1), ``LFPNet``
→ ``LFPOutput``, ``DoubleEdgeInterpreter`` → ``PlannedPath``,
``PIDController`` → steer / throttle / brake.

Perception can run at a lower rate than control (``perception_period = N``):
the network runs on every N-th step (the first of a route included); on the
steps between, the last plan is moved into the current ego frame by the pose
change the GNSS and compass measured (``move_plan``: its predicted speed,
signal and occupied flags unchanged) and the controller follows it. The
cameras and LiDAR are then read on one step in N: ``wants_perception()``
tells a simulator that can skip rendering (SimTown's runner) whether the next
``run_step`` uses them. ``run_step`` returns a
``carla.VehicleControl`` when ``carla`` is importable, else the planning
package's ``VehicleControl`` dataclass (same fields).

The ego frame of the rig (``data/rig.py``) has its origin under the centre of
the ego's footprint; the controller is told that the rear axle sits
``rear_axle_x`` metres along x from it (``lfp_lightning.core.ego.REAR_AXLE_X_M`` for SimTown's ego).
"""

from __future__ import annotations

import math
import pickle
from collections.abc import Mapping, Sequence
from pathlib import Path, PosixPath, PurePosixPath, WindowsPath
from typing import Any

import numpy as np
import torch
from torch import nn

from lfp_lightning.agents.carla_io import (
    GeoReference,
    bgra_to_rgb_chw,
    carla_lidar_to_ego,
    carla_sensor_specs,
    flip_y,
    yaw_from_compass,
)
from lfp_lightning.agents.route_planner import RoutePlanner, downsample_route, world_to_ego
from lfp_lightning.core.ego import REAR_AXLE_X_M
from lfp_lightning.core.structures import LFPOutput, SensorBatch
from lfp_lightning.data.rig import CameraSpec, SensorRig
from lfp_lightning.planning import DoubleEdgeInterpreter, PIDController, PlannedPath, VehicleControl

__all__ = [
    "LFPAgent",
    "ego_pose_from_carla",
    "get_entry_point",
    "make_control",
    "move_plan",
    "sensor_batch_from_carla",
    "sensor_reading",
    "speed_from_carla",
]


def get_entry_point() -> str:
    """Leaderboard hook: the agent class name in this module."""
    return "LFPAgent"


def make_control(steer: float, throttle: float, brake: float) -> Any:
    """``carla.VehicleControl`` when CARLA's Python API is installed, else ``planning.VehicleControl``."""
    try:
        import carla  # type: ignore[import-not-found]
    except ImportError:
        return VehicleControl(steer=float(steer), throttle=float(throttle), brake=float(brake))
    return carla.VehicleControl(steer=float(steer), throttle=float(throttle), brake=float(brake))


def sensor_reading(input_data: Mapping[str, Any], key: str) -> Any:
    """The data of reading ``key`` (``input_data`` values are ``(frame, data)`` as the leaderboard delivers them)."""
    if key not in input_data:
        raise ValueError(f"input_data: missing sensor {key!r}; got {sorted(input_data)}")
    value = input_data[key]
    return value[1] if isinstance(value, tuple) and len(value) == 2 else value


def speed_from_carla(input_data: Mapping[str, Any]) -> float:
    """The speedometer's ``{"speed": m/s}`` (or a bare number) as a finite float."""
    reading = sensor_reading(input_data, "speed")
    speed = float(reading["speed"] if isinstance(reading, Mapping) else reading)
    if not math.isfinite(speed):
        raise ValueError(f"input_data['speed']: expected a finite speed, got {speed}")
    return speed


def ego_pose_from_carla(input_data: Mapping[str, Any], geo: GeoReference) -> tuple[np.ndarray, float]:
    """``(position [2] right-handed world metres, yaw rad)`` from the ``gps`` and ``imu`` readings."""
    gps = np.asarray(sensor_reading(input_data, "gps"), dtype=np.float64).reshape(-1)
    imu = np.asarray(sensor_reading(input_data, "imu"), dtype=np.float64).reshape(-1)
    if gps.shape[0] < 2 or imu.shape[0] < 7:
        raise ValueError(f"input_data: gps needs [lat, lon, alt] and imu 7 values, got {gps.shape} / {imu.shape}")
    x, y = geo.to_location(float(gps[0]), float(gps[1]))
    return flip_y([x, y]), yaw_from_compass(float(imu[6]))


def sensor_batch_from_carla(
    input_data: Mapping[str, Any], rig: SensorRig, target_point_ego: np.ndarray, speed: float
) -> SensorBatch:
    """A ``SensorBatch`` of one frame from CARLA-format readings (cameras in ``rig`` order)."""
    images = [_camera_reading(input_data, camera) for camera in rig.cameras]
    signal = None if rig.signal is None else torch.from_numpy(_camera_reading(input_data, rig.signal)[None])
    points = carla_lidar_to_ego(np.asarray(sensor_reading(input_data, "lidar")), rig.lidar)
    n = max(points.shape[0], 1)
    lidar = np.zeros((1, n, 4), np.float32)
    lidar[0, : points.shape[0]] = points
    return SensorBatch(
        images=torch.from_numpy(np.stack(images)[None]),
        intrinsics=torch.from_numpy(rig.intrinsics()[None]),
        extrinsics=torch.from_numpy(rig.extrinsics()[None]),
        lidar=torch.from_numpy(lidar),
        lidar_counts=torch.tensor([points.shape[0]], dtype=torch.long),
        target_point=torch.tensor([[float(target_point_ego[0]), float(target_point_ego[1])]], dtype=torch.float32),
        ego_speed=torch.tensor([float(speed)], dtype=torch.float32),
        signal_image=signal,
    ).validate()


def _camera_reading(input_data: Mapping[str, Any], camera: CameraSpec) -> np.ndarray:
    """``[3, H, W]`` uint8 of ``camera``'s ``rgb_<name>`` reading, its size checked."""
    key = f"rgb_{camera.name}"
    image = bgra_to_rgb_chw(np.asarray(sensor_reading(input_data, key)), key)
    if image.shape[1:] != (camera.height, camera.width):
        raise ValueError(f"{key}: expected {camera.height}x{camera.width} pixels, got {list(image.shape[1:])}")
    return image


def move_plan(plan: PlannedPath, pose: tuple[np.ndarray, float], to_pose: tuple[np.ndarray, float]) -> PlannedPath:
    """``plan`` made in the ego frame of ``pose`` expressed in the ego frame of ``to_pose``.

    Poses are ``(position [2] m, yaw rad)`` in one right-handed world frame; the path's x, y are rotated and
    shifted (its z, the occupied flags, the speed and the signal are kept)."""
    (position, yaw), (to_position, to_yaw) = pose, to_pose
    path = plan.path.double().cpu().numpy().copy()
    c, s = math.cos(yaw), math.sin(yaw)
    world = np.asarray(position, dtype=np.float64)[:2] + path[:, :2] @ np.array([[c, s], [-s, c]])
    d = world - np.asarray(to_position, dtype=np.float64)[:2]
    c, s = math.cos(to_yaw), math.sin(to_yaw)
    path[:, :2] = d @ np.array([[c, -s], [s, c]])
    moved = torch.from_numpy(path).to(plan.path.dtype)
    return PlannedPath(moved, plan.occupied.clone(), plan.speed, plan.signal)


def load_net(checkpoint: str | Path, map_location: str = "cpu") -> nn.Module:
    """The ``LFPNet`` of an ``LFPModule`` Lightning checkpoint (its convolutions swapped for oneDNN ones when the
    opt-in CPU kernels are on, ``lfp_lightning.accel``)."""
    from lfp_lightning import accel
    from lfp_lightning.training.module import LFPModule

    path = Path(checkpoint)
    if not path.is_file():
        raise ValueError(f"checkpoint: {path} does not exist")
    # checkpoints written before datamodules stored their folder as a string hold pathlib paths (plain data)
    try:
        with torch.serialization.safe_globals([PosixPath, WindowsPath, PurePosixPath]):
            module = LFPModule.load_from_checkpoint(str(path), map_location=map_location)
    except (pickle.UnpicklingError, RuntimeError, KeyError, TypeError, EOFError) as err:
        first_line = str(err).strip().splitlines()[0] if str(err).strip() else ""
        raise ValueError(f"checkpoint {path}: not a readable LFPModule checkpoint ({type(err).__name__}: "
                         f"{first_line})") from err  # fmt: skip
    return accel.apply(module.net)


class LFPAgent:
    """Leaderboard agent (``setup``, ``sensors``, ``set_global_plan``, ``run_step``, ``destroy``).

    Args:
        net: an ``LFPNet`` (or anything mapping ``SensorBatch`` → ``LFPOutput``); when ``None``,
            ``setup(path)`` loads it from an ``LFPModule`` checkpoint.
        rig: the sensor rig the network was trained with.
        interpreter / controller: injected planning components.
        planner: route planner (target points); the default pops points within 10 m and, with
            ``plan_spacing_m = 40`` and no extra turn points, reproduces SimTown's training targets
            (route waypoints every 40 m, at least 10 m ahead; ``simtown.labels.LabelConfig``).
        geo: the map's GNSS reference.
        device: torch device for the network.
        perception_period: run the network every this many control steps (1: every step; see module docstring).
    """

    def __init__(
        self,
        net: nn.Module | None = None,
        rig: SensorRig | None = None,
        interpreter: DoubleEdgeInterpreter | None = None,
        controller: PIDController | None = None,
        planner: RoutePlanner | None = None,
        geo: GeoReference | None = None,
        device: str = "cpu",
        rear_axle_x: float = REAR_AXLE_X_M,
        plan_spacing_m: float = 40.0,
        perception_period: int = 1,
    ) -> None:
        if perception_period < 1:
            raise ValueError(f"LFPAgent: perception_period must be >= 1 control step, got {perception_period}")
        self.perception_period = perception_period
        self.net = net
        self.plan_spacing_m = plan_spacing_m
        self.rig = rig or SensorRig.default()
        self.interpreter = interpreter or DoubleEdgeInterpreter()
        self.controller = controller or PIDController(rear_axle_x=rear_axle_x)
        self.planner = planner or RoutePlanner(min_distance=10.0, max_distance=50.0)
        self.geo = geo or GeoReference()
        self.device = torch.device(device)
        self.last_plan: PlannedPath | None = None
        self.last_output: LFPOutput | None = None
        self.last_target_ego: np.ndarray | None = None
        self._plan_set = False
        self._steps = 0  # control steps of this route so far
        self._perceived: tuple[PlannedPath, tuple[np.ndarray, float]] | None = None  # last network plan, its pose
        if self.net is not None:
            self.net.to(self.device).eval()

    # ---------------------------------------------------------------- leaderboard interface
    def setup(self, config: str | Path | None) -> None:
        """Leaderboard's ``setup(path_to_conf_file)``: a checkpoint path loads the network (unless one was given)."""
        if self.net is None:
            if config is None:
                raise ValueError("LFPAgent.setup: no network given and no checkpoint path")
            self.net = load_net(config, map_location=str(self.device))
            self.net.to(self.device).eval()
        self.controller.reset()
        self._steps, self._perceived = 0, None

    def sensors(self) -> list[dict[str, Any]]:
        return carla_sensor_specs(self.rig)

    def set_global_plan(
        self,
        global_plan_gps: Sequence[tuple[Mapping[str, float], Any]],
        global_plan_world_coord: Sequence[tuple[Any, Any]] | None = None,
    ) -> None:
        """Leaderboard route: ``[({"lat", "lon", "z"}, road_option), ...]``; downsampled, converted to metres."""
        if not global_plan_gps:
            raise ValueError("LFPAgent.set_global_plan: the global plan is empty")
        points = []
        for item, _option in global_plan_gps:
            x, y = self.geo.to_location(float(item["lat"]), float(item["lon"]))
            points.append(flip_y([x, y]))
        route = np.asarray(points)
        self.planner.set_route(route[downsample_route(route, self.plan_spacing_m, turn_deg=None)])
        self._plan_set = True

    def wants_perception(self) -> bool:
        """Whether the next ``run_step`` runs the network (reads the cameras and LiDAR)."""
        return self._perceived is None or self._steps % self.perception_period == 0

    def run_step(self, input_data: Mapping[str, Any], timestamp: float) -> Any:
        """One control step (20 Hz) from CARLA-format ``input_data`` (cameras and LiDAR needed only on the steps
        ``wants_perception()`` announced)."""
        if self.net is None:
            raise RuntimeError("LFPAgent.run_step: call setup(checkpoint) first (no network)")
        if not self._plan_set:
            raise RuntimeError("LFPAgent.run_step: call set_global_plan first")
        position, yaw = ego_pose_from_carla(input_data, self.geo)
        speed = speed_from_carla(input_data)
        target_world = self.planner.run_step(position)
        target_ego = world_to_ego(target_world, position, yaw)
        if self._perceived is None or self.wants_perception():
            sensors = sensor_batch_from_carla(input_data, self.rig, target_ego, speed).to(self.device)
            with torch.no_grad():
                output = self.net(sensors)
            plan = self.interpreter(output, sensors.target_point)[0]
            self.last_output, self._perceived = output, (plan, (position, yaw))
        else:
            plan = move_plan(self._perceived[0], self._perceived[1], (position, yaw))
        self._steps += 1
        control = self.controller.step(plan, speed)
        self.last_plan, self.last_target_ego = plan, target_ego
        return make_control(control.steer, control.throttle, control.brake)

    def destroy(self) -> None:
        """End of route: forget the route and the last outputs (the network is kept for reuse)."""
        self.planner = RoutePlanner(self.planner.min_distance, self.planner.max_distance)
        self._plan_set = False
        self.last_plan = self.last_output = None
        self._steps, self._perceived = 0, None
        self.controller.reset()
