"""Opt-in CPU kernels: hand-written oneDNN paths and allocator tuning, off unless switched on.

The default inference path is plain PyTorch (``nn.Transformer`` and ``F.linear`` / ``F.scaled_dot_product_attention``
through ``model.transformer_inference``, torchvision's convolutions). What this subpackage adds was measured
to help on the project's 2-core AMD EPYC host (docs/model.md, "Opt-in CPU kernels"):

* ``onednn``: ``OneDnnConv2d``, a ``Conv2d`` that calls ``torch.mkldnn_convolution`` where PyTorch's dispatch
  would run a 1x1 convolution on one thread as a GEMM (ResNet-50's trunk 1.18 -> 0.83 s);
* ``linear``: oneDNN's inner product (``torch.ops.mkldnn._linear_pointwise``, a private operator) for the
  transformer blocks' larger linears;
* ``attention``: attention as two grouped oneDNN convolutions around an unshifted base-2 softmax;
* ``malloc``: glibc's ``mallopt`` through ctypes, so that freed heap memory is kept for the next forward.

Switch it on with ``LFP_ACCEL=1`` in the environment (read when this module is first imported: the ``lfp``
command, its closed-loop workers, a notebook) or ``enable()`` in process; ``apply(module)`` then swaps a built
model's convolutions for ``OneDnnConv2d`` (the ``lfp`` agents and benchmarks call it). Outputs equal the
default path's up to float summation order, which can still change a closed-loop route's outcome.
"""

from __future__ import annotations

import os

from torch import nn

__all__ = ["ENV", "apply", "enable", "enabled"]

ENV = "LFP_ACCEL"  # "1": the opt-in CPU kernels and allocator setting
_enabled = os.environ.get(ENV, "0").strip() == "1"


def enabled() -> bool:
    """Whether the opt-in CPU kernels are on in this process."""
    return _enabled


def enable(on: bool = True, malloc: bool = True) -> None:
    """Switch the opt-in kernels on (or off) for this process; also sets ``LFP_ACCEL`` for spawned workers.

    On, with ``malloc``: glibc's malloc keeps freed memory from now on (``malloc.keep_freed_memory``; it cannot
    be undone).
    """
    global _enabled
    _enabled = on
    os.environ[ENV] = "1" if on else "0"
    if on and malloc:
        from lfp_lightning.accel.malloc import keep_freed_memory

        keep_freed_memory()


def apply(module: nn.Module) -> nn.Module:
    """When enabled, replace ``module``'s plain ``nn.Conv2d`` layers by ``OneDnnConv2d`` (same parameters and
    state-dict keys), in place; returns ``module`` either way."""
    if not _enabled:
        return module
    from lfp_lightning.accel.onednn import use_onednn_convolutions

    return use_onednn_convolutions(module)
