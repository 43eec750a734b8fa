"""``LidarFeatureCountCallback``: LiDAR pillars before and after lane-level sampling.

The LFE's point (paper Sec. III-C) is that lane-level sampling keeps only
``N_d × N_p`` pillars out of every non-empty one in the sweep. This callback
reads the counts the network itself reports in ``LFPOutput.aux`` (see
``lfp_lightning.model.net``), per frame:

* ``lidar_points_in_range`` — points inside the BEV range;
* ``lidar_pillars`` — non-empty pillars of the sweep (before sampling);
* ``lidar_kept_pillars`` — ROI points that found a pillar (after sampling);
* ``lidar_unique_pillars`` — distinct pillars among the kept ones.

At the end of each validation (and test) epoch it logs their means over
frames as ``{split}_lidar_points_in_range``, ``{split}_lidar_pillars_before``,
``{split}_lidar_pillars_after``, ``{split}_lidar_pillars_unique`` and the
ratio ``{split}_lidar_pillars_kept_ratio`` (after / before, over all frames).
A camera-only network (variant C) reports none of these; then nothing is
logged and ``self.last`` stays empty.
"""

from __future__ import annotations

from typing import Any

from lfp_lightning.callbacks.capture import EvalForwardCallback

__all__ = ["AUX_KEYS", "LidarFeatureCountCallback"]

# aux key written by LFPNet -> name of the logged value
AUX_KEYS: dict[str, str] = {
    "lidar_points_in_range": "lidar_points_in_range",
    "lidar_pillars": "lidar_pillars_before",
    "lidar_kept_pillars": "lidar_pillars_after",
    "lidar_unique_pillars": "lidar_pillars_unique",
}


class LidarFeatureCountCallback(EvalForwardCallback):
    """Mean per-frame pillar counts before/after lane-level sampling, logged per epoch.

    Args:
        log_test: also count during ``trainer.test``.
    """

    def __init__(self, log_test: bool = True) -> None:
        super().__init__(log_test)
        self._sums: dict[str, float] = {}
        self._frames = 0

    def _record(self, sensors: Any, output: Any, seconds: float) -> None:
        aux = getattr(output, "aux", None) or {}
        if not all(key in aux for key in AUX_KEYS):
            return
        self._frames += int(aux["lidar_pillars"].numel())
        for key in AUX_KEYS:
            self._sums[key] = self._sums.get(key, 0.0) + float(aux[key].detach().float().sum())

    def _reset(self) -> None:
        self._sums, self._frames = {}, 0

    def _values(self, split: str) -> dict[str, float]:
        if self._frames == 0:
            return {}
        values = {f"{split}_{name}": self._sums[key] / self._frames for key, name in AUX_KEYS.items()}
        before = self._sums["lidar_pillars"]
        values[f"{split}_lidar_pillars_kept_ratio"] = self._sums["lidar_kept_pillars"] / before if before else 0.0
        return values
