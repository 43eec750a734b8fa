"""``LatencyCallback``: network latency and frames per second on validation/test batches.

The paper reports LFP's efficiency next to its accuracy (Sec. IV); this
callback measures it during ordinary validation. Only ``LFPNet.forward`` is
timed (forward hooks, CUDA synchronised; see ``capture.ForwardWatcher``), not
the loss, metrics or data loading. The first ``warmup_batches`` forwards of
an epoch are dropped (allocator and cuDNN warm-up), as long as one remains.

Logged at the end of each validation (and test) epoch, with the split prefix:

* ``{split}_latency_ms`` — median wall time of one forward call (ms);
* ``{split}_latency_ms_per_frame`` — the same divided by the batch size;
* ``{split}_fps`` — frames per second over all measured calls
  (``sum(batch sizes) / sum(seconds)``).

The last values are also kept in ``self.last`` (a dict) for scripts, e.g. the
multi-objective sweep's latency objective.
"""

from __future__ import annotations

import statistics
from typing import Any

from lfp_lightning.callbacks.capture import EvalForwardCallback

__all__ = ["LatencyCallback"]


def _batch_size(sensors: Any) -> int:
    size = getattr(sensors, "batch_size", None)
    return int(size) if size is not None else 1


class LatencyCallback(EvalForwardCallback):
    """Median forward latency (ms) and throughput (frames/s) of the network, logged per epoch.

    Args:
        warmup_batches: forwards dropped at the start of every epoch.
        log_test: also measure during ``trainer.test``.
    """

    def __init__(self, warmup_batches: int = 1, log_test: bool = True) -> None:
        if warmup_batches < 0:
            raise ValueError(f"LatencyCallback: warmup_batches must be >= 0, got {warmup_batches}")
        super().__init__(log_test)
        self.warmup_batches = warmup_batches
        self._seconds: list[float] = []
        self._frames: list[int] = []

    def _record(self, sensors: Any, output: Any, seconds: float) -> None:
        self._seconds.append(seconds)
        self._frames.append(_batch_size(sensors))

    def _reset(self) -> None:
        self._seconds, self._frames = [], []

    def _values(self, split: str) -> dict[str, float]:
        if not self._seconds:
            return {}
        drop = min(self.warmup_batches, len(self._seconds) - 1)
        seconds, frames = self._seconds[drop:], self._frames[drop:]
        median_s = statistics.median(seconds)
        per_frame = statistics.median(s / f for s, f in zip(seconds, frames, strict=True))
        return {
            f"{split}_latency_ms": 1000.0 * median_s,
            f"{split}_latency_ms_per_frame": 1000.0 * per_frame,
            f"{split}_fps": sum(frames) / max(sum(seconds), 1e-12),
        }
