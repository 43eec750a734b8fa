"""Watch the network's forward pass from a callback, without changing the module.

``LFPModule.validation_step`` returns nothing, so a callback cannot read the
``LFPOutput`` from ``outputs``. ``ForwardWatcher`` instead puts PyTorch
forward hooks on the module's network (``pl_module.net`` when present, else
the module itself) for the duration of a validation or test epoch, and hands
every ``(sensors, output, seconds)`` to a function. The timing brackets the
network's ``forward`` alone (CUDA is synchronised on both sides), so the loss
and the metrics are not counted.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import torch
from lightning.pytorch import Callback, LightningModule, Trainer
from torch import nn
from torch.utils.hooks import RemovableHandle

__all__ = ["EvalForwardCallback", "ForwardWatcher", "network_of"]

ForwardHandler = Callable[[Any, Any, float], None]


def network_of(pl_module: nn.Module) -> nn.Module:
    """The plain network inside a LightningModule (``.net`` for ``LFPModule``), else the module itself."""
    net = getattr(pl_module, "net", None)
    return net if isinstance(net, nn.Module) else pl_module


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


class EvalForwardCallback(Callback):
    """Base of callbacks that watch the network's forwards in validation (and test) epochs.

    A subclass implements ``_record(sensors, output, seconds)`` (one forward),
    ``_reset()`` (start of an epoch) and ``_values(split)`` (the epoch's values
    to log, or an empty dict when nothing was measured). The values are logged
    per epoch (not during the sanity check) and kept in ``self.last``.
    """

    def __init__(self, log_test: bool = True) -> None:
        self.log_test = log_test
        self.last: dict[str, float] = {}
        self._watcher = ForwardWatcher(self._record)

    def _record(self, sensors: Any, output: Any, seconds: float) -> None:
        raise NotImplementedError

    def _reset(self) -> None:
        raise NotImplementedError

    def _values(self, split: str) -> dict[str, float]:
        raise NotImplementedError

    def _start(self, pl_module: LightningModule) -> None:
        self._reset()
        self._watcher.attach(pl_module)

    def _finish(self, trainer: Trainer, pl_module: LightningModule, split: str) -> None:
        self._watcher.detach()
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

    def on_exception(self, trainer: Trainer, pl_module: LightningModule, exception: BaseException) -> None:
        self._watcher.detach()
