"""Eval-time forward of PyTorch's post-norm transformer layers, in plain PyTorch: the LiDAR branch's path.

``encoder_inference``, ``decoder_inference`` and ``transformer_inference`` compute what
``nn.TransformerEncoder``, ``nn.TransformerDecoder`` and ``nn.Transformer`` compute in eval mode (no dropout)
on batch-first tensors, up to float summation order: the packed ``in_proj`` of ``nn.MultiheadAttention``,
``F.scaled_dot_product_attention`` and the layers' own norms and ``F.linear``. Training keeps the modules.

``decoder_inference`` takes an optional additive score bias for the cross-attention, so that a caller can
hand it the distinct rows of a memory with repeats and the log of their multiplicities (the LiDAR branch:
``softmax`` over repeated keys equals that).

With the opt-in CPU kernels on (``lfp_lightning.accel``, ``LFP_ACCEL=1``) the larger linears run through
oneDNN's inner product and the attention through ``accel.attention``; otherwise nothing here leaves
PyTorch's public API.
"""

from __future__ import annotations

import torch.nn.functional as F
from torch import Tensor, nn

from lfp_lightning import accel

__all__ = [
    "attend",
    "decoder_inference",
    "encoder_inference",
    "inference_supported",
    "linear",
    "transformer_inference",
]


def linear(x: Tensor, weight: Tensor, bias: Tensor | None = None, relu: bool = False) -> Tensor:
    """``x [..., in] @ weight[out, in].T + bias[out]`` (then ReLU when ``relu``) -> ``[..., out]``."""
    if x.shape[-1:] != weight.shape[1:] or weight.dim() != 2:  # oneDNN's own message names no shapes
        raise ValueError(f"linear: input {list(x.shape)} does not fit weight {list(weight.shape)} ([out, in])")
    if accel.enabled():
        from lfp_lightning.accel.linear import onednn_linear, onednn_linear_eligible

        if onednn_linear_eligible(x, weight, bias):
            return onednn_linear(x, weight, bias, relu)
    y = F.linear(x, weight, bias)
    return F.relu(y, inplace=True) if relu else y


def _attention(q: Tensor, k: Tensor, v: Tensor, bias: Tensor | None) -> Tensor:
    """Attention of ``[B, H, L, D]`` heads with an optional additive float bias on the scores."""
    if accel.enabled():
        from lfp_lightning.accel.attention import scaled_dot_product_attention

        return scaled_dot_product_attention(q, k, v, bias)
    return F.scaled_dot_product_attention(q, k, v, attn_mask=bias)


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

    out = _attention(heads(q), heads(k), heads(v), bias)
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
