"""Eval-time forward of PyTorch's post-norm transformer layers, used by both branches outside training.

``encoder_inference``, ``decoder_inference`` and ``transformer_inference`` compute what
``nn.TransformerEncoder``, ``nn.TransformerDecoder`` and ``nn.Transformer`` compute in eval mode (no dropout)
on batch-first tensors, up to float summation order: the packed ``in_proj`` of ``nn.MultiheadAttention``,
``scaled_dot_product_attention`` and the layers' own norms and linears. Training keeps the modules.

What differs is the kernel of the linear layers (``linear``): on the CPU, in float32, when nothing needs a
gradient, they run through oneDNN's inner product (``torch.ops.mkldnn._linear_pointwise``, with the ReLU of
the feed-forward fused in) instead of ``F.linear``'s BLAS call. On this project's AMD EPYC (Zen 4) host,
PyTorch's MKL sgemm reached ≈ 69 GFLOP/s on one thread for the ``[600, 256] x [256, 1024]`` feed-forward
product and oneDNN ≈ 158 (docs/model.md, "Inference kernels"). Small products (under ``ONEDNN_MIN_MACS``
multiply-adds, where oneDNN's ≈ 15 µs call overhead dominates), CUDA, autocast, other dtypes, autograd,
``torch.compile`` (inductor chooses its own kernels), ``torch.backends.mkldnn.flags(enabled=False)`` and a
PyTorch without the operator use ``F.linear``.

The attention itself is ``attention.scaled_dot_product_attention``: PyTorch's kernel, or on the CPU for the
larger products two grouped oneDNN convolutions around an unshifted base-2 softmax.

``decoder_inference`` takes an optional additive score bias for the cross-attention, so that a caller can
hand it the distinct rows of a memory with repeats and the log of their multiplicities (the LiDAR branch).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from lfp_lightning.model.attention import scaled_dot_product_attention
from lfp_lightning.model.onednn import onednn_available, onednn_inference_ok

__all__ = [
    "ONEDNN_MIN_MACS",
    "attend",
    "decoder_inference",
    "encoder_inference",
    "inference_supported",
    "linear",
    "onednn_linear_available",
    "transformer_inference",
]

ONEDNN_MIN_MACS = 1 << 20  # rows x in x out below which F.linear's lower call overhead wins (measured)
_ONEDNN_LINEAR = getattr(torch.ops.mkldnn, "_linear_pointwise", None)


def onednn_linear_available() -> bool:
    """Whether this PyTorch has oneDNN's inner product and it is enabled (``torch.backends.mkldnn``)."""
    return _ONEDNN_LINEAR is not None and onednn_available()


def _use_onednn(x: Tensor, weight: Tensor, bias: Tensor | None) -> bool:
    # not under torch.compile: inductor lowers F.linear itself (and this operator only with frozen weights);
    # not with a gradient: oneDNN's operator has no backward
    if _ONEDNN_LINEAR is None or x.numel() // x.shape[-1] * weight.shape[0] * weight.shape[1] < ONEDNN_MIN_MACS:
        return False
    return onednn_inference_ok(x, weight, bias)


def linear(x: Tensor, weight: Tensor, bias: Tensor | None = None, relu: bool = False) -> Tensor:
    """``x [..., in] @ weight[out, in].T + bias[out]`` (then ReLU when ``relu``) -> ``[..., out]``."""
    if x.shape[-1:] != weight.shape[1:] or weight.dim() != 2:  # oneDNN's own message names no shapes
        raise ValueError(f"linear: input {list(x.shape)} does not fit weight {list(weight.shape)} ([out, in])")
    if not _use_onednn(x, weight, bias):
        y = F.linear(x, weight, bias)
        return F.relu(y, inplace=True) if relu else y
    rows = x.reshape(-1, x.shape[-1])
    op = _ONEDNN_LINEAR
    assert op is not None
    y = op(rows, weight, bias, "relu", [None], "") if relu else op(rows, weight, bias, "none", [], "")
    return y.view(*x.shape[:-1], weight.shape[0])


def attend(attn: nn.MultiheadAttention, x: Tensor, memory: Tensor | None, bias: Tensor | None = None) -> Tensor:
    """``attn`` (batch-first, eval) on ``x [B, T, E]``: self-attention, or cross-attention to ``memory [B, U, E]``.

    ``bias [B, 1, 1, U]`` (or None) is added to the attention scores.
    """
    b, t, e = x.shape
    h = attn.num_heads
    w, w_bias = attn.in_proj_weight, attn.in_proj_bias
    if memory is None:
        q, k, v = linear(x, w, w_bias).chunk(3, dim=-1)
    else:
        q = linear(x, w[:e], None if w_bias is None else w_bias[:e])
        k, v = linear(memory, w[e:], None if w_bias is None else w_bias[e:]).chunk(2, dim=-1)

    def heads(z: Tensor) -> Tensor:
        return z.unflatten(-1, (h, e // h)).transpose(1, 2)  # [B, H, L, E / H]

    out = scaled_dot_product_attention(heads(q), heads(k), heads(v), bias)
    return linear(out.transpose(1, 2).reshape(b, t, e), attn.out_proj.weight, attn.out_proj.bias)


def _feed_forward(layer: nn.TransformerEncoderLayer | nn.TransformerDecoderLayer, x: Tensor) -> Tensor:
    hidden = linear(x, layer.linear1.weight, layer.linear1.bias, relu=True)
    return linear(hidden, layer.linear2.weight, layer.linear2.bias)


def _attention_supported(attn: nn.MultiheadAttention) -> bool:
    return attn.batch_first and attn._qkv_same_embed_dim and attn.bias_k is None and not attn.add_zero_attn


def inference_supported(block: nn.TransformerEncoder | nn.TransformerDecoder | nn.Transformer) -> bool:
    """Whether the functions here compute what ``block`` does: post-norm, ReLU, batch-first layers."""
    if isinstance(block, nn.Transformer):
        return inference_supported(block.encoder) and inference_supported(block.decoder)
    for layer in block.layers:
        if not isinstance(layer, (nn.TransformerEncoderLayer, nn.TransformerDecoderLayer)):
            return False
        if layer.norm_first or layer.activation is not F.relu or not _attention_supported(layer.self_attn):
            return False
        if isinstance(layer, nn.TransformerDecoderLayer) and not _attention_supported(layer.multihead_attn):
            return False
    return True


def encoder_inference(block: nn.TransformerEncoder, src: Tensor) -> Tensor:
    """``block(src)`` in eval mode, no mask: ``[B, S, E] -> [B, S, E]``. Needs ``inference_supported(block)``."""
    x = src
    for layer in block.layers:
        x = layer.norm1(x + attend(layer.self_attn, x, None))
        x = layer.norm2(x + _feed_forward(layer, x))
    return block.norm(x) if block.norm is not None else x


def decoder_inference(
    block: nn.TransformerDecoder, query: Tensor, memory: Tensor, memory_bias: Tensor | None = None
) -> Tensor:
    """``block(query, memory)`` in eval mode, no mask (``[B, T, E]``, ``[B, M, E]`` -> ``[B, T, E]``).

    ``memory_bias [B, 1, 1, M]`` (or None) is added to the cross-attention scores. Needs
    ``inference_supported(block)``.
    """
    x = query
    for layer in block.layers:
        x = layer.norm1(x + attend(layer.self_attn, x, None))
        x = layer.norm2(x + attend(layer.multihead_attn, x, memory, memory_bias))
        x = layer.norm3(x + _feed_forward(layer, x))
    return block.norm(x) if block.norm is not None else x


def transformer_inference(transformer: nn.Transformer, src: Tensor, tgt: Tensor) -> Tensor:
    """``transformer(src, tgt)`` in eval mode, no masks: ``[B, S, E]``, ``[B, T, E]`` -> ``[B, T, E]``."""
    memory = encoder_inference(transformer.encoder, src)  # type: ignore[arg-type]
    return decoder_inference(transformer.decoder, tgt, memory)  # type: ignore[arg-type]
