"""Dataset format v1: the schema (names, label fields and shapes, ``dataset.json`` contents) and file paths.

``LABEL_FIELDS`` gives each label array's dtype and shape (``N_d`` lanes,
``P`` points per edge); ``DatasetInfo`` is ``dataset.json``; ``frame_files``
names one frame's files. Reading with checks is ``format_read``, writing
``format_write``; ``format`` re-exports all three (layout: its docstring).
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lfp_lightning.core.atomic import atomic_write_text
from lfp_lightning.core.ego import BEV_MAX, BEV_MIN
from lfp_lightning.data.rig import SensorRig

__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "IMAGE_FORMATS",
    "LABEL_FIELDS",
    "LANE_MARGIN_SHARE",
    "LIDAR_MARGIN_M",
    "MAX_IMAGE_PIXELS",
    "MAX_SPEED_MPS",
    "PARTIAL_SUFFIX",
    "ROUTE_NAME",
    "TARGET_RADIUS_M",
    "BevRange",
    "DatasetFormatError",
    "DatasetInfo",
    "FrameRecord",
    "check_route_name",
    "check_shape",
    "frame_files",
    "is_count",
    "read_json",
    "write_json",
]

FORMAT_NAME = "lfp-dataset"
FORMAT_VERSION = 1
IMAGE_FORMATS = ("jpg", "png")
PARTIAL_SUFFIX = ".partial"
ROUTE_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.+-]{0,127}")  # a plain folder name inside the dataset
LANE_MARGIN_SHARE = 0.5  # lane points may lie half the box's span outside it (labels run past its edges)
TARGET_RADIUS_M = 200.0  # route targets lie a few tens of metres ahead; farther is not a driving target
MAX_SPEED_MPS = 70.0
LIDAR_MARGIN_M = 2.0  # range noise and the mount's offset from the ego origin come on top of max_range_m
MAX_IMAGE_PIXELS = 4096 * 4096  # per camera; larger headers are refused before decoding


class DatasetFormatError(ValueError):
    """A dataset file is missing, corrupt or does not match format v1."""


@dataclass(frozen=True)
class BevRange:
    """Bird's-eye-view range of labels and LiDAR processing (metres, ego frame); default: the model's."""

    x: tuple[float, float] = (BEV_MIN[0], BEV_MAX[0])
    y: tuple[float, float] = (BEV_MIN[1], BEV_MAX[1])
    z: tuple[float, float] = (BEV_MIN[2], BEV_MAX[2])

    def to_json(self) -> dict[str, list[float]]:
        return {"x": list(self.x), "y": list(self.y), "z": list(self.z)}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> BevRange:
        return cls(tuple(data["x"]), tuple(data["y"]), tuple(data["z"]))  # type: ignore[arg-type]


# name -> (dtype, shape with "N_d" / "P" placeholders)
LABEL_FIELDS: dict[str, tuple[type, tuple[str | int, ...]]] = {
    "points": (np.float32, ("N_d", 2, "P", 3)),
    "occ": (np.bool_, ("N_d", 2, "P")),
    "plan": (np.bool_, ("N_d", 2, "P")),
    "occ_agent": (np.uint8, ("N_d", 2, "P")),
    "intersection": (np.bool_, ("N_d",)),
    "direction": (np.bool_, ("N_d",)),
    "valid": (np.bool_, ("N_d",)),
    "target_point": (np.float32, (2,)),
    "ego_speed": (np.float32, ()),
    "target_speed": (np.float32, ()),
    "signal": (np.int64, ()),
}


@dataclass
class FrameRecord:
    """One frame as numpy arrays (no batch axis); shapes as ``LABEL_FIELDS``."""

    images: dict[str, NDArray[np.uint8]]  # camera name -> [H, W, 3]
    lidar: NDArray[np.float32]  # [N, 4]
    points: NDArray[np.float32]
    occ: NDArray[np.bool_]
    plan: NDArray[np.bool_]
    occ_agent: NDArray[np.uint8]
    intersection: NDArray[np.bool_]
    direction: NDArray[np.bool_]
    valid: NDArray[np.bool_]
    target_point: NDArray[np.float32]
    ego_speed: float
    target_speed: float
    signal: int
    extra: dict[str, Any] = field(default_factory=dict)

    def label_arrays(self) -> dict[str, NDArray[Any]]:
        return {name: np.asarray(getattr(self, name), dtype=dtype) for name, (dtype, _) in LABEL_FIELDS.items()}


def write_json(path: Path, data: Any) -> None:
    """Write ``data`` as indented, key-sorted JSON to ``path`` atomically."""
    atomic_write_text(path, json.dumps(data, indent=2, sort_keys=True) + "\n")


def read_json(path: Path) -> Any:
    """The JSON in ``path``; ``DatasetFormatError`` when it is missing or not valid JSON."""
    if not path.is_file():
        raise DatasetFormatError(f"{path}: file is missing")
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise DatasetFormatError(f"{path}: not valid JSON ({err})") from err


def check_shape(where: str, name: str, array: NDArray[Any], shape: tuple[int, ...], dtype: type) -> None:
    """``DatasetFormatError`` unless ``array`` has ``shape`` and ``dtype`` (and, if float, only finite values)."""
    if array.shape != shape:
        raise DatasetFormatError(f"{where}: field {name!r} has shape {list(array.shape)}, expected {list(shape)}")
    if array.dtype != np.dtype(dtype):
        raise DatasetFormatError(f"{where}: field {name!r} has dtype {array.dtype}, expected {np.dtype(dtype)}")
    if array.dtype.kind == "f" and not np.isfinite(array).all():
        raise DatasetFormatError(f"{where}: field {name!r} contains NaN or inf")


@dataclass(frozen=True)
class DatasetInfo:
    """The contents of ``dataset.json``."""

    root: Path
    rig: SensorRig
    n_lanes: int
    n_points: int
    bev_range: BevRange
    image_format: str
    routes: tuple[dict[str, Any], ...]
    splits: dict[str, list[str]] | None
    # set while a generator is still writing (cleared by ``DatasetWriter.finalize``): the command resuming it
    unfinished: str | None = None

    @property
    def points_per_edge(self) -> int:
        return self.n_points // 2

    def label_shape(self, name: str) -> tuple[int, ...]:
        sizes = {"N_d": self.n_lanes, "P": self.points_per_edge}
        return tuple(sizes[s] if isinstance(s, str) else s for s in LABEL_FIELDS[name][1])

    def to_json(self) -> dict[str, Any]:
        return {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "rig": self.rig.to_json(),
            "n_lanes": self.n_lanes,
            "n_points": self.n_points,
            "bev_range": self.bev_range.to_json(),
            "image_format": self.image_format,
            "routes": list(self.routes),
            "splits": self.splits,
            **({"unfinished": self.unfinished} if self.unfinished is not None else {}),
        }

    def require_finished(self) -> None:
        """``DatasetFormatError`` when a generator has not finished writing this dataset."""
        if self.unfinished is not None:
            raise DatasetFormatError(
                f"{self.root}: the dataset is unfinished (its generation stopped before the end, "
                f"{len(self.routes)} routes indexed); resume it with: {self.unfinished}"
            )


def is_count(value: Any) -> bool:
    """Whether ``value`` is an ``int`` (not a ``bool``)."""
    return isinstance(value, int) and not isinstance(value, bool)


def check_route_name(name: Any, where: str | os.PathLike[str]) -> str:
    """``name`` if it is a plain folder name (letters, digits, ``_ . + -``, no leading dot, no path separator);
    else ``DatasetFormatError``: a route may not point outside its dataset (``..``, absolute paths)."""
    if not isinstance(name, str) or not ROUTE_NAME.fullmatch(name) or name.endswith(PARTIAL_SUFFIX):
        raise DatasetFormatError(
            f"{where}: route name {name!r} is not a plain folder name inside the dataset (letters, digits and "
            "_ . + -, at most 128, not starting with a dot)"
        )
    return name


def frame_files(info: DatasetInfo, route: str, index: int) -> dict[str, Path]:
    """Paths of one frame's files, keyed ``rgb_<camera>`` (the signal camera's too), ``lidar``, ``labels``."""
    base = info.root / check_route_name(route, info.root / "dataset.json")
    stem = f"{index:04d}"
    names = [camera.name for camera in info.rig.all_cameras]
    files = {f"rgb_{name}": base / f"rgb_{name}" / f"{stem}.{info.image_format}" for name in names}
    files["lidar"] = base / "lidar" / f"{stem}.npy"
    files["labels"] = base / "labels" / f"{stem}.npz"
    return files
