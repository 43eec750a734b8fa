"""``EvaluationMetricsCallback``: offline metrics on the validation and test splits only.

Updates a ``torchmetrics`` collection (``lfp_lightning.metrics.default_metrics()``
unless another factory is given; each metric's ``update(output, batch)``)
with the network's ``LFPOutput`` of every validation/test batch (read with a
forward hook, see ``capture.ForwardWatcher``), and at the end of the epoch
logs ``collection.compute()`` flattened, with the split prefix
(``val_DS_proxy``, ``test_lane_l1``, ...). ``compute`` reduces the metric
states across processes, so the values are correct under DDP.

The sweeps use it instead of ``LFPModule(metrics=...)`` so that the
closed-form driving proxy is not also computed on every training batch, and
because metrics whose ``compute`` returns a dict cannot be logged by
``LightningModule.log_dict`` per step.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch
from lfp_lightning.callbacks.capture import ForwardWatcher
from lightning.pytorch import Callback, LightningModule, Trainer
from torchmetrics import MetricCollection

from lfp_lightning.structures import LFPBatch, LFPOutput

__all__ = ["EvaluationMetricsCallback"]


def _default_factory() -> MetricCollection:
    from lfp_lightning.metrics import default_metrics

    return default_metrics()


def _flatten(values: Any, prefix: str) -> dict[str, torch.Tensor]:
    flat: dict[str, torch.Tensor] = {}
    for key, value in values.items():
        if isinstance(value, dict):
            flat.update(_flatten(value, prefix))
        else:
            flat[f"{prefix}{key}"] = torch.as_tensor(value, dtype=torch.float32)
    return flat


class EvaluationMetricsCallback(Callback):
    """Update ``metrics_factory()`` on validation/test batches; log the flattened ``compute()`` per epoch.

    Args:
        metrics_factory: returns a fresh ``MetricCollection`` (default ``default_metrics``).
        splits: which of ``"val"``, ``"test"`` to evaluate.
    """

    def __init__(
        self, metrics_factory: Callable[[], MetricCollection] | None = None, splits: tuple[str, ...] = ("val", "test")
    ) -> None:
        unknown = set(splits) - {"val", "test"}
        if unknown:
            raise ValueError(f"EvaluationMetricsCallback: splits must be 'val' and/or 'test', got {sorted(unknown)}")
        self.metrics_factory = metrics_factory or _default_factory
        self.splits = splits
        self.last: dict[str, float] = {}
        self._metrics: dict[str, MetricCollection] = {}
        self._output: LFPOutput | None = None
        self._watcher = ForwardWatcher(self._record)

    def _record(self, sensors: Any, output: Any, seconds: float) -> None:
        self._output = output if isinstance(output, LFPOutput) else None

    def _start(self, split: str, pl_module: LightningModule) -> None:
        if split not in self.splits:
            return
        if split not in self._metrics:
            self._metrics[split] = self.metrics_factory()
        self._metrics[split] = self._metrics[split].to(pl_module.device)
        self._metrics[split].reset()
        self._output = None
        self._watcher.attach(pl_module)

    def _update(self, split: str, batch: Any) -> None:
        output, self._output = self._output, None
        if split in self.splits and output is not None and isinstance(batch, LFPBatch):
            self._metrics[split].update(output, batch)

    def _finish(self, split: str, trainer: Trainer, pl_module: LightningModule) -> None:
        self._watcher.detach()
        if split not in self.splits or trainer.sanity_checking:
            return
        values = _flatten(self._metrics[split].compute(), f"{split}_")
        self._metrics[split].reset()
        self.last = {k: float(v) for k, v in values.items()}
        pl_module.log_dict(values, on_step=False, on_epoch=True, batch_size=1)

    def on_validation_epoch_start(self, trainer: Trainer, pl_module: LightningModule) -> None:
        self._start("val", pl_module)

    def on_validation_batch_end(
        self,
        trainer: Trainer,
        pl_module: LightningModule,
        outputs: Any,
        batch: Any,
        batch_idx: int,
        dataloader_idx: int = 0,
    ) -> None:
        self._update("val", batch)

    def on_validation_epoch_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        self._finish("val", trainer, pl_module)

    def on_test_epoch_start(self, trainer: Trainer, pl_module: LightningModule) -> None:
        self._start("test", pl_module)

    def on_test_batch_end(
        self,
        trainer: Trainer,
        pl_module: LightningModule,
        outputs: Any,
        batch: Any,
        batch_idx: int,
        dataloader_idx: int = 0,
    ) -> None:
        self._update("test", batch)

    def on_test_epoch_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        self._finish("test", trainer, pl_module)

    def on_exception(self, trainer: Trainer, pl_module: LightningModule, exception: BaseException) -> None:
        self._watcher.detach()
