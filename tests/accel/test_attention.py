"""The opt-in inference attention (``lfp_lightning.accel.attention``: oneDNN grouped convolutions on the CPU) against
a float64 reference and PyTorch's kernel."""

from __future__ import annotations

from typing import Any

import pytest
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from lfp_lightning import accel
from lfp_lightning.accel import attention
from lfp_lightning.accel.attention import inplace_softmax_ok, scaled_dot_product_attention
from lfp_lightning.accel.onednn import onednn_available
from lfp_lightning.model.transformer_inference import decoder_inference

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning:torch")  # PyTorch's notes on its own flags

needs_onednn = pytest.mark.skipif(
    not (onednn_available() and inplace_softmax_ok()), reason="this PyTorch has no enabled oneDNN"
)


@pytest.fixture
def onednn_calls(monkeypatch: pytest.MonkeyPatch) -> list[tuple[int, ...]]:
    """Switches the opt-in kernels on and records the query shape of every call that takes the oneDNN path."""
    monkeypatch.setattr(accel, "_enabled", True)
    calls: list[tuple[int, ...]] = []
    path = attention.onednn_attention

    def counted(q: Tensor, *args: Any) -> Tensor:
        calls.append(tuple(q.shape))
        return path(q, *args)

    monkeypatch.setattr(attention, "onednn_attention", counted)
    return calls


def _heads(b: int, length: int, h: int, d: int, g: torch.Generator) -> Tensor:
    """``[B, H, L, D]`` as ``attend`` makes them: a transposed view of ``[B, L, H*D]`` rows."""
    return torch.randn(b, length, h * d, generator=g).unflatten(-1, (h, d)).transpose(1, 2)


def _reference(q: Tensor, k: Tensor, v: Tensor, bias: Tensor | None) -> Tensor:
    """softmax(q k^T / sqrt(D) + bias) v in float64, written out."""
    q, k, v = q.double(), k.double(), v.double()
    scores = q @ k.transpose(-1, -2) / q.shape[-1] ** 0.5
    if bias is not None:
        scores = scores + bias.double()
    return (scores.softmax(-1) @ v).float()


@needs_onednn
@pytest.mark.parametrize(
    ("b", "t", "u", "with_bias"),
    [(1, 600, 600, False), (1, 600, 135, True), (3, 250, 170, True), (2, 301, 257, False)],
    ids=["self-600", "cross-distinct-rows", "batch-3-padded", "odd-sizes"],
)
def test_onednn_path_equals_the_reference(
    b: int, t: int, u: int, with_bias: bool, onednn_calls: list[tuple[int, ...]]
) -> None:
    g = torch.Generator().manual_seed(b * t + u)
    q, k, v = _heads(b, t, 8, 32, g), _heads(b, u, 8, 32, g), _heads(b, u, 8, 32, g)
    bias = None
    if with_bias:  # log multiplicities, and -inf on the padding of the first sample (as distinct_rows gives)
        bias = torch.rand(b, 1, 1, u, generator=g).mul(3.0).log1p()
        bias[0, ..., u - 5 :] = float("-inf")
    with torch.inference_mode():
        got = scaled_dot_product_attention(q, k, v, bias)
        pytorch = F.scaled_dot_product_attention(q, k, v, attn_mask=bias)
    assert onednn_calls == [(b, 8, t, 32)]
    assert got.shape == (b, 8, t, 32)
    expected = _reference(q, k, v, bias)
    torch.testing.assert_close(got, expected, atol=3e-6, rtol=1e-5)
    torch.testing.assert_close(got, pytorch, atol=3e-6, rtol=1e-5)


@pytest.mark.parametrize(
    "case", ["small", "needs_grad", "float64", "autocast", "onednn_off", "bool_mask", "per_query_bias", "no_probe"]
)
def test_falls_back_to_pytorch_bit_for_bit(
    case: str, onednn_calls: list[tuple[int, ...]], monkeypatch: pytest.MonkeyPatch
) -> None:
    """Anything the oneDNN path does not take runs ``F.scaled_dot_product_attention`` itself."""
    g = torch.Generator().manual_seed(5)
    t, u = (40, 30) if case == "small" else (300, 200)
    q, k, v = _heads(1, t, 8, 32, g), _heads(1, u, 8, 32, g), _heads(1, u, 8, 32, g)
    bias: Tensor | None = None
    if case == "float64":
        q, k, v = q.double(), k.double(), v.double()
    elif case == "bool_mask":
        bias = torch.rand(1, 1, 1, u, generator=g) > 0.2
    elif case == "per_query_bias":
        bias = torch.randn(1, 1, t, u, generator=g)
    elif case == "no_probe":
        monkeypatch.setattr(attention, "inplace_softmax_ok", lambda: False)
    if case == "needs_grad":
        q.requires_grad_(True)
        got = scaled_dot_product_attention(q, k, v, bias)
        got.sum().backward()
        assert q.grad is not None
        expected = F.scaled_dot_product_attention(q, k, v, attn_mask=bias)
    elif case == "autocast":
        with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
            got = scaled_dot_product_attention(q, k, v, bias)
            expected = F.scaled_dot_product_attention(q, k, v, attn_mask=bias)
    elif case == "onednn_off":
        with torch.no_grad(), torch.backends.mkldnn.flags(enabled=False):
            got = scaled_dot_product_attention(q, k, v, bias)
            expected = F.scaled_dot_product_attention(q, k, v, attn_mask=bias)
    else:
        with torch.no_grad():
            got = scaled_dot_product_attention(q, k, v, bias)
            expected = F.scaled_dot_product_attention(q, k, v, attn_mask=bias)
    assert onednn_calls == []
    assert torch.equal(got, expected)


def test_inplace_softmax_probe_holds_on_this_pytorch() -> None:
    """The probe that gates the oneDNN path is true here (else the path would be dead code on CI)."""
    assert inplace_softmax_ok()
    x = torch.randn(4, 7, 600)
    expected = torch.softmax(x, -1)
    torch.ops.aten._softmax.out(x, -1, False, out=x)
    assert torch.equal(x, expected)


@needs_onednn
def test_lidar_sized_decoder_takes_the_onednn_path_and_equals_the_module(
    onednn_calls: list[tuple[int, ...]],
) -> None:
    """A decoder layer at the paper's width (E=256, 8 heads): self- and cross-attention both go to oneDNN."""
    torch.manual_seed(0)
    decoder = nn.TransformerDecoder(
        nn.TransformerDecoderLayer(256, 8, 1024, dropout=0.1, batch_first=True), 1, norm=nn.LayerNorm(256)
    ).eval()
    g = torch.Generator().manual_seed(6)
    query, memory = torch.randn(1, 300, 256, generator=g), torch.randn(1, 150, 256, generator=g)
    with torch.inference_mode():
        got = decoder_inference(decoder, query, memory)
        expected = decoder(query, memory)
    assert onednn_calls == [(1, 8, 300, 32), (1, 8, 300, 32)]
    torch.testing.assert_close(got, expected, atol=2e-5, rtol=1e-5)


@needs_onednn
def test_scores_in_another_layout_are_still_right(monkeypatch: pytest.MonkeyPatch) -> None:
    """Should oneDNN return the scores in plain NCHW layout, the path copies them and stays exact."""
    convolution = torch.mkldnn_convolution

    def nchw(*args: Any) -> Tensor:
        return convolution(*args).contiguous()  # [1, C, T, 1] in NCHW order: not channels-last any more

    monkeypatch.setattr(torch, "mkldnn_convolution", nchw)
    g = torch.Generator().manual_seed(7)
    q, k, v = _heads(2, 300, 8, 32, g), _heads(2, 200, 8, 32, g), _heads(2, 200, 8, 32, g)
    with torch.inference_mode():
        got = attention.onednn_attention(q, k, v, None)
    torch.testing.assert_close(got, _reference(q, k, v, None), atol=3e-6, rtol=1e-5)


@pytest.fixture
def unshifted_results(monkeypatch: pytest.MonkeyPatch) -> list[bool]:
    """Records, per oneDNN call, whether the unshifted base-2 softmax served it (False: the shifted fallback)."""
    results: list[bool] = []
    unshifted = attention._unshifted_attention

    def recorded(*args: Any) -> Tensor | None:
        out = unshifted(*args)
        results.append(out is not None)
        return out

    monkeypatch.setattr(attention, "_unshifted_attention", recorded)
    return results


@needs_onednn
@pytest.mark.parametrize(
    ("case", "unshifted"),
    [("ordinary", True), ("huge-scores", False), ("all-keys-far-below", False), ("one-row-overflows", False)],
)
def test_unshifted_softmax_or_its_fallback_equals_the_reference(
    case: str, unshifted: bool, unshifted_results: list[bool]
) -> None:
    """Scores whose ``2**s`` row sums leave ``UNSHIFTED_SUM_RANGE`` (overflow, or every term vanishing) take the
    shifted softmax and still give the reference, as closely as PyTorch's kernel (scores in the hundreds carry
    float32 rounding of about 1e-5 into the weights); ordinary ones take the unshifted path."""
    g = torch.Generator().manual_seed(11)
    q, k, v = _heads(2, 300, 8, 32, g), _heads(2, 200, 8, 32, g), _heads(2, 200, 8, 32, g)
    bias = torch.rand(2, 1, 1, 200, generator=g).mul(3.0).log1p()
    if case == "huge-scores":  # |q k| / sqrt(D) in the hundreds: 2**s overflows float32
        q = q * 60.0
    elif case == "all-keys-far-below":  # every score near -150 (natural units): 2**s sums underflow
        bias = bias - 150.0
    elif case == "one-row-overflows":  # one query of one head alone
        q = q.clone()
        q[1, 3, 17] *= 80.0
    with torch.inference_mode():
        got = scaled_dot_product_attention(q, k, v, bias)
        pytorch = F.scaled_dot_product_attention(q, k, v, attn_mask=bias)
    assert unshifted_results == [unshifted]
    expected = _reference(q, k, v, bias)
    error, pytorch_error = (got - expected).abs().max().item(), (pytorch - expected).abs().max().item()
    assert error <= max(3e-6, 1.5 * pytorch_error), (error, pytorch_error)


@needs_onednn
def test_nan_queries_give_nan_rows_as_pytorch_does(unshifted_results: list[bool]) -> None:
    """A NaN query makes its rows NaN, through the fallback, and leaves the other rows as PyTorch has them."""
    g = torch.Generator().manual_seed(12)
    q, k, v = _heads(1, 300, 8, 32, g), _heads(1, 200, 8, 32, g), _heads(1, 200, 8, 32, g)
    q = q.clone()
    q[0, 2, 5, 0] = float("nan")
    with torch.inference_mode():
        got = scaled_dot_product_attention(q, k, v, None)
        pytorch = F.scaled_dot_product_attention(q, k, v)
    assert unshifted_results == [False]
    assert torch.equal(got.isnan(), pytorch.isnan()) and bool(got[0, 2, 5].isnan().all())
    torch.testing.assert_close(got.nan_to_num(), pytorch.nan_to_num(), atol=3e-6, rtol=1e-5)
