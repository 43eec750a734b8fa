"""oneDNN's inner product for the transformer blocks' linears (opt-in: ``lfp_lightning.accel``).

``onednn_linear`` computes ``F.linear`` (then ReLU when asked) through ``torch.ops.mkldnn._linear_pointwise``, a
private operator, with the feed-forward's ReLU fused in. On the project's AMD EPYC (Zen 4) host PyTorch's MKL
sgemm reached ≈ 69 GFLOP/s on one thread for the ``[600, 256] x [256, 1024]`` feed-forward product and oneDNN
≈ 158 (docs/model.md). Small products (under ``ONEDNN_MIN_MACS`` multiply-adds, where oneDNN's ≈ 15 µs call
overhead dominates), CUDA, autocast, other dtypes, autograd and ``torch.compile`` are not eligible.
"""

from __future__ import annotations

import torch
from torch import Tensor

from lfp_lightning.accel.onednn import onednn_available, onednn_inference_ok

__all__ = ["ONEDNN_MIN_MACS", "onednn_linear", "onednn_linear_available", "onednn_linear_eligible"]

ONEDNN_MIN_MACS = 1 << 20  # rows x in x out below which F.linear's lower call overhead wins (measured)
_ONEDNN_LINEAR = getattr(torch.ops.mkldnn, "_linear_pointwise", None)


def onednn_linear_available() -> bool:
    """Whether this PyTorch has oneDNN's inner product and it is enabled (``torch.backends.mkldnn``)."""
    return _ONEDNN_LINEAR is not None and onednn_available()


def onednn_linear_eligible(x: Tensor, weight: Tensor, bias: Tensor | None) -> bool:
    """Whether ``onednn_linear`` may replace ``F.linear`` here (large enough, CPU float32, no gradient...)."""
    if _ONEDNN_LINEAR is None or x.numel() // x.shape[-1] * weight.shape[0] * weight.shape[1] < ONEDNN_MIN_MACS:
        return False
    return onednn_inference_ok(x, weight, bias)


def onednn_linear(x: Tensor, weight: Tensor, bias: Tensor | None = None, relu: bool = False) -> Tensor:
    """``x [..., in] @ weight[out, in].T + bias[out]`` (then ReLU) -> ``[..., out]`` through oneDNN; needs
    ``onednn_linear_eligible``."""
    rows = x.reshape(-1, x.shape[-1])
    op = _ONEDNN_LINEAR
    assert op is not None
    y = op(rows, weight, bias, "relu", [None], "") if relu else op(rows, weight, bias, "none", [], "")
    return y.view(*x.shape[:-1], weight.shape[0])
