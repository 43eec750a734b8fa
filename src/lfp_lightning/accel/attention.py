"""Scaled dot-product attention for inference, with a oneDNN path for the CPU's larger products.

``scaled_dot_product_attention(q, k, v, bias)`` computes what ``F.scaled_dot_product_attention`` does
(no dropout, no causal mask, an optional additive float bias on the keys) and is called by
``transformer_inference.attend`` for both transformer blocks outside training.

Where ``onednn_inference_ok`` holds (CPU, float32, no gradient, outside autocast and ``torch.compile``,
oneDNN enabled), the product is large enough (``ONEDNN_ATTENTION_MIN_MACS``) and the bias is per key,
the two products of attention run as grouped 1x1 convolutions through ``torch.mkldnn_convolution``,
one group per (sample, head), on channels-last tensors laid out so that no operand is transposed:

* scores ``[T, B*H, U]``, in base-2 units: the queries ``[T, B*E]`` (already ``q * log2(e) / sqrt(D)``)
  convolved with the keys ``[B*H*U, D]`` as weights, ``bias * log2(e)`` as the convolution's bias;
* ``2**scores`` in place, not shifted by each row's maximum, and the row sums: where every row sum lies in
  ``[2**-60, 2**60]`` (``UNSHIFTED_SUM_RANGE``), no term overflowed and the row's largest term is a normal
  float, so the unshifted exponentials give the softmax to float rounding;
* output ``[T, B*E]``: those exponentials ``[T, B*H*U]`` convolved with ``v`` transposed, ``[B*E, U]``, then
  divided by the row sums (a ``[T, B*H, D]`` division, not a pass over the scores).

A row outside the range, or a non-finite output, sends the call to the shifted softmax instead: the scores
again in natural units and ``aten::_softmax.out`` in place into its own input (its row kernel reads each
element before it writes it, checked once per process by ``inplace_softmax_ok``).

Why: PyTorch's CPU flash-attention kernel does its block products with MKL's sgemm, which on this
project's AMD EPYC host runs far below oneDNN (about 69 against 158 GFLOP/s on the feed-forward's
product), and its time there is not its FLOPs: 7.0 ms for 8 heads x 600 x 600 at head dimension 8 as at
32 (docs/model.md, "Attention kernel"). The scores are overwritten in place because a second
scores-sized buffer (11.5 MB at 8 heads x 600 x 600) is, as often as not, fresh memory from the kernel,
whose page faults cost more than the products. The exponentials are base 2 and unshifted because
PyTorch's vectorised ``exp2_`` is about four times as fast here as its ``exp`` (0.60 against 2.55 ms
for 2.9 M elements; its in-place softmax takes 2.1), and the row sums make the softmax's two other passes
over the scores (the maximum and the normalisation) unnecessary. Anything else, and the smaller
products where the two calls' overhead wins, use ``F.scaled_dot_product_attention``. Same result up to
float summation order.
"""

from __future__ import annotations

import functools
import math

import torch
import torch.nn.functional as F
from torch import Tensor

from lfp_lightning.accel.onednn import onednn_inference_ok

__all__ = [
    "ONEDNN_ATTENTION_MIN_MACS",
    "UNSHIFTED_SUM_RANGE",
    "inplace_softmax_ok",
    "onednn_attention",
    "scaled_dot_product_attention",
]

ONEDNN_ATTENTION_MIN_MACS = 1 << 23  # T x U x H x D per sample below which PyTorch's kernel is as fast (measured)
UNSHIFTED_SUM_RANGE = (2.0**-60, 2.0**60)  # row sums of 2**scores for which the unshifted softmax is exact
_LOG2_E = 1.0 / math.log(2.0)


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


def _scores(q: Tensor, k: Tensor, bias: Tensor | None, unit: float) -> Tensor:
    """``unit * (q k^T / sqrt(D) + bias)`` as ``[1, T, 1, B*H*U]`` rows (contiguous), by a grouped convolution."""
    b, h, t, d = q.shape
    u = k.shape[2]
    # channels-last [1, B*E, T, 1]: memory [T][B][H][D], the scale folded into this one copy
    x = q.permute(2, 0, 1, 3).mul(unit * d**-0.5).reshape(1, t, 1, b * h * d).permute(0, 3, 1, 2)
    keys = k.reshape(b * h * u, d, 1, 1)  # group (sample, head): [U, D]
    key_bias = None if bias is None else bias.mul(unit).reshape(b, 1, u).expand(b, h, u).reshape(-1)
    scores = torch.mkldnn_convolution(x, keys, key_bias, [0, 0], [1, 1], [1, 1], b * h)  # [1, B*H*U, T, 1]
    rows = scores.permute(0, 2, 3, 1)  # [1, T, 1, B*H*U]
    return rows if rows.is_contiguous() else rows.contiguous()  # oneDNN kept channels-last so far; exact if not


def _weighted_values(rows: Tensor, v: Tensor) -> Tensor:
    """The rows ``[1, T, 1, B*H*U]`` of attention weights times ``v [B, H, U, D]`` -> ``[T, B*H, D]``."""
    b, h, u, d = v.shape
    values = v.transpose(2, 3).reshape(b * h * d, u, 1, 1)  # group (sample, head): [D, U]
    out = torch.mkldnn_convolution(rows.permute(0, 3, 1, 2), values, None, [0, 0], [1, 1], [1, 1], b * h)
    return out.permute(0, 2, 3, 1).reshape(rows.shape[1], b * h, d)


def _unshifted_attention(q: Tensor, k: Tensor, v: Tensor, bias: Tensor | None) -> Tensor | None:
    """``[T, B*H, D]`` from unshifted base-2 exponentials; None where a row sum leaves ``UNSHIFTED_SUM_RANGE`` or
    the output is not finite (the caller then takes the shifted softmax)."""
    b, h, t, _ = q.shape
    rows = _scores(q, k, bias, _LOG2_E)
    sums = rows.view(t, b * h, -1).exp2_().sum(-1, keepdim=True)  # [T, B*H, 1]
    low, high = torch.aminmax(sums)
    if not (UNSHIFTED_SUM_RANGE[0] <= float(low) and float(high) <= UNSHIFTED_SUM_RANGE[1]):  # NaN fails too
        return None
    out = _weighted_values(rows, v).div_(sums)
    return out if math.isfinite(float(out.sum())) else None  # inf or NaN anywhere makes the sum so


def onednn_attention(q: Tensor, k: Tensor, v: Tensor, bias: Tensor | None = None) -> Tensor:
    """``softmax(q k^T / sqrt(D) + bias) v`` via grouped 1x1 convolutions (see the module docstring).

    ``q [B, H, T, D]``, ``k``/``v [B, H, U, D]``, ``bias [B, 1, 1, U]`` or None -> ``[B, H, T, D]``. CPU,
    float32, no autograd; callers check ``_onednn_eligible`` (``scaled_dot_product_attention`` does).
    """
    b, h, t, d = q.shape
    out = _unshifted_attention(q, k, v, bias)
    if out is None:  # a row sum out of range (scores too large, or all far below) or a non-finite output
        rows = _scores(q, k, bias, 1.0)
        probs = rows.view(t, b * h, -1)
        torch.ops.aten._softmax.out(probs, -1, False, out=probs)
        out = _weighted_values(rows, v)
    return out.reshape(t, b, h, d).permute(1, 2, 0, 3)


def scaled_dot_product_attention(q: Tensor, k: Tensor, v: Tensor, bias: Tensor | None = None) -> Tensor:
    """``F.scaled_dot_product_attention(q, k, v, attn_mask=bias)``, through oneDNN where that is faster.

    ``q [B, H, T, D]``, ``k``/``v [B, H, U, D]``, ``bias`` an additive mask broadcastable to
    ``[B, H, T, U]`` (or None) -> ``[B, H, T, D]``.
    """
    if _onednn_eligible(q, k, v, bias):
        return onednn_attention(q, k, v, bias)
    return F.scaled_dot_product_attention(q, k, v, attn_mask=bias)
