"""``LineProgressBar``: Lightning's progress as plain lines, for output that is not a terminal."""

from __future__ import annotations

import sys
import time
from typing import Any

from lightning.pytorch import LightningModule, Trainer
from lightning.pytorch.callbacks import ProgressBar

from lfp_lightning.core.progress import LINE_INTERVAL_S

__all__ = ["LineProgressBar"]


class LineProgressBar(ProgressBar):
    """One line per ``interval_s`` seconds of training (epoch, step of the epoch, steps/s, the logged loss) and
    one after each validation with its metrics; no carriage returns. ``lfp fit|validate|test`` install it in
    place of Lightning's tqdm bar when stderr is not a terminal."""

    def __init__(self, interval_s: float = LINE_INTERVAL_S) -> None:
        super().__init__()
        self.interval_s = interval_s
        self._enabled = True
        self._last = 0.0
        self._epoch_start = 0.0

    def disable(self) -> None:
        self._enabled = False

    def enable(self) -> None:
        self._enabled = True

    def _print(self, text: str) -> None:
        if self._enabled:
            print(text, file=sys.stderr, flush=True)

    def on_train_epoch_start(self, trainer: Trainer, pl_module: LightningModule) -> None:
        self._epoch_start = self._last = time.monotonic()

    def on_train_batch_end(
        self, trainer: Trainer, pl_module: LightningModule, outputs: Any, batch: Any, batch_idx: int
    ) -> None:
        now = time.monotonic()
        if now - self._last < self.interval_s:
            return
        self._last = now
        steps = batch_idx + 1
        rate = steps / max(now - self._epoch_start, 1e-9)
        loss = trainer.callback_metrics.get("train_loss_step")
        text = f" loss {float(loss):.2f}" if loss is not None else ""
        total = self.total_train_batches
        of = f"/{int(total)}" if isinstance(total, (int, float)) and total != float("inf") else ""
        self._print(f"epoch {trainer.current_epoch}: step {steps}{of} ({rate:.2f} steps/s){text}")

    def on_validation_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        if trainer.sanity_checking:
            return
        shown = {k: float(v) for k, v in trainer.callback_metrics.items() if k.startswith("val_") and v.numel() == 1}
        keys = [k for k in ("val_loss", "val_lane_l1", "val_f1_plan", "val_signal_acc", "val_DS_proxy") if k in shown]
        values = ", ".join(f"{k} {shown[k]:.3f}" for k in keys)
        self._print(f"epoch {trainer.current_epoch}: validation {values}")
