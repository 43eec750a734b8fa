"""Per-epoch evaluation callbacks, and timing the network's forward pass from a callback.

``LFPModule``'s validation and test steps return a ``StepOutput`` (output,
batch, pairing); callbacks that need the prediction read it from the
``outputs`` of ``on_validation_batch_end``/``on_test_batch_end``
(``step_output``). ``EvalEpochCallback`` is the shared epoch bookkeeping:
reset at the epoch start, log the epoch's values at its end.

Only timing needs more: ``ForwardWatcher`` puts PyTorch forward hooks on the
module's network (``pl_module.net`` when present, else the module itself) for
the duration of a validation or test epoch, and hands every ``(sensors,
output, seconds)`` to a function. The timing brackets the network's
``forward`` alone (CUDA is synchronised on both sides), so the loss and the
metrics are not counted (``EvalForwardCallback``, ``LatencyCallback``).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import torch
from lightning.pytorch import Callback, LightningModule, Trainer
from torch import nn
from torch.utils.hooks import RemovableHandle

from lfp_lightning.core.structures import StepOutput

__all__ = ["EvalEpochCallback", "EvalForwardCallback", "ForwardWatcher", "network_of", "step_output"]

ForwardHandler = Callable[[Any, Any, float], None]


def network_of(pl_module: nn.Module) -> nn.Module:
    """The plain network inside a LightningModule (``.net`` for ``LFPModule``), else the module itself."""
    net = getattr(pl_module, "net", None)
    return net if isinstance(net, nn.Module) else pl_module


def step_output(outputs: Any) -> StepOutput | None:
    """The ``StepOutput`` a validation/test step returned (``outputs`` of ``on_*_batch_end``), else None."""
    return outputs if isinstance(outputs, StepOutput) else None


def _synchronize(module: nn.Module) -> None:
    parameter = next(module.parameters(), None)
    if parameter is not None and parameter.device.type == "cuda":
        torch.cuda.synchronize(parameter.device)


class ForwardWatcher:
    """Forward pre/post hooks on a network that call ``handler(inputs[0], output, seconds)``."""

    def __init__(self, handler: ForwardHandler) -> None:
        self.handler = handler
        self._handles: list[RemovableHandle] = []
        self._start: float | None = None

    def attach(self, pl_module: nn.Module) -> None:
        """Hook ``network_of(pl_module)``; attaching twice is a no-op."""
        if self._handles:
            return
        net = network_of(pl_module)

        def before(module: nn.Module, args: tuple[Any, ...]) -> None:
            _synchronize(module)
            self._start = time.perf_counter()

        def after(module: nn.Module, args: tuple[Any, ...], output: Any) -> None:
            _synchronize(module)
            start, self._start = self._start, None
            if start is None:
                return
            self.handler(args[0] if args else None, output, time.perf_counter() - start)

        self._handles = [net.register_forward_pre_hook(before), net.register_forward_hook(after)]

    def detach(self) -> None:
        for handle in self._handles:
            handle.remove()
        self._handles = []
        self._start = None


class EvalEpochCallback(Callback):
    """Base of callbacks that measure something over validation (and test) epochs.

    A subclass implements ``_reset()`` (start of an epoch) and ``_values(split)`` (the epoch's values to log,
    or an empty dict when nothing was measured), and gathers its measurements in between (from the steps'
    ``outputs``, or with a ``ForwardWatcher``). The values are logged per epoch (not during the sanity check)
    and kept in ``self.last``.
    """

    def __init__(self, log_test: bool = True) -> None:
        self.log_test = log_test
        self.last: dict[str, float] = {}

    def _reset(self) -> None:
        raise NotImplementedError

    def _values(self, split: str) -> dict[str, float]:
        raise NotImplementedError

    def _start(self, pl_module: LightningModule) -> None:
        self._reset()

    def _finish(self, trainer: Trainer, pl_module: LightningModule, split: str) -> None:
        if trainer.sanity_checking:
            return
        values = self._values(split)
        if not values:
            return
        self.last = dict(values)
        for name, value in values.items():
            pl_module.log(name, value, on_step=False, on_epoch=True, batch_size=1)

    def on_validation_epoch_start(self, trainer: Trainer, pl_module: LightningModule) -> None:
        self._start(pl_module)

    def on_validation_epoch_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        self._finish(trainer, pl_module, "val")

    def on_test_epoch_start(self, trainer: Trainer, pl_module: LightningModule) -> None:
        if self.log_test:
            self._start(pl_module)

    def on_test_epoch_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        if self.log_test:
            self._finish(trainer, pl_module, "test")


class EvalOutputsCallback(EvalEpochCallback):
    """An ``EvalEpochCallback`` that reads each validation (and test) step's ``outputs``: ``_record(outputs)``."""

    def _record(self, outputs: Any) -> None:
        raise NotImplementedError

    def on_validation_batch_end(
        self,
        trainer: Trainer,
        pl_module: LightningModule,
        outputs: Any,
        batch: Any,
        batch_idx: int,
        dataloader_idx: int = 0,
    ) -> None:
        self._record(outputs)

    def on_test_batch_end(
        self,
        trainer: Trainer,
        pl_module: LightningModule,
        outputs: Any,
        batch: Any,
        batch_idx: int,
        dataloader_idx: int = 0,
    ) -> None:
        if self.log_test:
            self._record(outputs)


class EvalForwardCallback(EvalEpochCallback):
    """An ``EvalEpochCallback`` that times the network's forwards: ``_record(sensors, output, seconds)`` per call.

    Hooks are for timing only; a callback that needs the prediction reads the steps' ``outputs`` instead.
    """

    def __init__(self, log_test: bool = True) -> None:
        super().__init__(log_test)
        self._watcher = ForwardWatcher(self._record)

    def _record(self, sensors: Any, output: Any, seconds: float) -> None:
        raise NotImplementedError

    def _start(self, pl_module: LightningModule) -> None:
        super()._start(pl_module)
        self._watcher.attach(pl_module)

    def _finish(self, trainer: Trainer, pl_module: LightningModule, split: str) -> None:
        self._watcher.detach()
        super()._finish(trainer, pl_module, split)

    def on_exception(self, trainer: Trainer, pl_module: LightningModule, exception: BaseException) -> None:
        self._watcher.detach()
