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

The schema is ``format_schema``, checked reading ``format_read`` and atomic
writing ``format_write``; this module re-exports their public names.
"""

from __future__ import annotations

from lfp_lightning.data.format_read import read_dataset_info, read_frame, read_labels, read_route_meta
from lfp_lightning.data.format_schema import (
    FORMAT_NAME,
    FORMAT_VERSION,
    IMAGE_FORMATS,
    LABEL_FIELDS,
    LANE_MARGIN_SHARE,
    LIDAR_MARGIN_M,
    MAX_IMAGE_PIXELS,
    MAX_SPEED_MPS,
    PARTIAL_SUFFIX,
    ROUTE_NAME,
    TARGET_RADIUS_M,
    BevRange,
    DatasetFormatError,
    DatasetInfo,
    FrameRecord,
    check_route_name,
    frame_files,
)
from lfp_lightning.data.format_write import DatasetWriter, RouteWriter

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
    "DatasetWriter",
    "FrameRecord",
    "RouteWriter",
    "check_route_name",
    "frame_files",
    "read_dataset_info",
    "read_frame",
    "read_labels",
    "read_route_meta",
]
