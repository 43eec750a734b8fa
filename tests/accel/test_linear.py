"""The opt-in oneDNN inner product (``lfp_lightning.accel.linear``) inside ``transformer_inference.linear``:
it is called only with the opt-in kernels on, and equals ``F.linear``; everything ineligible falls back."""

from __future__ import annotations

from typing import Any

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from lfp_lightning import accel
from lfp_lightning.accel import linear as accel_linear
from lfp_lightning.model.transformer_inference import linear
from lfp_lightning.model.transformer_inference import transformer_inference as run_transformer

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning:torch")  # PyTorch's notes on its own flags and layers

needs_onednn = pytest.mark.skipif(
    not accel_linear.onednn_linear_available(), reason="this PyTorch has no enabled oneDNN inner product"
)


@pytest.fixture
def onednn_calls(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """Switches the opt-in kernels on and counts the calls that reach oneDNN's operator (their activation)."""
    monkeypatch.setattr(accel, "_enabled", True)
    calls: list[str] = []
    op = accel_linear._ONEDNN_LINEAR
    if op is None:
        return calls

    def counted(*args: Any) -> torch.Tensor:
        calls.append(args[3])
        return op(*args)

    monkeypatch.setattr(accel_linear, "_ONEDNN_LINEAR", counted)
    return calls


def test_the_default_path_never_calls_onednn(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(accel, "_enabled", False)
    op = accel_linear._ONEDNN_LINEAR
    monkeypatch.setattr(accel_linear, "_ONEDNN_LINEAR", lambda *a: pytest.fail("oneDNN called on the default path"))
    x, w, b = torch.randn(2, 300, 256), torch.randn(512, 256), torch.randn(512)
    with torch.no_grad():
        assert torch.equal(linear(x, w, b, relu=True), F.relu(F.linear(x, w, b)))
    assert op is None or callable(op)


def _transformer(e: int = 64, layers: int = 2, **kwargs: Any) -> nn.Transformer:
    torch.manual_seed(0)
    return nn.Transformer(e, 4, layers, layers, 4 * e, dropout=0.1, batch_first=True, **kwargs).eval()


@needs_onednn
def test_linear_goes_through_onednn_and_equals_f_linear(onednn_calls: list[str]) -> None:
    g = torch.Generator().manual_seed(0)
    x, w, b = torch.randn(2, 300, 256, generator=g), torch.randn(512, 256, generator=g), torch.randn(512, generator=g)
    with torch.no_grad():
        got, got_relu = linear(x, w, b), linear(x, w, b, relu=True)
        assert onednn_calls == ["none", "relu"]
        expected = F.linear(x, w, b)
    assert got.shape == (2, 300, 512)
    torch.testing.assert_close(got, expected, atol=1e-4, rtol=1e-5)
    torch.testing.assert_close(got_relu, expected.relu(), atol=1e-4, rtol=1e-5)
    assert bool((got_relu >= 0).all())


@pytest.mark.parametrize(
    "case",
    ["needs_grad", "small", "float64", "autocast", "onednn_off"],
)
def test_linear_falls_back_to_f_linear(case: str, onednn_calls: list[str]) -> None:
    """Autograd, small products, other dtypes, autocast and a disabled oneDNN take ``F.linear``, bit for bit."""
    g = torch.Generator().manual_seed(1)
    rows = 2 if case == "small" else 300
    x, w, b = torch.randn(rows, 256, generator=g), torch.randn(512, 256, generator=g), torch.randn(512, generator=g)
    if case == "float64":
        x, w, b = x.double(), w.double(), b.double()
    if case == "needs_grad":
        w.requires_grad_(True)
        got = linear(x, w, b, relu=True)
        got.sum().backward()  # oneDNN's operator has no backward: this works only on the fallback
        assert w.grad is not None
        torch.testing.assert_close(got, F.relu(F.linear(x, w, b)), atol=0, rtol=0)
    elif case == "autocast":
        with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
            got, expected = linear(x, w, b), F.linear(x, w, b)
        assert got.dtype == torch.bfloat16 and torch.equal(got, expected)
    elif case == "onednn_off":
        with torch.no_grad(), torch.backends.mkldnn.flags(enabled=False):
            assert not accel_linear.onednn_linear_available()
            assert torch.equal(linear(x, w, b, relu=True), F.relu(F.linear(x, w, b)))
    else:
        with torch.no_grad():
            assert torch.equal(linear(x, w, b, relu=True), F.relu(F.linear(x, w, b)))
    assert onednn_calls == []


def test_linear_leaves_compiled_graphs_to_f_linear(onednn_calls: list[str]) -> None:
    """Under ``torch.compile`` the operator is not called (inductor lowers it only with frozen weights)."""
    g = torch.Generator().manual_seed(5)
    x, w, b = torch.randn(300, 256, generator=g), torch.randn(512, 256, generator=g), torch.randn(512, generator=g)
    compiled = torch.compile(lambda t: linear(t, w, b, relu=True), backend="eager", fullgraph=True)
    with torch.no_grad():
        got = compiled(x)
    assert onednn_calls == []
    assert torch.equal(got, F.relu(F.linear(x, w, b)))


@needs_onednn
def test_transformer_inference_with_onednn_equals_the_module(onednn_calls: list[str]) -> None:
    transformer = _transformer()
    g = torch.Generator().manual_seed(2)
    src, tgt = torch.randn(2, 130, 64, generator=g), torch.randn(2, 242, 64, generator=g)
    with torch.no_grad():
        torch.testing.assert_close(run_transformer(transformer, src, tgt), transformer(src, tgt), atol=2e-5, rtol=1e-5)
    assert "relu" in onednn_calls  # the feed-forward's fused ReLU ran in oneDNN
