"""Datasets: sensor rig, format v1 reader/writer, torch Dataset and LFPDataModule.

The torch/Lightning parts (``LFPDataset``, ``frame_to_batch``,
``LFPDataModule``, ``resolve_splits``) are imported lazily so that a data
writer (e.g. a SimTown worker process) does not pay for importing Lightning.
The format's default BEV range is the model's (``lfp_lightning.core.ego.BEV_MIN`` /
``BEV_MAX``, a module without imports).
"""

from typing import TYPE_CHECKING, Any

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

if TYPE_CHECKING:
    from lfp_lightning.data.datamodule import LFPDataModule, resolve_splits
    from lfp_lightning.data.dataset import LFPDataset, frame_to_batch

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


_LAZY = {
    "LFPDataModule": "datamodule",
    "resolve_splits": "datamodule",
    "LFPDataset": "dataset",
    "frame_to_batch": "dataset",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f"lfp_lightning.data.{_LAZY[name]}"), name)
    raise AttributeError(f"module 'lfp_lightning.data' has no attribute {name!r}")
