"""Dataset format v1: writing, atomically: a route is written into ``NAME.partial/`` and published by renaming it.

A route folder is the unit of atomicity. Its frame files are written
straight into ``NAME.partial/`` (a temp file, rename and fsync per file
would cost a third of the writing for nothing: no reader opens a
``.partial`` folder), then ``meta.json`` atomically, then the folder is
renamed to ``NAME/``. An interrupted run leaves finished routes intact; the
half-written route is redone when the writer re-opens the folder.
``dataset.json`` is written atomically.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from functools import partial
from pathlib import Path
from typing import IO, Any

import numpy as np
from PIL import Image

from lfp_lightning.core.atomic import disk_full_error
from lfp_lightning.data.format_read import read_dataset_info, read_route_meta
from lfp_lightning.data.format_schema import (
    IMAGE_FORMATS,
    LABEL_FIELDS,
    PARTIAL_SUFFIX,
    BevRange,
    DatasetInfo,
    FrameRecord,
    check_shape,
    frame_files,
    write_json,
)
from lfp_lightning.data.rig import SensorRig

__all__ = ["DatasetWriter", "RouteWriter"]


def _write(path: Path, write: Callable[[IO[bytes]], object]) -> None:
    """Write one file of a ``.partial`` route folder in place: the folder is what is published. A full disk
    is ``no space left on device: PATH``, whatever the image or array library made of the short write."""
    try:
        with open(path, "wb") as handle:
            write(handle)
    except (OSError, RuntimeError) as err:
        full = disk_full_error(err, path)
        if full is not None:
            raise full from err
        raise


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
        self._folders: set[Path] = set()
        self.num_frames = 0

    def _check(self, frame: FrameRecord) -> None:
        where = f"route {self.name} frame {self.num_frames}"
        cameras = {camera.name: camera for camera in self.info.rig.all_cameras}
        if set(frame.images) != set(cameras):
            raise ValueError(f"{where}: cameras {sorted(frame.images)} do not match the rig {sorted(cameras)}")
        for name, image in frame.images.items():
            size = (cameras[name].height, cameras[name].width, 3)
            check_shape(where, f"images[{name!r}]", np.asarray(image), size, np.uint8)
        lidar = np.asarray(frame.lidar)
        if lidar.ndim != 2 or lidar.shape[1] != 4:
            raise ValueError(f"{where}: lidar must be [N, 4], got {list(lidar.shape)}")
        check_shape(where, "lidar", lidar, lidar.shape, np.float32)
        for name, array in frame.label_arrays().items():
            check_shape(where, name, array, self.info.label_shape(name), LABEL_FIELDS[name][0])
        if not np.array_equal(frame.label_arrays()["occ_agent"] > 0, np.asarray(frame.occ)):
            raise ValueError(f"{where}: occ_agent must be non-zero exactly where occ is True")

    def add_frame(self, frame: FrameRecord) -> None:
        """Check and write one frame (images, LiDAR, labels)."""
        self._check(frame)
        files = frame_files(self.info, self.name, self.num_frames)
        for key, path in files.items():
            files[key] = self.partial_dir / path.relative_to(self.final_dir)
            if files[key].parent not in self._folders:  # each kind's folder made once a route
                files[key].parent.mkdir(parents=True, exist_ok=True)
                self._folders.add(files[key].parent)
        signal = self.info.rig.signal
        for name, image in frame.images.items():
            full_chroma = signal is not None and name == signal.name  # a lamp is 2-3 px: no 4:2:0 subsampling
            pixels = Image.fromarray(np.asarray(image, np.uint8))
            _write(files[f"rgb_{name}"], partial(self._save_image, pixels, full_chroma))
        _write(files["lidar"], lambda f: np.save(f, np.asarray(frame.lidar, dtype=np.float32)))
        labels = frame.label_arrays()
        _write(files["labels"], lambda f: np.savez_compressed(f, **labels))  # type: ignore[arg-type]
        self.num_frames += 1

    def _save_image(self, image: Image.Image, full_chroma: bool, handle: IO[bytes]) -> None:
        if self.info.image_format == "jpg":
            image.save(handle, "JPEG", quality=self.jpeg_quality, subsampling=0 if full_chroma else -1)
        else:
            image.save(handle, "PNG")

    def close(self) -> None:
        """Write ``meta.json`` and publish the route (rename ``.partial`` away)."""
        meta = {**self.meta, "num_frames": self.num_frames, "rig": self.info.rig.to_json()}
        write_json(self.partial_dir / "meta.json", meta)
        os.replace(self.partial_dir, self.final_dir)


class DatasetWriter:
    """Creates (or re-opens, for resuming) a format-v1 dataset folder.

    Re-opening an existing folder checks that the rig, ``n_lanes``,
    ``n_points``, BEV range and image format are the same. With
    ``resume_command``, ``dataset.json`` says the dataset is unfinished (and
    how to resume it) until ``finalize``: readers then refuse it in one line.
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
        resume_command: str | None = None,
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
        info = DatasetInfo(
            self.root, rig, n_lanes, n_points, bev_range or BevRange(), image_format, (), None, resume_command
        )
        if (self.root / "dataset.json").exists():
            existing = read_dataset_info(self.root)
            for key in ("rig", "n_lanes", "n_points", "bev_range", "image_format"):
                if existing.to_json()[key] != info.to_json()[key]:
                    raise ValueError(f"{self.root / 'dataset.json'}: existing dataset has a different {key!r}")
            info = existing
            if resume_command is not None and info.unfinished != resume_command:
                info = dataclasses.replace(info, unfinished=resume_command)
                write_json(self.root / "dataset.json", info.to_json())
        else:
            write_json(self.root / "dataset.json", info.to_json())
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
        write_json(self.root / "dataset.json", info.to_json())
        self.info = info
        return info
