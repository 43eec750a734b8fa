"""``LFPDataset``: a map-style torch Dataset over format-v1 route folders.

Each item is an ``LFPBatch`` of batch size one (see ``structures``); a
``DataLoader`` joins items with ``collate_frames``.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from lfp_lightning.core.structures import DoubleEdge, DrivingLabels, LFPBatch, SensorBatch
from lfp_lightning.data.format import (
    DatasetFormatError,
    DatasetInfo,
    FrameRecord,
    frame_files,
    read_dataset_info,
    read_frame,
    read_route_meta,
)

__all__ = ["LFPDataset", "frame_to_batch"]


def _chw(image: np.ndarray) -> torch.Tensor:
    """``[H, W, 3]`` uint8 -> ``[1, 3, H, W]`` (a copy: arrays decoded by PIL are read-only)."""
    return torch.from_numpy(np.array(image, dtype=np.uint8)).permute(2, 0, 1).contiguous()[None]


def frame_to_batch(frame: FrameRecord, info: DatasetInfo) -> LFPBatch:
    """Convert one ``FrameRecord`` into an ``LFPBatch`` of batch size 1 (validated)."""
    images = np.stack([frame.images[name] for name in info.rig.camera_names])  # [V, H, W, 3]
    lidar = torch.from_numpy(np.ascontiguousarray(frame.lidar, dtype=np.float32))
    sensors = SensorBatch(
        images=torch.from_numpy(images).permute(0, 3, 1, 2).contiguous()[None],
        intrinsics=torch.from_numpy(info.rig.intrinsics())[None],
        extrinsics=torch.from_numpy(info.rig.extrinsics())[None],
        lidar=lidar[None] if lidar.shape[0] else torch.zeros(1, 1, 4),
        lidar_counts=torch.tensor([lidar.shape[0]], dtype=torch.long),
        target_point=torch.from_numpy(np.asarray(frame.target_point, dtype=np.float32))[None],
        ego_speed=torch.tensor([frame.ego_speed], dtype=torch.float32),
        signal_image=None if info.rig.signal is None else _chw(frame.images[info.rig.signal.name]),
    )
    lanes = DoubleEdge(
        points=torch.from_numpy(np.asarray(frame.points, dtype=np.float32))[None],
        occ=torch.from_numpy(np.asarray(frame.occ, dtype=bool))[None],
        plan=torch.from_numpy(np.asarray(frame.plan, dtype=bool))[None],
        intersection=torch.from_numpy(np.asarray(frame.intersection, dtype=bool))[None],
        direction=torch.from_numpy(np.asarray(frame.direction, dtype=bool))[None],
        valid=torch.from_numpy(np.asarray(frame.valid, dtype=bool))[None],
    )
    labels = DrivingLabels(
        lanes=lanes,
        target_speed=torch.tensor([frame.target_speed], dtype=torch.float32),
        signal=torch.tensor([frame.signal], dtype=torch.long),
        occ_agent=torch.from_numpy(np.asarray(frame.occ_agent, dtype=np.uint8))[None],
    )
    return LFPBatch(sensors=sensors, labels=labels).validate()


class LFPDataset(Dataset[LFPBatch]):
    """Frames of the chosen routes of a format-v1 dataset, in route then frame order.

    Args:
        root: dataset folder (with ``dataset.json``).
        routes: route folder names to include (default: every route in ``dataset.json``).
        check_files: stat every frame file at construction, so a missing file is
            reported before training starts rather than mid-epoch.
    """

    def __init__(
        self, root: str | os.PathLike[str], routes: Sequence[str] | None = None, check_files: bool = True
    ) -> None:
        self.info = read_dataset_info(root)
        self.info.require_finished()
        known = [r["name"] for r in self.info.routes]
        chosen = list(known if routes is None else routes)
        unknown = sorted(set(chosen) - set(known))
        if unknown:
            raise DatasetFormatError(f"{Path(root) / 'dataset.json'}: routes {unknown} are not listed (known: {known})")
        self.routes = chosen
        self.index: list[tuple[str, int]] = []
        for route in chosen:
            meta = read_route_meta(self.info, route)
            for frame in range(int(meta["num_frames"])):
                if check_files:
                    for path in frame_files(self.info, route, frame).values():
                        if not path.is_file():
                            raise DatasetFormatError(f"{path}: file is missing (route {route}, frame {frame})")
                self.index.append((route, frame))

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, item: int) -> LFPBatch:
        route, frame = self.index[item]
        record = read_frame(self.info, route, frame)
        try:
            return frame_to_batch(record, self.info)
        except ValueError as err:
            raise DatasetFormatError(f"{self.info.root / route} frame {frame}: {err}") from err
