"""When inference may call oneDNN directly, and a ``Conv2d`` that does so (the camera backbone's).

``onednn_inference_ok`` is the shared test: CPU float32 tensors that need no gradient, outside autocast and
``torch.compile``, with oneDNN available and enabled (``torch.backends.mkldnn.flags(enabled=False)`` turns
every direct call here off). ``transformer_inference.linear`` adds its size threshold on top.

``OneDnnConv2d`` exists because of one rule in PyTorch's convolution dispatch (``ConvParams::use_mkldnn``):
on one thread and below batch 16, an unstrided 1x1 convolution in float32 runs as a GEMM
(``_slow_conv2d_forward``, MKL) rather than through oneDNN, on the premise that this is faster
single-threaded. On this project's AMD EPYC (Zen 4) host it is not: torchvision's ResNet-50 trunk on
4 x 256x512 channels-last images took 1.18 s as is against 0.83 s with every convolution sent to
``torch.mkldnn_convolution`` (docs/model.md, "Backbone convolutions"), and ResNet-50's convolutions are
mostly 1x1. With more threads, or strided and 3x3 convolutions, PyTorch already picks oneDNN, so the direct
call runs the same kernel. Parameters, state-dict keys and training are those of ``nn.Conv2d``.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn
from torch.fx import Proxy

__all__ = ["OneDnnConv2d", "onednn_available", "onednn_inference_ok", "use_onednn_convolutions"]


def onednn_available() -> bool:
    """Whether this PyTorch has oneDNN (mkldnn) and it is enabled (``torch.backends.mkldnn``)."""
    return torch.backends.mkldnn.is_available() and bool(torch.backends.mkldnn.enabled)


def onednn_inference_ok(*tensors: Tensor | None) -> bool:
    """Whether a direct oneDNN call may replace PyTorch's own on ``tensors`` (None entries are skipped).

    True for CPU float32 tensors of which none needs a gradient (or autograd is off), outside CPU autocast
    and ``torch.compile`` (inductor picks its own kernels), with oneDNN available and enabled.
    """
    if torch.compiler.is_compiling():
        return False
    present = [t for t in tensors if t is not None]
    if any(t.device.type != "cpu" or t.dtype != torch.float32 for t in present):
        return False
    if torch.is_grad_enabled() and any(t.requires_grad for t in present):
        return False  # the direct operators are called without autograd's bookkeeping
    return not torch.is_autocast_enabled("cpu") and onednn_available()


class OneDnnConv2d(nn.Conv2d):
    """``nn.Conv2d`` whose forward calls ``torch.mkldnn_convolution`` where ``onednn_inference_ok`` holds.

    Only for 4-D input, zero padding given as numbers; anything else (whatever needs a gradient, as in
    training, and FX symbolic tracing) runs ``nn.Conv2d``'s forward. Same output up to float summation order.
    """

    def _conv_forward(self, input: Tensor, weight: Tensor, bias: Tensor | None) -> Tensor:
        padding = self.padding
        if (
            isinstance(input, Proxy)  # FX symbolic tracing (torchvision's feature extraction, FX quantisation)
            or isinstance(padding, str)  # "same" / "valid"
            or input.dim() != 4
            or self.padding_mode != "zeros"
            or not onednn_inference_ok(input, weight, bias)
        ):
            return super()._conv_forward(input, weight, bias)
        if input.shape[1] != weight.shape[1] * self.groups:  # oneDNN's own message names no shapes
            raise ValueError(
                f"OneDnnConv2d: input {list(input.shape)} has {input.shape[1]} channels, the layer takes "
                f"{weight.shape[1] * self.groups}"
            )
        return torch.mkldnn_convolution(input, weight, bias, padding, self.stride, self.dilation, self.groups)


def _as_onednn(conv: nn.Conv2d) -> OneDnnConv2d:
    """An ``OneDnnConv2d`` holding ``conv``'s own parameter objects (nothing copied or re-initialised)."""
    new = OneDnnConv2d(
        conv.in_channels,
        conv.out_channels,
        conv.kernel_size,  # type: ignore[arg-type]
        stride=conv.stride,  # type: ignore[arg-type]
        padding=conv.padding,  # type: ignore[arg-type]
        dilation=conv.dilation,  # type: ignore[arg-type]
        groups=conv.groups,
        bias=conv.bias is not None,
        padding_mode=conv.padding_mode,
        device="meta",
    )
    new.weight = conv.weight
    new.bias = conv.bias
    new.train(conv.training)
    return new


def use_onednn_convolutions(module: nn.Module) -> nn.Module:
    """Replace, in place, every plain ``nn.Conv2d`` inside ``module`` by an ``OneDnnConv2d`` with its parameters.

    Returns ``module``. Subclasses of ``nn.Conv2d`` (which may override the forward) are left alone.
    """
    for name, child in list(module.named_children()):
        if type(child) is nn.Conv2d:
            setattr(module, name, _as_onednn(child))
        else:
            use_onednn_convolutions(child)
    return module
