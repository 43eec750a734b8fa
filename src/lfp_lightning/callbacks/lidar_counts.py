"""``LidarFeatureCountCallback``: LiDAR pillars before and after lane-level sampling.

The LFE's point (paper Sec. III-C) is that lane-level sampling keeps only
``N_d × N_p`` pillars out of every non-empty one in the sweep. This callback
reads the counts the network itself reports, ``LFPOutput.lidar``
(``lfp_lightning.core.structures.LidarDiagnostics``), from the ``StepOutput`` each
validation/test step returns, per frame:

* ``points_in_range`` — points inside the BEV range;
* ``pillars`` — non-empty pillars of the sweep (before sampling);
* ``kept_pillars`` — ROI points that found a pillar (after sampling);
* ``unique_pillars`` — distinct pillars among the kept ones.

At the end of each validation (and test) epoch it logs their means over
frames as ``{split}_lidar_points_in_range``, ``{split}_lidar_pillars_before``,
``{split}_lidar_pillars_after``, ``{split}_lidar_pillars_unique`` and the
ratio ``{split}_lidar_pillars_kept_ratio`` (after / before, over all frames).
A camera-only network (variant C) reports none of these; then nothing is
logged and ``self.last`` stays empty.
"""

from __future__ import annotations

from typing import Any

from lfp_lightning.callbacks.capture import EvalOutputsCallback, step_output

__all__ = ["LOGGED_NAMES", "LidarFeatureCountCallback"]

# LidarDiagnostics field -> name of the logged value
LOGGED_NAMES: dict[str, str] = {
    "points_in_range": "lidar_points_in_range",
    "pillars": "lidar_pillars_before",
    "kept_pillars": "lidar_pillars_after",
    "unique_pillars": "lidar_pillars_unique",
}


class LidarFeatureCountCallback(EvalOutputsCallback):
    """Mean per-frame pillar counts before/after lane-level sampling, logged per epoch.

    Args:
        log_test: also count during ``trainer.test``.
    """

    def __init__(self, log_test: bool = True) -> None:
        super().__init__(log_test)
        self._sums: dict[str, float] = {}
        self._frames = 0

    def _record(self, outputs: Any) -> None:
        step = step_output(outputs)
        lidar = step.output.lidar if step is not None else None
        if lidar is None:
            return
        self._frames += lidar.batch_size
        for field in LOGGED_NAMES:
            self._sums[field] = self._sums.get(field, 0.0) + float(getattr(lidar, field).detach().float().sum())

    def _reset(self) -> None:
        self._sums, self._frames = {}, 0

    def _values(self, split: str) -> dict[str, float]:
        if self._frames == 0:
            return {}
        values = {f"{split}_{name}": self._sums[field] / self._frames for field, name in LOGGED_NAMES.items()}
        before = self._sums["pillars"]
        values[f"{split}_lidar_pillars_kept_ratio"] = self._sums["kept_pillars"] / before if before else 0.0
        return values
