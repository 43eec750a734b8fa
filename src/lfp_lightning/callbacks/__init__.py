"""Lightning callbacks of lfp-lightning, importable as ``lfp_lightning.callbacks``.

* ``LanePlotCallback`` — paper-style figure (cameras with projected predicted
  lanes, BEV of GT vs prediction) to disk and to image-taking loggers.
* ``LatencyCallback`` — forward latency (ms) and frames per second.
* ``LidarFeatureCountCallback`` — LiDAR pillars before/after lane-level sampling.
* ``FusionWeightCallback`` — the CQF fusion weights α, β used, per lane slot.
* ``WallClockCallback`` — training wall-clock minutes, logged and kept across resumes.
* ``pruning_callback`` / ``StrictPruningCallback`` — Optuna pruning glue
  (needs the ``sweeps`` extra; imported lazily).
"""

from __future__ import annotations

from typing import Any

from lfp_lightning.callbacks.fusion_weights import FusionWeightCallback
from lfp_lightning.callbacks.lane_plot import LanePlotCallback, lane_figure
from lfp_lightning.callbacks.latency import LatencyCallback
from lfp_lightning.callbacks.lidar_counts import LidarFeatureCountCallback
from lfp_lightning.callbacks.wall_clock import WallClockCallback

__all__ = [
    "FusionWeightCallback",
    "LanePlotCallback",
    "LatencyCallback",
    "LidarFeatureCountCallback",
    "StrictPruningCallback",
    "WallClockCallback",
    "lane_figure",
    "pruning_callback",
]


def __getattr__(name: str) -> Any:
    if name in ("StrictPruningCallback", "pruning_callback"):
        from lfp_lightning.callbacks import pruning

        return getattr(pruning, name)
    raise AttributeError(f"module 'lfp_lightning.callbacks' has no attribute {name!r}")
