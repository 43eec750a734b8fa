"""The eval-time transformer forward (oneDNN linears on the CPU) against PyTorch's modules and ``F.linear``."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from lfp_lightning.model import image_branch, transformer_inference
from lfp_lightning.model.image_branch import ImageBranch
from lfp_lightning.model.transformer_inference import (
    decoder_inference,
    encoder_inference,
    inference_supported,
    linear,
)
from lfp_lightning.model.transformer_inference import transformer_inference as run_transformer
from lfp_lightning.variants import ModelConfig
from model_helpers import sensor_batch

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning:torch")  # PyTorch's notes on its own flags and layers

needs_onednn = pytest.mark.skipif(
    not transformer_inference.onednn_linear_available(), reason="this PyTorch has no enabled oneDNN inner product"
)


@pytest.fixture
def onednn_calls(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """Counts the calls that reach oneDNN's operator (the activation each asked for)."""
    calls: list[str] = []
    op = transformer_inference._ONEDNN_LINEAR
    if op is None:
        return calls

    def counted(*args: Any) -> torch.Tensor:
        calls.append(args[3])
        return op(*args)

    monkeypatch.setattr(transformer_inference, "_ONEDNN_LINEAR", counted)
    return calls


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
            assert not transformer_inference.onednn_linear_available()
            assert torch.equal(linear(x, w, b, relu=True), F.relu(F.linear(x, w, b)))
    else:
        with torch.no_grad():
            assert torch.equal(linear(x, w, b, relu=True), F.relu(F.linear(x, w, b)))
    assert onednn_calls == []


def test_transformer_inference_equals_the_module(onednn_calls: list[str]) -> None:
    """Encoder, decoder and the whole ``nn.Transformer`` (eval, no dropout) give the modules' result."""
    transformer = _transformer()
    g = torch.Generator().manual_seed(2)
    src, tgt = torch.randn(2, 130, 64, generator=g), torch.randn(2, 242, 64, generator=g)
    assert inference_supported(transformer)
    with torch.no_grad():
        memory = transformer.encoder(src)
        torch.testing.assert_close(encoder_inference(transformer.encoder, src), memory, atol=2e-5, rtol=1e-5)
        torch.testing.assert_close(
            decoder_inference(transformer.decoder, tgt, memory), transformer.decoder(tgt, memory), atol=2e-5, rtol=1e-5
        )
        torch.testing.assert_close(run_transformer(transformer, src, tgt), transformer(src, tgt), atol=2e-5, rtol=1e-5)
    if transformer_inference.onednn_linear_available():
        assert "relu" in onednn_calls  # the feed-forward's fused ReLU ran in oneDNN


def test_decoder_inference_adds_the_memory_bias() -> None:
    """A ``-inf`` bias on a memory row is the same as leaving the row out."""
    decoder = _transformer(e=32, layers=1).decoder
    g = torch.Generator().manual_seed(3)
    query, memory = torch.randn(1, 20, 32, generator=g), torch.randn(1, 9, 32, generator=g)
    bias = torch.zeros(1, 1, 1, 9)
    bias[..., 6:] = float("-inf")
    with torch.no_grad():
        torch.testing.assert_close(
            decoder_inference(decoder, query, memory, bias), decoder(query, memory[:, :6]), atol=2e-5, rtol=1e-5
        )


@pytest.mark.parametrize(
    "make",
    [
        lambda: _transformer(norm_first=True),
        lambda: _transformer(activation="gelu"),
        lambda: nn.Transformer(32, 4, 1, 1, 64, batch_first=False),
    ],
    ids=["pre-norm", "gelu", "sequence-first"],
)
def test_inference_supported_refuses_other_layers(make: Callable[[], nn.Transformer]) -> None:
    transformer = make()
    assert not inference_supported(transformer)
    assert not inference_supported(transformer.encoder) or not inference_supported(transformer.decoder)


def test_image_branch_eval_equals_its_module_path(monkeypatch: pytest.MonkeyPatch) -> None:
    """The image branch in eval mode gives the same features through ``transformer_inference`` as through
    ``nn.Transformer``."""
    config = ModelConfig()
    torch.manual_seed(4)
    branch = ImageBranch(num_views=config.num_views, embed_dim=64, num_lanes=12, points_per_lane=20).eval()
    sensors = sensor_batch(config, batch=2)
    with torch.no_grad():
        fast = branch(sensors)
        monkeypatch.setattr(image_branch, "inference_supported", lambda block: False)
        module = branch(sensors)
    torch.testing.assert_close(fast.lane_features, module.lane_features, atol=5e-5, rtol=1e-5)
    torch.testing.assert_close(fast.speed_feature, module.speed_feature, atol=5e-5, rtol=1e-5)
    torch.testing.assert_close(fast.signal_feature, module.signal_feature, atol=5e-5, rtol=1e-5)


def test_linear_leaves_compiled_graphs_to_f_linear(onednn_calls: list[str]) -> None:
    """Under ``torch.compile`` the operator is not called (inductor lowers it only with frozen weights)."""
    g = torch.Generator().manual_seed(5)
    x, w, b = torch.randn(300, 256, generator=g), torch.randn(512, 256, generator=g), torch.randn(512, generator=g)
    compiled = torch.compile(lambda t: linear(t, w, b, relu=True), backend="eager", fullgraph=True)
    with torch.no_grad():
        got = compiled(x)
    assert onednn_calls == []
    assert torch.equal(got, F.relu(F.linear(x, w, b)))


def test_linear_names_the_shapes_that_do_not_fit() -> None:
    with torch.no_grad(), pytest.raises(ValueError, match=r"input \[300, 256\] does not fit weight \[512, 128\]"):
        linear(torch.randn(300, 256), torch.randn(512, 128), torch.randn(512))
