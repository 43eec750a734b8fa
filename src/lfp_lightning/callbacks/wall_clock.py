"""``WallClockCallback``: training wall-clock minutes as a logged value, carried across resumes.

Learning curves against wall-clock time (``docs/training_cpu.md``) need the
time a run has trained, not its step count. The callback logs
``wall_minutes`` (minutes spent in ``fit`` so far, validation included) at
the end of every validation epoch; the total is saved in checkpoints, so a
resumed run continues counting where the interrupted one stopped.
"""

from __future__ import annotations

import time
from typing import Any

from lightning.pytorch import Callback, LightningModule, Trainer

__all__ = ["WallClockCallback"]


class WallClockCallback(Callback):
    """Logs ``wall_minutes`` after each validation epoch (not during the sanity check)."""

    def __init__(self) -> None:
        self.previous_s = 0.0  # time of earlier, interrupted runs
        self._start: float | None = None

    def on_fit_start(self, trainer: Trainer, pl_module: LightningModule) -> None:
        self._start = time.perf_counter()

    def minutes(self) -> float:
        """Minutes trained so far, earlier runs included."""
        running = 0.0 if self._start is None else time.perf_counter() - self._start
        return (self.previous_s + running) / 60.0

    def on_validation_epoch_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        if not trainer.sanity_checking:
            pl_module.log("wall_minutes", self.minutes(), on_epoch=True)

    def state_dict(self) -> dict[str, Any]:
        return {"seconds": self.minutes() * 60.0}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.previous_s = float(state_dict["seconds"])
