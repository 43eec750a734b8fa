"""Dataset format v1: route folders of camera images, LiDAR scans and labels.

Layout (documented in ``docs/dataset_format.md``)::

    DATASET/
      dataset.json                     format name + version, sensor rig, BEV range, N_d, N_p, routes, splits
      route_0000/
        meta.json                      town, weather, seed, number of frames, rig (K and T per camera)
        rgb_{front,left,right,rear}/0000.jpg
        lidar/0000.npy                 float32 [N, 4]: x, y, z (ego frame, metres), intensity
        labels/0000.npz                double-edge + driving labels of the frame

Every file is written atomically (temp file, then ``os.replace``); a route is
written into ``route_XXXX.partial/`` and renamed when complete, so an
interrupted run leaves finished routes intact and the half-written one is
redone.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import zipfile
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import IO, Any

import numpy as np
from numpy.typing import NDArray
from PIL import Image

from lfp_lightning.atomic import atomic_write, atomic_write_text
from lfp_lightning.data.rig import SensorRig
from lfp_lightning.ego import BEV_MAX, BEV_MIN

__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "LABEL_FIELDS",
    "BevRange",
    "DatasetFormatError",
    "DatasetInfo",
    "DatasetWriter",
    "FrameRecord",
    "RouteWriter",
    "read_dataset_info",
    "read_frame",
    "read_labels",
    "read_route_meta",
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


def _write_json(path: Path, data: Any) -> None:
    atomic_write_text(path, json.dumps(data, indent=2, sort_keys=True) + "\n")


def _read_json(path: Path) -> Any:
    if not path.is_file():
        raise DatasetFormatError(f"{path}: file is missing")
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise DatasetFormatError(f"{path}: not valid JSON ({err})") from err


def _check_shape(where: str, name: str, array: NDArray[Any], shape: tuple[int, ...], dtype: type) -> None:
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
        }


def read_dataset_info(root: str | os.PathLike[str]) -> DatasetInfo:
    """Read and check ``root/dataset.json``; raise ``DatasetFormatError`` naming the problem."""
    root = Path(root)
    if not root.is_dir():
        raise DatasetFormatError(f"{root}: dataset folder does not exist")
    path = root / "dataset.json"
    data = _read_json(path)
    if not isinstance(data, dict):
        raise DatasetFormatError(f"{path}: expected a JSON object, got a JSON {type(data).__name__}")
    if data.get("format") != FORMAT_NAME:
        raise DatasetFormatError(f"{path}: 'format' must be {FORMAT_NAME!r}, got {data.get('format')!r}")
    if data.get("version") != FORMAT_VERSION:
        raise DatasetFormatError(
            f"{path}: format version {data.get('version')!r} is not supported (this reader reads version "
            f"{FORMAT_VERSION})"
        )
    missing = {"rig", "n_lanes", "n_points", "bev_range", "image_format", "routes"} - set(data)
    if missing:
        raise DatasetFormatError(f"{path}: missing keys {sorted(missing)}")
    if data["image_format"] not in IMAGE_FORMATS:
        raise DatasetFormatError(f"{path}: image_format must be one of {IMAGE_FORMATS}, got {data['image_format']!r}")
    for key in ("n_lanes", "n_points"):
        if not _is_count(data[key]) or data[key] < 1:
            raise DatasetFormatError(f"{path}: {key} must be a positive integer, got {data[key]!r}")
    if int(data["n_points"]) % 2:
        raise DatasetFormatError(f"{path}: n_points must be even (two edges), got {data['n_points']}")
    routes = data["routes"]
    if not isinstance(routes, list) or not all(isinstance(r, dict) for r in routes):
        raise DatasetFormatError(f"{path}: 'routes' must be a list of objects with a 'name'")
    for entry in routes:
        check_route_name(entry.get("name"), path)
    splits = data.get("splits")
    if splits is not None and not (
        isinstance(splits, dict)
        and all(isinstance(v, list) and all(isinstance(n, str) for n in v) for v in splits.values())
    ):
        raise DatasetFormatError(f"{path}: 'splits' must map split names to lists of route or town names")
    try:
        rig = SensorRig.from_json(data["rig"])
        bev = BevRange.from_json(data["bev_range"])
    except (KeyError, TypeError, ValueError) as err:
        raise DatasetFormatError(f"{path}: bad 'rig' or 'bev_range': {err}") from err
    return DatasetInfo(
        root=root,
        rig=rig,
        n_lanes=int(data["n_lanes"]),
        n_points=int(data["n_points"]),
        bev_range=bev,
        image_format=data["image_format"],
        routes=tuple(routes),
        splits=splits,
    )


def _is_count(value: Any) -> bool:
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


def read_route_meta(info: DatasetInfo, route: str) -> dict[str, Any]:
    """Read ``route/meta.json`` and check that its rig matches the dataset's."""
    path = info.root / check_route_name(route, info.root / "dataset.json") / "meta.json"
    meta = _read_json(path)
    if not isinstance(meta, dict) or "num_frames" not in meta:
        raise DatasetFormatError(f"{path}: missing 'num_frames'")
    if not _is_count(meta["num_frames"]) or meta["num_frames"] < 0:
        raise DatasetFormatError(f"{path}: num_frames must be an integer >= 0, got {meta['num_frames']!r}")
    if meta.get("rig") != info.rig.to_json():
        raise DatasetFormatError(f"{path}: the route's sensor rig differs from dataset.json's")
    return meta


def frame_files(info: DatasetInfo, route: str, index: int) -> dict[str, Path]:
    """Paths of one frame's files, keyed ``rgb_<camera>``, ``lidar``, ``labels``."""
    base = info.root / check_route_name(route, info.root / "dataset.json")
    stem = f"{index:04d}"
    files = {f"rgb_{name}": base / f"rgb_{name}" / f"{stem}.{info.image_format}" for name in info.rig.camera_names}
    files["lidar"] = base / "lidar" / f"{stem}.npy"
    files["labels"] = base / "labels" / f"{stem}.npz"
    return files


def _read_image(path: Path, expected: tuple[int, int]) -> NDArray[np.uint8]:
    if not path.is_file():
        camera = path.parent.name.removeprefix("rgb_")
        raise DatasetFormatError(f"{path}: missing image of camera {camera!r}")
    try:
        with Image.open(path) as image:
            width, height = image.size
            if width * height > MAX_IMAGE_PIXELS or (height, width) != expected:
                raise DatasetFormatError(
                    f"{path}: image is {width}x{height}, expected {expected[1]}x{expected[0]} (not decoded)"
                )
            image.load()
            array = np.asarray(image.convert("RGB"), dtype=np.uint8)
    except (OSError, SyntaxError, ValueError, Image.DecompressionBombError) as err:
        if isinstance(err, DatasetFormatError):
            raise
        raise DatasetFormatError(f"{path}: corrupt image ({type(err).__name__}: {err})") from err
    if array.shape[:2] != expected:
        raise DatasetFormatError(
            f"{path}: image is {array.shape[1]}x{array.shape[0]}, expected {expected[1]}x{expected[0]}"
        )
    return array


def _read_lidar(path: Path, max_range_m: float = math.inf) -> NDArray[np.float32]:
    if not path.is_file():
        raise DatasetFormatError(f"{path}: missing LiDAR scan")
    try:
        scan = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as err:
        raise DatasetFormatError(f"{path}: corrupt or truncated .npy ({err})") from err
    if scan.ndim != 2 or scan.shape[1] != 4 or scan.dtype != np.float32:
        raise DatasetFormatError(f"{path}: LiDAR must be float32 [N, 4], got {scan.dtype} {list(scan.shape)}")
    if not np.isfinite(scan).all():
        raise DatasetFormatError(f"{path}: LiDAR contains NaN or inf")
    if scan.shape[0]:
        farthest = float(np.sqrt(np.square(scan[:, :3], dtype=np.float64).sum(1)).max())
        if farthest > max_range_m:
            raise DatasetFormatError(
                f"{path}: a LiDAR point lies {farthest:.1f} m from the ego, beyond the rig's range "
                f"({max_range_m:.1f} m with margin)"
            )
    return scan


def _read_labels(path: Path, info: DatasetInfo) -> dict[str, NDArray[Any]]:
    if not path.is_file():
        raise DatasetFormatError(f"{path}: missing labels")
    try:
        with np.load(path, allow_pickle=False) as archive:
            labels = {name: archive[name] for name in archive.files}
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as err:
        raise DatasetFormatError(f"{path}: corrupt or truncated .npz ({err})") from err
    missing = set(LABEL_FIELDS) - set(labels)
    if missing:
        raise DatasetFormatError(f"{path}: missing label fields {sorted(missing)}")
    for name, (dtype, _) in LABEL_FIELDS.items():
        _check_shape(str(path), name, labels[name], info.label_shape(name), dtype)
    _check_label_values(path, labels, info.bev_range)
    return labels


def _check_label_values(path: Path, labels: Mapping[str, NDArray[Any]], bev: BevRange) -> None:
    """Ranges: lane points inside the BEV box widened by ``LANE_MARGIN_SHARE`` of its span per axis, target
    within ``TARGET_RADIUS_M``, speeds in [0, ``MAX_SPEED_MPS``] m/s, signal a ``Signal`` value."""
    points = labels["points"][labels["valid"]].reshape(-1, 3)
    for axis, (low, high) in enumerate((bev.x, bev.y, bev.z)):
        values, margin = points[:, axis], LANE_MARGIN_SHARE * (high - low)
        if values.size and (values.min() < low - margin or values.max() > high + margin):
            raise DatasetFormatError(
                f"{path}: lane points span {'xyz'[axis]} [{values.min():.1f}, {values.max():.1f}] m, outside the BEV "
                f"range [{low}, {high}] m by more than {margin:g} m"
            )
    distance = float(np.hypot(*labels["target_point"].astype(np.float64)))
    if distance > TARGET_RADIUS_M:
        raise DatasetFormatError(f"{path}: target_point is {distance:.0f} m away (more than {TARGET_RADIUS_M:.0f} m)")
    for name in ("ego_speed", "target_speed"):
        if not 0.0 <= float(labels[name]) <= MAX_SPEED_MPS:
            raise DatasetFormatError(f"{path}: {name} {float(labels[name])} m/s is outside [0, {MAX_SPEED_MPS}]")
    if int(labels["signal"]) not in range(4):
        raise DatasetFormatError(f"{path}: signal {int(labels['signal'])} is not 0 (none) .. 3 (red)")


def read_labels(info: DatasetInfo, route: str, index: int) -> dict[str, NDArray[Any]]:
    """Only the checked label arrays of one frame (no images or LiDAR read); ``DatasetFormatError`` on a bad file."""
    return _read_labels(frame_files(info, route, index)["labels"], info)


def read_frame(info: DatasetInfo, route: str, index: int) -> FrameRecord:
    """Read and check one frame; raise ``DatasetFormatError`` naming the bad file."""
    files = frame_files(info, route, index)
    images = {name: _read_image(files[f"rgb_{name}"], info.rig.image_size) for name in info.rig.camera_names}
    lidar_spec = info.rig.lidar
    reach = lidar_spec.max_range_m + float(np.linalg.norm(lidar_spec.mount[:3, 3])) + LIDAR_MARGIN_M
    lidar = _read_lidar(files["lidar"], reach)
    labels = _read_labels(files["labels"], info)
    scalars = {"ego_speed": float, "target_speed": float, "signal": int}
    values: dict[str, Any] = {k: (scalars[k](v) if k in scalars else v) for k, v in labels.items() if k in LABEL_FIELDS}
    return FrameRecord(images=images, lidar=lidar, **values)


class RouteWriter:
    """Writes the frames of one route into ``NAME.partial/``; ``close()`` renames it to ``NAME/``."""

    def __init__(self, info: DatasetInfo, name: str, meta: Mapping[str, Any], jpeg_quality: int = 95) -> None:
        if not name or "/" in name or name.endswith(PARTIAL_SUFFIX):
            raise ValueError(f"route name must be a plain folder name, got {name!r}")
        self.info, self.name, self.meta, self.jpeg_quality = info, name, dict(meta), jpeg_quality
        self.final_dir = info.root / name
        self.partial_dir = info.root / (name + PARTIAL_SUFFIX)
        if self.final_dir.exists():
            raise FileExistsError(f"{self.final_dir}: route already written")
        if self.partial_dir.exists():
            shutil.rmtree(self.partial_dir)  # a half-written route from an interrupted run is redone
        self.partial_dir.mkdir(parents=True)
        self.num_frames = 0

    def _check(self, frame: FrameRecord) -> None:
        where = f"route {self.name} frame {self.num_frames}"
        expected_names = set(self.info.rig.camera_names)
        if set(frame.images) != expected_names:
            raise ValueError(f"{where}: cameras {sorted(frame.images)} do not match the rig {sorted(expected_names)}")
        height, width = self.info.rig.image_size
        for name, image in frame.images.items():
            _check_shape(where, f"images[{name!r}]", np.asarray(image), (height, width, 3), np.uint8)
        lidar = np.asarray(frame.lidar)
        if lidar.ndim != 2 or lidar.shape[1] != 4:
            raise ValueError(f"{where}: lidar must be [N, 4], got {list(lidar.shape)}")
        _check_shape(where, "lidar", lidar, lidar.shape, np.float32)
        for name, array in frame.label_arrays().items():
            _check_shape(where, name, array, self.info.label_shape(name), LABEL_FIELDS[name][0])
        if not np.array_equal(frame.label_arrays()["occ_agent"] > 0, np.asarray(frame.occ)):
            raise ValueError(f"{where}: occ_agent must be non-zero exactly where occ is True")

    def add_frame(self, frame: FrameRecord) -> None:
        """Check and write one frame (images, LiDAR, labels)."""
        self._check(frame)
        files = frame_files(self.info, self.name, self.num_frames)
        for key, path in files.items():
            files[key] = self.partial_dir / path.relative_to(self.final_dir)
        for name, image in frame.images.items():
            atomic_write(files[f"rgb_{name}"], partial(self._save_image, Image.fromarray(np.asarray(image, np.uint8))))
        atomic_write(files["lidar"], lambda f: np.save(f, np.asarray(frame.lidar, dtype=np.float32)))
        labels = frame.label_arrays()
        atomic_write(files["labels"], lambda f: np.savez_compressed(f, **labels))  # type: ignore[arg-type]
        self.num_frames += 1

    def _save_image(self, image: Image.Image, handle: IO[bytes]) -> None:
        if self.info.image_format == "jpg":
            image.save(handle, "JPEG", quality=self.jpeg_quality)
        else:
            image.save(handle, "PNG")

    def close(self) -> None:
        """Write ``meta.json`` and publish the route (rename ``.partial`` away)."""
        meta = {**self.meta, "num_frames": self.num_frames, "rig": self.info.rig.to_json()}
        _write_json(self.partial_dir / "meta.json", meta)
        os.replace(self.partial_dir, self.final_dir)


class DatasetWriter:
    """Creates (or re-opens, for resuming) a format-v1 dataset folder.

    Re-opening an existing folder checks that the rig, ``n_lanes``,
    ``n_points``, BEV range and image format are the same.
    """

    def __init__(
        self,
        root: str | os.PathLike[str],
        rig: SensorRig,
        n_lanes: int = 12,
        n_points: int = 20,
        bev_range: BevRange | None = None,
        image_format: str = "jpg",
        jpeg_quality: int = 95,
    ) -> None:
        if image_format not in IMAGE_FORMATS:
            raise ValueError(f"image_format must be one of {IMAGE_FORMATS}, got {image_format!r}")
        if n_lanes <= 0 or n_points <= 0 or n_points % 2:
            raise ValueError(f"n_lanes must be > 0 and n_points even and > 0, got {n_lanes}, {n_points}")
        self.root = Path(root)
        try:
            self.root.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise ValueError(f"{self.root}: cannot create the dataset folder ({err.strerror})") from err
        if not os.access(self.root, os.W_OK):
            raise ValueError(f"{self.root}: dataset folder is not writable")
        self.jpeg_quality = jpeg_quality
        info = DatasetInfo(self.root, rig, n_lanes, n_points, bev_range or BevRange(), image_format, (), None)
        if (self.root / "dataset.json").exists():
            existing = read_dataset_info(self.root)
            for key in ("rig", "n_lanes", "n_points", "bev_range", "image_format"):
                if existing.to_json()[key] != info.to_json()[key]:
                    raise ValueError(f"{self.root / 'dataset.json'}: existing dataset has a different {key!r}")
            info = existing
        else:
            _write_json(self.root / "dataset.json", info.to_json())
        self.info = info

    def completed_routes(self) -> set[str]:
        """Names of finished routes (folders with ``meta.json``, not ``.partial``)."""
        return {
            p.name
            for p in self.root.iterdir()
            if p.is_dir() and not p.name.endswith(PARTIAL_SUFFIX) and (p / "meta.json").is_file()
        }

    def route_writer(self, name: str, meta: Mapping[str, Any]) -> RouteWriter:
        return RouteWriter(self.info, name, meta, self.jpeg_quality)

    @contextmanager
    def route(self, name: str, meta: Mapping[str, Any]) -> Iterator[RouteWriter]:
        """Context manager: frames added inside are published on a clean exit only."""
        writer = self.route_writer(name, meta)
        yield writer
        writer.close()

    def finalize(self, splits: Mapping[str, list[str]] | None = None) -> DatasetInfo:
        """Index the finished routes in ``dataset.json`` (with optional splits) and return the info."""
        routes = []
        for name in sorted(self.completed_routes()):
            meta = read_route_meta(self.info, name)
            entry = {"name": name, "num_frames": meta["num_frames"]}
            entry.update({k: meta[k] for k in ("town", "weather", "seed") if k in meta})
            routes.append(entry)
        info = DatasetInfo(
            self.root,
            self.info.rig,
            self.info.n_lanes,
            self.info.n_points,
            self.info.bev_range,
            self.info.image_format,
            tuple(routes),
            {k: list(v) for k, v in splits.items()} if splits is not None else self.info.splits,
        )
        _write_json(self.root / "dataset.json", info.to_json())
        self.info = info
        return info
