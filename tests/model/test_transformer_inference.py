"""The eval-time transformer forward (``model.transformer_inference``, plain PyTorch by default) against
PyTorch's modules, and the image branch's two paths (``nn.Transformer``; with ``lfp_lightning.accel`` on, the
functional forward)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pytest
import torch
from torch import nn

from lfp_lightning import accel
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


def _transformer(e: int = 64, layers: int = 2, **kwargs: Any) -> nn.Transformer:
    torch.manual_seed(0)
    return nn.Transformer(e, 4, layers, layers, 4 * e, dropout=0.1, batch_first=True, **kwargs).eval()


def test_transformer_inference_equals_the_module() -> None:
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
    """The image branch in eval mode gives the same features with the opt-in kernels (``transformer_inference``)
    as by default (``nn.Transformer``)."""
    config = ModelConfig()
    torch.manual_seed(4)
    branch = ImageBranch(num_views=config.num_views, embed_dim=64, num_lanes=12, points_per_lane=20).eval()
    sensors = sensor_batch(config, batch=2)
    with torch.no_grad():
        module = branch(sensors)
        monkeypatch.setattr(accel, "_enabled", True)
        fast = branch(sensors)
    torch.testing.assert_close(fast.lane_features, module.lane_features, atol=5e-5, rtol=1e-5)
    torch.testing.assert_close(fast.speed_feature, module.speed_feature, atol=5e-5, rtol=1e-5)
    torch.testing.assert_close(fast.signal_feature, module.signal_feature, atol=5e-5, rtol=1e-5)


def test_linear_names_the_shapes_that_do_not_fit() -> None:
    with torch.no_grad(), pytest.raises(ValueError, match=r"input \[300, 256\] does not fit weight \[512, 128\]"):
        linear(torch.randn(300, 256), torch.randn(512, 128), torch.randn(512))
