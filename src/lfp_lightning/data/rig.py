"""Sensor rig description: pinhole cameras and a spinning LiDAR.

Conventions (stored in every dataset, docs/dataset_format.md):

* ego frame: x forward, y left, z up, metres; gravity-aligned.
* camera frame: OpenCV (x right, y down, z forward); ``intrinsics`` is the
  3×3 pinhole matrix in pixels; ``extrinsics`` maps camera to ego (4×4).
* LiDAR: ``mount`` maps the sensor frame (x forward, y left, z up) to ego;
  points on disk are already in the ego frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "CAMERA_NAMES",
    "SIGNAL_CAMERA_NAME",
    "CameraSpec",
    "LidarSpec",
    "SensorRig",
    "camera_to_ego",
    "signal_camera",
    "translation_matrix",
]

CAMERA_NAMES = ("front", "left", "right", "rear")
_CAMERA_YAW_DEG = {"front": 0.0, "left": 90.0, "right": -90.0, "rear": 180.0}
FRONT_CAMERA_POSITION = (1.3, 0.0, 2.3)  # metres, ego frame: 1.0 m behind the front bumper of a 4.6 m car
SIGNAL_CAMERA_NAME = "signal"


def camera_to_ego(position: tuple[float, float, float], yaw_deg: float, pitch_deg: float = 0.0) -> NDArray[np.float64]:
    """4×4 camera-to-ego transform of an OpenCV camera looking along ``yaw`` (CCW from x), pitched down."""
    yaw, pitch = math.radians(yaw_deg), math.radians(pitch_deg)
    forward = np.array([math.cos(yaw) * math.cos(pitch), math.sin(yaw) * math.cos(pitch), -math.sin(pitch)])
    right = np.array([math.sin(yaw), -math.cos(yaw), 0.0])
    down = np.cross(forward, right)
    transform = np.eye(4)
    transform[:3, 0], transform[:3, 1], transform[:3, 2] = right, down, forward
    transform[:3, 3] = position
    return transform


def signal_camera(width: int = 128, height: int = 128, fov_deg: float = 26.0, pitch_up_deg: float = 7.0) -> CameraSpec:
    """A narrow front camera for traffic lights, beside the front camera (InterFuser's focus view, TransFuser's
    full-resolution light input): at the defaults a far-side signal head's 0.30 m lamp is >= 1.9 px on 95 % of
    SimTown's signalised lanes from the stop line to 10 m before it (``simtown.signal_visibility``)."""
    return CameraSpec.pinhole(SIGNAL_CAMERA_NAME, width, height, fov_deg, FRONT_CAMERA_POSITION, 0.0, -pitch_up_deg)


def _matrix(value: Any, shape: tuple[int, int], what: str) -> NDArray[np.float64]:
    array = np.asarray(value, dtype=np.float64)
    if array.shape != shape or not np.isfinite(array).all():
        raise ValueError(f"{what}: expected a finite {shape[0]}x{shape[1]} matrix, got shape {list(array.shape)}")
    return array


@dataclass(frozen=True)
class CameraSpec:
    """One pinhole camera: name, image size (pixels), K and camera-to-ego."""

    name: str
    width: int
    height: int
    intrinsics: NDArray[np.float64]
    extrinsics: NDArray[np.float64]

    def __post_init__(self) -> None:
        object.__setattr__(self, "intrinsics", _matrix(self.intrinsics, (3, 3), f"camera {self.name!r} intrinsics"))
        object.__setattr__(self, "extrinsics", _matrix(self.extrinsics, (4, 4), f"camera {self.name!r} extrinsics"))
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"camera {self.name!r}: size must be positive, got {self.width}x{self.height}")

    @classmethod
    def pinhole(
        cls,
        name: str,
        width: int,
        height: int,
        fov_deg: float,
        position: tuple[float, float, float],
        yaw_deg: float,
        pitch_deg: float = 0.0,
    ) -> CameraSpec:
        """Camera with horizontal field of view ``fov_deg``, square pixels, centred principal point."""
        focal = (width / 2.0) / math.tan(math.radians(fov_deg) / 2.0)
        k = np.array([[focal, 0.0, width / 2.0], [0.0, focal, height / 2.0], [0.0, 0.0, 1.0]])
        return cls(name, width, height, k, camera_to_ego(position, yaw_deg, pitch_deg))

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "width": self.width,
            "height": self.height,
            "intrinsics": self.intrinsics.tolist(),
            "extrinsics": self.extrinsics.tolist(),
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> CameraSpec:
        return cls(data["name"], int(data["width"]), int(data["height"]), data["intrinsics"], data["extrinsics"])


@dataclass(frozen=True)
class LidarSpec:
    """A spinning LiDAR: beams between ``fov_down_deg`` and ``fov_up_deg``, range in metres."""

    channels: int = 32
    azimuth_steps: int = 1024
    fov_up_deg: float = 10.0
    fov_down_deg: float = -30.0
    max_range_m: float = 85.0
    range_noise_m: float = 0.02
    dropout: float = 0.05
    mount: NDArray[np.float64] = field(default_factory=lambda: translation_matrix((0.0, 0.0, 2.5)))

    def __post_init__(self) -> None:
        object.__setattr__(self, "mount", _matrix(self.mount, (4, 4), "lidar mount"))
        if self.channels <= 0 or self.azimuth_steps <= 0 or self.max_range_m <= 0:
            raise ValueError(f"lidar: channels, azimuth_steps and max_range_m must be positive, got {self}")
        if not self.fov_down_deg < self.fov_up_deg:
            raise ValueError(f"lidar: fov_down_deg {self.fov_down_deg} must be below fov_up_deg {self.fov_up_deg}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"lidar: dropout must lie in [0, 1), got {self.dropout}")

    def to_json(self) -> dict[str, Any]:
        return {
            "channels": self.channels,
            "azimuth_steps": self.azimuth_steps,
            "fov_up_deg": self.fov_up_deg,
            "fov_down_deg": self.fov_down_deg,
            "max_range_m": self.max_range_m,
            "range_noise_m": self.range_noise_m,
            "dropout": self.dropout,
            "mount": self.mount.tolist(),
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> LidarSpec:
        known = set(cls.__dataclass_fields__)
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"lidar: unknown keys {sorted(unknown)} (known: {sorted(known)})")
        return cls(**data)


def translation_matrix(position: tuple[float, float, float]) -> NDArray[np.float64]:
    transform = np.eye(4)
    transform[:3, 3] = position
    return transform


@dataclass(frozen=True)
class SensorRig:
    """The cameras (in ``CAMERA_NAMES`` order) and the LiDAR of a dataset, and optionally a narrow ``signal``
    camera (``signal_camera()``) of its own size, which only the signal head reads."""

    cameras: tuple[CameraSpec, ...]
    lidar: LidarSpec
    signal: CameraSpec | None = None

    def __post_init__(self) -> None:
        names = [c.name for c in self.cameras]
        if not names or len(set(names)) != len(names):
            raise ValueError(f"rig: camera names must be non-empty and unique, got {names}")
        sizes = {(c.width, c.height) for c in self.cameras}
        if len(sizes) != 1:
            raise ValueError(f"rig: all cameras must share one image size, got {sorted(sizes)}")
        if self.signal is not None and self.signal.name in names:
            raise ValueError(f"rig: the signal camera's name {self.signal.name!r} is also a view camera's")

    @property
    def all_cameras(self) -> tuple[CameraSpec, ...]:
        """The view cameras, then the signal camera where there is one (what a renderer draws)."""
        return self.cameras if self.signal is None else (*self.cameras, self.signal)

    def with_signal(self, signal: CameraSpec | None) -> SensorRig:
        """This rig with ``signal`` as its signal camera (None: without one)."""
        return SensorRig(self.cameras, self.lidar, signal)

    @property
    def camera_names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.cameras)

    @property
    def image_size(self) -> tuple[int, int]:
        """``(height, width)`` in pixels."""
        return self.cameras[0].height, self.cameras[0].width

    @classmethod
    def default(cls, width: int = 256, height: int = 128, fov_deg: float = 100.0) -> SensorRig:
        """Four cameras (front, left, right, rear) at 2.3 m and a roof LiDAR at 2.5 m, TransFuser-like."""
        offsets = {
            "front": FRONT_CAMERA_POSITION,
            "left": (0.0, 0.5, 2.3),
            "right": (0.0, -0.5, 2.3),
            "rear": (-1.3, 0.0, 2.3),
        }
        cameras = tuple(
            CameraSpec.pinhole(name, width, height, fov_deg, offsets[name], _CAMERA_YAW_DEG[name])
            for name in CAMERA_NAMES
        )
        return cls(cameras=cameras, lidar=LidarSpec())

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {"cameras": [c.to_json() for c in self.cameras], "lidar": self.lidar.to_json()}
        if self.signal is not None:
            out["signal_camera"] = self.signal.to_json()
        return out

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> SensorRig:
        unknown = set(data) - {"cameras", "lidar", "signal_camera"}
        if unknown:
            raise ValueError(f"rig: unknown keys {sorted(unknown)} (known: cameras, lidar, signal_camera)")
        signal = data.get("signal_camera")
        return cls(
            cameras=tuple(CameraSpec.from_json(c) for c in data["cameras"]),
            lidar=LidarSpec.from_json(data["lidar"]),
            signal=None if signal is None else CameraSpec.from_json(signal),
        )

    def intrinsics(self) -> NDArray[np.float32]:
        """``[V, 3, 3]`` float32."""
        return np.stack([c.intrinsics for c in self.cameras]).astype(np.float32)

    def extrinsics(self) -> NDArray[np.float32]:
        """``[V, 4, 4]`` float32 camera-to-ego."""
        return np.stack([c.extrinsics for c in self.cameras]).astype(np.float32)
