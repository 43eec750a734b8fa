"""Datasets: sensor rig, format v1 reader/writer, torch Dataset and LFPDataModule."""

from lfp_lightning.data.datamodule import LFPDataModule, resolve_splits
from lfp_lightning.data.dataset import LFPDataset, frame_to_batch
from lfp_lightning.data.format import (
    BevRange,
    DatasetFormatError,
    DatasetInfo,
    DatasetWriter,
    FrameRecord,
    read_dataset_info,
    read_frame,
)
from lfp_lightning.data.rig import CameraSpec, LidarSpec, SensorRig

__all__ = [
    "BevRange",
    "CameraSpec",
    "DatasetFormatError",
    "DatasetInfo",
    "DatasetWriter",
    "FrameRecord",
    "LFPDataModule",
    "LFPDataset",
    "LidarSpec",
    "SensorRig",
    "frame_to_batch",
    "read_dataset_info",
    "read_frame",
    "resolve_splits",
]
