"""Dataset format v1: reading with checks; every problem is a one-line ``DatasetFormatError`` naming the file.

Untrusted files are checked before use: ``dataset.json`` keys and counts,
route names (no path outside the dataset), image sizes before decoding
(``MAX_IMAGE_PIXELS``), LiDAR ``float32 [N, 4]`` within the rig's range,
label shapes and dtypes (``LABEL_FIELDS``) and value ranges (metres, m/s).
"""

from __future__ import annotations

import math
import os
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from PIL import Image

from lfp_lightning.data.format_schema import (
    FORMAT_NAME,
    FORMAT_VERSION,
    IMAGE_FORMATS,
    LABEL_FIELDS,
    LANE_MARGIN_SHARE,
    LIDAR_MARGIN_M,
    MAX_IMAGE_PIXELS,
    MAX_SPEED_MPS,
    TARGET_RADIUS_M,
    BevRange,
    DatasetFormatError,
    DatasetInfo,
    FrameRecord,
    check_route_name,
    check_shape,
    frame_files,
    is_count,
    read_json,
)
from lfp_lightning.data.rig import SensorRig

__all__ = ["read_dataset_info", "read_frame", "read_labels", "read_route_meta"]


def read_dataset_info(root: str | os.PathLike[str]) -> DatasetInfo:
    """Read and check ``root/dataset.json``; raise ``DatasetFormatError`` naming the problem."""
    root = Path(root)
    if not root.is_dir():
        raise DatasetFormatError(f"{root}: dataset folder does not exist")
    path = root / "dataset.json"
    data = read_json(path)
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
        if not is_count(data[key]) or data[key] < 1:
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
        unfinished=_unfinished(path, data.get("unfinished")),
    )


def _unfinished(path: Path, value: Any) -> str | None:
    if value is not None and not isinstance(value, str):
        raise DatasetFormatError(f"{path}: 'unfinished' must be the command that resumes generation, got {value!r}")
    return value


def read_route_meta(info: DatasetInfo, route: str) -> dict[str, Any]:
    """Read ``route/meta.json`` and check that its rig matches the dataset's."""
    path = info.root / check_route_name(route, info.root / "dataset.json") / "meta.json"
    meta = read_json(path)
    if not isinstance(meta, dict) or "num_frames" not in meta:
        raise DatasetFormatError(f"{path}: missing 'num_frames'")
    if not is_count(meta["num_frames"]) or meta["num_frames"] < 0:
        raise DatasetFormatError(f"{path}: num_frames must be an integer >= 0, got {meta['num_frames']!r}")
    if meta.get("rig") != info.rig.to_json():
        raise DatasetFormatError(f"{path}: the route's sensor rig differs from dataset.json's")
    return meta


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
        check_shape(str(path), name, labels[name], info.label_shape(name), dtype)
    _check_label_values(path, labels, info.bev_range)
    return labels


def _check_label_values(path: Path, labels: Mapping[str, NDArray[Any]], bev: BevRange) -> None:
    """Ranges: lane points inside the BEV box widened by ``LANE_MARGIN_SHARE`` of its span per axis, ``occ_agent``
    non-zero exactly where ``occ``, target within ``TARGET_RADIUS_M``, speeds in [0, ``MAX_SPEED_MPS``] m/s,
    signal a ``Signal`` value."""
    points = labels["points"][labels["valid"]].reshape(-1, 3)
    for axis, (low, high) in enumerate((bev.x, bev.y, bev.z)):
        values, margin = points[:, axis], LANE_MARGIN_SHARE * (high - low)
        if values.size and (values.min() < low - margin or values.max() > high + margin):
            raise DatasetFormatError(
                f"{path}: lane points span {'xyz'[axis]} [{values.min():.1f}, {values.max():.1f}] m, outside the BEV "
                f"range [{low}, {high}] m by more than {margin:g} m"
            )
    disagree = int(np.count_nonzero((labels["occ_agent"] > 0) != labels["occ"]))
    if disagree:
        raise DatasetFormatError(f"{path}: occ_agent is non-zero where occ is False or zero where occ is True "
                                 f"at {disagree} stations")  # fmt: skip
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
    images = {c.name: _read_image(files[f"rgb_{c.name}"], (c.height, c.width)) for c in info.rig.all_cameras}
    lidar_spec = info.rig.lidar
    reach = lidar_spec.max_range_m + float(np.linalg.norm(lidar_spec.mount[:3, 3])) + LIDAR_MARGIN_M
    lidar = _read_lidar(files["lidar"], reach)
    labels = _read_labels(files["labels"], info)
    scalars = {"ego_speed": float, "target_speed": float, "signal": int}
    values: dict[str, Any] = {k: (scalars[k](v) if k in scalars else v) for k, v in labels.items() if k in LABEL_FIELDS}
    return FrameRecord(images=images, lidar=lidar, **values)
