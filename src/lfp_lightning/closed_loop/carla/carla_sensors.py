"""SimTown sensors in CARLA's formats: what a leaderboard agent's ``input_data`` holds.

``CarlaSensorSuite.read(snapshot, pose, ...)`` renders only the sensors an agent
declared in ``sensors()`` (by CARLA ``type``): ``sensor.camera.rgb`` with the
SimTown ``CameraRenderer`` (RGB → BGRA uint8 ``[H, W, 4]``),
``sensor.lidar.ray_cast`` with the ``LidarSimulator`` (ego frame → the
LiDAR's left-handed CARLA frame), ``sensor.other.gnss`` (CARLA's Mercator
``GeoLocation`` of the ego centre), ``sensor.other.imu`` (accelerometer and
gyroscope from finite differences in CARLA axes, and the compass) and
``sensor.speedometer``. Each value is ``(frame, data)`` as the leaderboard's
``SensorInterface`` delivers it. The cameras and LiDAR use the SimTown rig the
suite was built with; an agent whose declared camera sizes differ from that rig
is rejected with a ``ValueError``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from lfp_lightning.agents.carla_io import GeoReference, compass_from_yaw, ego_to_carla_lidar, flip_y, rgb_to_bgra
from lfp_lightning.data.rig import SensorRig
from lfp_lightning.simtown.scene import SceneSnapshot
from lfp_lightning.simtown.weather import Weather

__all__ = ["CarlaSensorSuite", "EgoKinematics"]


@dataclass(frozen=True)
class EgoKinematics:
    """Ego centre in the right-handed CARLA-aligned world (SUMO frame − netOffset), yaw rad, speed m/s,
    longitudinal acceleration m/s², yaw rate rad/s (CCW)."""

    x: float
    y: float
    z: float
    yaw: float
    speed: float
    accel: float
    yaw_rate: float


class CarlaSensorSuite:
    """Produce CARLA-format readings from SimTown (see module docstring).

    Args:
        rig: the SimTown rig (cameras must match the agent's declared ones).
        cameras / lidar: a ``CameraRenderer`` and a ``LidarSimulator`` of the town (either may be ``None``
            when no agent of this run asks for that sensor).
        weather: camera weather.
        geo: GNSS reference.
        seed: LiDAR noise seed.
    """

    def __init__(
        self,
        rig: SensorRig,
        cameras: Any | None,
        lidar: Any | None,
        weather: Weather,
        geo: GeoReference | None = None,
        seed: int = 0,
    ) -> None:
        self.rig, self.cameras, self.lidar, self.weather = rig, cameras, lidar, weather
        self.geo = geo or GeoReference()
        self._rng = np.random.default_rng([seed, 0x11DA])

    def check(self, specs: Sequence[dict[str, Any]]) -> set[str]:
        """Validate an agent's ``sensors()`` list against the rig; returns the CARLA types requested."""
        types = {str(s.get("type")) for s in specs}
        cameras = {c.name: c for c in self.rig.all_cameras}
        for spec in specs:
            if spec.get("type") != "sensor.camera.rgb":
                continue
            name = str(spec.get("id", "")).removeprefix("rgb_")
            if name not in cameras:
                raise ValueError(
                    f"agent sensor {spec.get('id')!r}: no SimTown camera {name!r} (have {sorted(cameras)})"
                )
            camera = cameras[name]
            if (int(spec["width"]), int(spec["height"])) != (camera.width, camera.height):
                raise ValueError(
                    f"agent sensor {spec['id']!r}: expected {camera.width}x{camera.height}, "
                    f"got {spec['width']}x{spec['height']}"
                )
        if "sensor.camera.rgb" in types and self.cameras is None:
            raise ValueError("agent asks for cameras but the sensor suite has no CameraRenderer")
        if "sensor.lidar.ray_cast" in types and self.lidar is None:
            raise ValueError("agent asks for a LiDAR but the sensor suite has no LidarSimulator")
        return types

    def read(
        self, specs: Sequence[dict[str, Any]], frame: int, snapshot: SceneSnapshot | None, ego: EgoKinematics
    ) -> dict[str, tuple[int, Any]]:
        """``input_data`` for one step (``snapshot`` needed only for cameras and LiDAR)."""
        data: dict[str, tuple[int, Any]] = {}
        wanted = {str(s.get("type")): s for s in specs}
        ids = {str(s.get("type")): [str(x.get("id")) for x in specs if x.get("type") == s.get("type")] for s in specs}
        if "sensor.camera.rgb" in wanted:
            if snapshot is None:
                raise ValueError("CarlaSensorSuite.read: cameras need a scene snapshot")
            images = self.cameras.render(snapshot, self.weather)  # type: ignore[union-attr]
            for sensor_id in ids["sensor.camera.rgb"]:
                data[sensor_id] = (frame, rgb_to_bgra(images[sensor_id.removeprefix("rgb_")]))
        if "sensor.lidar.ray_cast" in wanted:
            if snapshot is None:
                raise ValueError("CarlaSensorSuite.read: the LiDAR needs a scene snapshot")
            points = self.lidar.scan(snapshot, self._rng)  # type: ignore[union-attr]
            for sensor_id in ids["sensor.lidar.ray_cast"]:
                data[sensor_id] = (frame, ego_to_carla_lidar(points, self.rig.lidar))
        if "sensor.other.gnss" in wanted:
            cx, cy = flip_y([ego.x, ego.y])
            lat, lon, alt = self.geo.to_gnss(float(cx), float(cy), ego.z)
            for sensor_id in ids["sensor.other.gnss"]:
                data[sensor_id] = (frame, np.array([lat, lon, alt], dtype=np.float64))
        if "sensor.other.imu" in wanted:
            lateral = ego.speed * ego.yaw_rate  # centripetal, towards the left in the right-handed frame
            imu = np.array(
                [ego.accel, -lateral, 9.81, 0.0, 0.0, -ego.yaw_rate, compass_from_yaw(ego.yaw)], dtype=np.float64
            )
            for sensor_id in ids["sensor.other.imu"]:
                data[sensor_id] = (frame, imu)
        if "sensor.speedometer" in wanted:
            for sensor_id in ids["sensor.speedometer"]:
                data[sensor_id] = (frame, {"speed": float(ego.speed)})
        if not all(math.isfinite(float(v)) for v in (ego.x, ego.y, ego.yaw, ego.speed)):
            raise ValueError(f"CarlaSensorSuite.read: non-finite ego state {ego}")
        return data
