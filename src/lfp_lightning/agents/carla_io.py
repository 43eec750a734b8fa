"""CARLA sensor formats ↔ lfp-lightning frames (what a leaderboard agent receives and what LFPNet reads).

CARLA (Unreal) is **left-handed**: x forward, y right, z up; yaw in degrees,
positive turning right (clockwise seen from above); pitch positive nose-up.
lfp-lightning's ego frame (``data/rig.py``) is right-handed: x forward,
y left, z up. So for any vector ``(x, y, z)``: right-handed = ``(x, −y, z)``,
and yaw_rh = −yaw_carla.

* World: CARLA world ``(x, y)`` ↔ a right-handed world ``(x, −y)``; for a
  SUMO network the right-handed world is SUMO's frame shifted by its
  ``netOffset`` (``closed_loop.carla.carla_frame.carla_to_sumo``).
* GNSS: CARLA's ``GeoLocation`` transform (Mercator about the map's geo
  reference ``lat0, lon0``; Earth radius 6378137 m), and its exact inverse.
* Compass (IMU): radians, 0 = north = CARLA −y, growing towards east
  (CARLA +x), so ``compass = yaw_carla + π/2`` and ``yaw_rh = π/2 − compass``.
* Cameras: ``[H, W, 4]`` uint8 BGRA ↔ ``[3, H, W]`` RGB.
* LiDAR: ``[N, 4]`` float32 ``x, y, z, intensity`` in the sensor's own CARLA
  frame ↔ right-handed ego frame via the rig's LiDAR mount.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lfp_lightning.data.rig import CameraSpec, LidarSpec, SensorRig

__all__ = [
    "EARTH_RADIUS_M",
    "GeoReference",
    "bgra_to_rgb_chw",
    "camera_pose_carla",
    "carla_lidar_to_ego",
    "carla_sensor_specs",
    "compass_from_yaw",
    "ego_to_carla_lidar",
    "flip_y",
    "rgb_to_bgra",
    "yaw_from_compass",
]

EARTH_RADIUS_M = 6378137.0


def flip_y(points: ArrayLike) -> NDArray[np.float64]:
    """Left-handed ↔ right-handed (negate y of ``[..., 2|3]``); its own inverse."""
    array = np.array(points, dtype=np.float64)
    array[..., 1] = -array[..., 1]
    return array


def compass_from_yaw(yaw_rh: float) -> float:
    """IMU compass (rad, 0 = north, clockwise, in [0, 2π)) of a right-handed yaw (rad CCW from +x = east)."""
    return (math.pi / 2.0 - yaw_rh) % (2.0 * math.pi)


def yaw_from_compass(compass: float) -> float:
    """Right-handed yaw in (−π, π] of an IMU compass reading (NaN → 0 north, as agents treat it)."""
    if not math.isfinite(compass):
        compass = 0.0
    yaw = math.pi / 2.0 - compass
    return math.atan2(math.sin(yaw), math.cos(yaw))


@dataclass(frozen=True)
class GeoReference:
    """CARLA map geo reference; CARLA's towns use ``lat0 = lon0 = 0``."""

    lat0: float = 0.0
    lon0: float = 0.0

    def _scale(self) -> float:
        return math.cos(math.radians(self.lat0))

    def to_gnss(self, x: float, y: float, z: float = 0.0) -> tuple[float, float, float]:
        """CARLA world location (left-handed metres) → (latitude, longitude, altitude) degrees/metres."""
        scale = self._scale()
        mx = scale * math.radians(self.lon0) * EARTH_RADIUS_M + x
        my = scale * EARTH_RADIUS_M * math.log(math.tan(math.radians(90.0 + self.lat0) / 2.0)) - y
        lon = math.degrees(mx / (EARTH_RADIUS_M * scale))
        lat = 2.0 * math.degrees(math.atan(math.exp(my / (EARTH_RADIUS_M * scale)))) - 90.0
        return lat, lon, z

    def to_location(self, lat: float, lon: float) -> tuple[float, float]:
        """Inverse of ``to_gnss``: (latitude, longitude) → CARLA world (x, y) metres (left-handed)."""
        if not (math.isfinite(lat) and math.isfinite(lon)):
            raise ValueError(f"GNSS: latitude/longitude must be finite, got ({lat}, {lon})")
        scale = self._scale()
        mx0 = scale * math.radians(self.lon0) * EARTH_RADIUS_M
        my0 = scale * EARTH_RADIUS_M * math.log(math.tan(math.radians(90.0 + self.lat0) / 2.0))
        mx = math.radians(lon) * EARTH_RADIUS_M * scale
        my = scale * EARTH_RADIUS_M * math.log(math.tan(math.radians(90.0 + lat) / 2.0))
        return mx - mx0, my0 - my


def rgb_to_bgra(rgb: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """``[H, W, 3]`` RGB uint8 → ``[H, W, 4]`` BGRA uint8 (alpha 255), CARLA's camera format."""
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"rgb_to_bgra: expected uint8 [H, W, 3], got {rgb.dtype} {list(rgb.shape)}")
    out = np.empty((*rgb.shape[:2], 4), dtype=np.uint8)
    out[..., :3] = rgb[..., ::-1]
    out[..., 3] = 255
    return out


def bgra_to_rgb_chw(bgra: NDArray[np.uint8], name: str = "camera") -> NDArray[np.uint8]:
    """``[H, W, 4]`` BGRA (or ``[H, W, 3]`` BGR) uint8 → ``[3, H, W]`` RGB uint8."""
    array = np.asarray(bgra)
    if array.ndim != 3 or array.shape[2] not in (3, 4) or array.dtype != np.uint8:
        raise ValueError(f"{name}: expected a uint8 [H, W, 4] BGRA image, got {array.dtype} {list(array.shape)}")
    return np.ascontiguousarray(array[..., 2::-1].transpose(2, 0, 1))


def ego_to_carla_lidar(points_ego: NDArray[np.floating[Any]], spec: LidarSpec) -> NDArray[np.float32]:
    """``[N, 4]`` ego-frame points (right-handed, + intensity) → CARLA sensor-frame ``[N, 4]`` (left-handed)."""
    points = np.asarray(points_ego, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 4:
        raise ValueError(f"ego_to_carla_lidar: expected [N, 4], got {list(points.shape)}")
    inverse = np.linalg.inv(spec.mount)
    sensor = points[:, :3] @ inverse[:3, :3].T + inverse[:3, 3]
    sensor[:, 1] = -sensor[:, 1]
    return np.concatenate([sensor, points[:, 3:4]], axis=1).astype(np.float32)


def carla_lidar_to_ego(points_carla: NDArray[np.floating[Any]], spec: LidarSpec) -> NDArray[np.float32]:
    """CARLA LiDAR ``[N, 4]`` (sensor frame, left-handed) → ego-frame ``[N, 4]`` (right-handed)."""
    points = np.asarray(points_carla, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 4:
        raise ValueError(f"lidar: expected a [N, 4] CARLA point cloud, got {list(points.shape)}")
    sensor = points[:, :3].copy()
    sensor[:, 1] = -sensor[:, 1]
    ego = sensor @ spec.mount[:3, :3].T + spec.mount[:3, 3]
    return np.concatenate([ego, points[:, 3:4]], axis=1).astype(np.float32)


def camera_pose_carla(camera: CameraSpec) -> dict[str, float]:
    """CARLA sensor pose (x, y, z metres; roll, pitch, yaw degrees) of an OpenCV camera of the rig."""
    rot, t = camera.extrinsics[:3, :3], camera.extrinsics[:3, 3]
    forward, right = rot[:, 2], rot[:, 0]
    yaw_rh = math.degrees(math.atan2(forward[1], forward[0]))
    pitch_up = math.degrees(math.asin(float(np.clip(forward[2], -1.0, 1.0))))
    # roll: angle of the camera's right axis above the horizontal (zero for the rig's cameras)
    roll = math.degrees(math.asin(float(np.clip(-right[2], -1.0, 1.0))))
    return {"x": float(t[0]), "y": float(-t[1]), "z": float(t[2]), "roll": roll, "pitch": pitch_up, "yaw": -yaw_rh}


def _fov_deg(camera: CameraSpec) -> float:
    return math.degrees(2.0 * math.atan(camera.width / 2.0 / camera.intrinsics[0, 0]))


def carla_sensor_specs(rig: SensorRig, lidar_rotation_hz: float = 20.0) -> list[dict[str, Any]]:
    """The leaderboard ``sensors()`` list for ``rig``: RGB cameras ``rgb_<name>`` (the signal camera's too), LiDAR,
    GNSS, IMU, speedometer."""
    specs: list[dict[str, Any]] = []
    for camera in rig.all_cameras:
        specs.append(
            {
                "type": "sensor.camera.rgb",
                **camera_pose_carla(camera),
                "width": camera.width,
                "height": camera.height,
                "fov": _fov_deg(camera),
                "id": f"rgb_{camera.name}",
            }
        )
    lidar = rig.lidar
    t = lidar.mount[:3, 3]
    lidar_yaw = -math.degrees(math.atan2(lidar.mount[1, 0], lidar.mount[0, 0]))
    specs.append(
        {
            "type": "sensor.lidar.ray_cast",
            "x": float(t[0]),
            "y": float(-t[1]),
            "z": float(t[2]),
            "roll": 0.0,
            "pitch": 0.0,
            "yaw": lidar_yaw,
            "channels": lidar.channels,
            "range": lidar.max_range_m,
            "upper_fov": lidar.fov_up_deg,
            "lower_fov": lidar.fov_down_deg,
            "rotation_frequency": lidar_rotation_hz,
            "points_per_second": int(lidar.channels * lidar.azimuth_steps * lidar_rotation_hz),
            "id": "lidar",
        }
    )
    pose0 = {"x": 0.0, "y": 0.0, "z": 0.0, "roll": 0.0, "pitch": 0.0, "yaw": 0.0}
    specs.append({"type": "sensor.other.gnss", **pose0, "sensor_tick": 0.01, "id": "gps"})
    specs.append({"type": "sensor.other.imu", **pose0, "sensor_tick": 0.05, "id": "imu"})
    specs.append({"type": "sensor.speedometer", "reading_frequency": 20, "id": "speed"})
    return specs
