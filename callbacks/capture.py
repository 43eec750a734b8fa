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
from torch import nn
from torch.utils.hooks import RemovableHandle

__all__ = ["ForwardWatcher", "network_of"]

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

    @property
    def attached(self) -> bool:
        return bool(self._handles)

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
