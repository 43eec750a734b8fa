"""Scaled dot-product attention for inference, with a oneDNN path for the CPU's larger products.

``scaled_dot_product_attention(q, k, v, bias)`` computes what ``F.scaled_dot_product_attention`` does
(no dropout, no causal mask, an optional additive float bias on the keys) and is called by
``transformer_inference.attend`` for both transformer blocks outside training.

Where ``onednn_inference_ok`` holds (CPU, float32, no gradient, outside autocast and ``torch.compile``,
oneDNN enabled), the product is large enough (``ONEDNN_ATTENTION_MIN_MACS``) and the bias is per key,
the two products of attention run as grouped 1x1 convolutions through ``torch.mkldnn_convolution``,
one group per (sample, head), on channels-last tensors laid out so that no operand is transposed:

* scores ``[T, B*H, U]``: the queries ``[T, B*E]`` (already ``q * D**-0.5``) convolved with the keys
  ``[B*H*U, D]`` as weights, the bias as the convolution's bias;
* the softmax over ``U`` in place (``aten::_softmax.out`` into its own input; its row kernel reads each
  element before it writes it, checked once per process by ``inplace_softmax_ok``);
* output ``[T, B*E]``: the probabilities ``[T, B*H*U]`` convolved with ``v`` transposed, ``[B*E, U]``.

Why: PyTorch's CPU flash-attention kernel does its block products with MKL's sgemm, which on this
project's AMD EPYC host runs far below oneDNN (about 69 against 158 GFLOP/s on the feed-forward's
product), and its time there is not its FLOPs: 7.0 ms for 8 heads x 600 x 600 at head dimension 8 as at
32 (docs/model.md, "Attention kernel"). The softmax is done in
place because a second scores-sized buffer (11.5 MB at 8 heads x 600 x 600) is, as often as not, fresh
memory from the kernel, whose page faults cost more than the products. Anything else, and the smaller
products where the two calls' overhead wins, use ``F.scaled_dot_product_attention``. Same result up to
float summation order.
"""

from __future__ import annotations

import functools

import torch
import torch.nn.functional as F
from torch import Tensor

from lfp_lightning.model.onednn import onednn_inference_ok

__all__ = ["ONEDNN_ATTENTION_MIN_MACS", "inplace_softmax_ok", "onednn_attention", "scaled_dot_product_attention"]

ONEDNN_ATTENTION_MIN_MACS = 1 << 23  # T x U x H x D per sample below which PyTorch's kernel is as fast (measured)


@functools.cache
def inplace_softmax_ok() -> bool:
    """Whether ``aten::_softmax.out`` with ``out`` aliasing its input gives the out-of-place result (probed once)."""
    x = torch.linspace(-30.0, 30.0, 2 * 3 * 37).reshape(2, 3, 37).sin_().mul_(20.0)
    expected = torch.softmax(x, -1)
    try:
        torch.ops.aten._softmax.out(x, -1, False, out=x)
    except (RuntimeError, AttributeError):
        return False
    return torch.equal(x, expected)


def _onednn_eligible(q: Tensor, k: Tensor, v: Tensor, bias: Tensor | None) -> bool:
    if q.dim() != 4 or k.dim() != 4 or v.dim() != 4 or q.numel() == 0 or k.numel() == 0:
        return False
    b, h, t, d = q.shape
    u = k.shape[2]
    if k.shape != (b, h, u, d) or v.shape != (b, h, u, d):
        return False  # other head dims of v, or broadcast batches: PyTorch's kernel
    if bias is not None and (bias.dtype != q.dtype or bias.shape != (b, 1, 1, u)):
        return False  # boolean masks, per-query or per-head biases
    if t * u * h * d < ONEDNN_ATTENTION_MIN_MACS:
        return False
    return onednn_inference_ok(q, k, v, bias) and inplace_softmax_ok()


def onednn_attention(q: Tensor, k: Tensor, v: Tensor, bias: Tensor | None = None) -> Tensor:
    """``softmax(q k^T / sqrt(D) + bias) v`` via grouped 1x1 convolutions (see the module docstring).

    ``q [B, H, T, D]``, ``k``/``v [B, H, U, D]``, ``bias [B, 1, 1, U]`` or None -> ``[B, H, T, D]``. CPU,
    float32, no autograd; callers check ``_onednn_eligible`` (``scaled_dot_product_attention`` does).
    """
    b, h, t, d = q.shape
    u = k.shape[2]
    e = h * d
    # channels-last [1, B*E, T, 1]: memory [T][B][H][D], the scale folded into this one copy
    x = q.permute(2, 0, 1, 3).mul(d**-0.5).reshape(1, t, 1, b * e).permute(0, 3, 1, 2)
    keys = k.reshape(b * h * u, d, 1, 1)  # group (sample, head): [U, D]
    key_bias = None if bias is None else bias.reshape(b, 1, u).expand(b, h, u).reshape(-1)
    scores = torch.mkldnn_convolution(x, keys, key_bias, [0, 0], [1, 1], [1, 1], b * h)  # [1, B*H*U, T, 1]
    rows = scores.permute(0, 2, 3, 1)  # [1, T, 1, B*H*U]
    if not rows.is_contiguous():  # oneDNN kept the input's channels-last layout so far; stay exact if not
        rows = rows.contiguous()
    probs = rows.view(t, b * h, u)
    torch.ops.aten._softmax.out(probs, -1, False, out=probs)
    values = v.transpose(2, 3).reshape(b * e, u, 1, 1)  # group (sample, head): [D, U]
    out = torch.mkldnn_convolution(rows.permute(0, 3, 1, 2), values, None, [0, 0], [1, 1], [1, 1], b * h)
    return out.permute(0, 2, 3, 1).reshape(t, b, h, d).permute(1, 2, 0, 3)


def scaled_dot_product_attention(q: Tensor, k: Tensor, v: Tensor, bias: Tensor | None = None) -> Tensor:
    """``F.scaled_dot_product_attention(q, k, v, attn_mask=bias)``, through oneDNN where that is faster.

    ``q [B, H, T, D]``, ``k``/``v [B, H, U, D]``, ``bias`` an additive mask broadcastable to
    ``[B, H, T, U]`` (or None) -> ``[B, H, T, D]``.
    """
    if _onednn_eligible(q, k, v, bias):
        return onednn_attention(q, k, v, bias)
    return F.scaled_dot_product_attention(q, k, v, attn_mask=bias)
