"""``OneDnnConv2d`` against ``F.conv2d``; when it falls back; the swap keeps parameters and state-dict keys."""

from __future__ import annotations

from typing import Any

import pytest
import torch
import torch.nn.functional as F
import torchvision
from torch import nn

from lfp_lightning import accel
from lfp_lightning.accel import onednn
from lfp_lightning.accel.onednn import OneDnnConv2d, onednn_inference_ok, use_onednn_convolutions
from lfp_lightning.model.image_branch import ResNetBackbone

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning:torch")  # PyTorch's notes on its own flags

needs_onednn = pytest.mark.skipif(not onednn.onednn_available(), reason="this PyTorch has no enabled oneDNN")


@pytest.fixture
def direct_calls(monkeypatch: pytest.MonkeyPatch) -> list[tuple[int, ...]]:
    """Counts the calls that reach ``torch.mkldnn_convolution`` (the weight shape of each)."""
    calls: list[tuple[int, ...]] = []
    real = torch.mkldnn_convolution

    def counted(input: torch.Tensor, weight: torch.Tensor, *args: Any) -> torch.Tensor:
        calls.append(tuple(weight.shape))
        return real(input, weight, *args)

    monkeypatch.setattr(torch, "mkldnn_convolution", counted)
    return calls


def _conv(**kwargs: Any) -> OneDnnConv2d:
    torch.manual_seed(0)
    return OneDnnConv2d(16, 24, **{"kernel_size": 1, **kwargs}).eval()


@needs_onednn
@pytest.mark.parametrize(
    "kwargs",
    [
        {},
        {"kernel_size": 3, "padding": 1},
        {"kernel_size": 3, "stride": 2, "padding": 1, "bias": False},
        {"kernel_size": 3, "dilation": 2, "padding": 2, "groups": 4},
    ],
)
@pytest.mark.parametrize("channels_last", [False, True])
def test_direct_convolution_equals_f_conv2d(
    kwargs: dict[str, Any], channels_last: bool, direct_calls: list[tuple[int, ...]]
) -> None:
    conv = _conv(**kwargs)
    x = torch.randn(2, 16, 13, 17, generator=torch.Generator().manual_seed(1))
    if channels_last:
        x = x.contiguous(memory_format=torch.channels_last)
    with torch.no_grad():
        got = conv(x)
        expected = F.conv2d(x, conv.weight, conv.bias, conv.stride, conv.padding, conv.dilation, conv.groups)
    assert direct_calls == [tuple(conv.weight.shape)]
    torch.testing.assert_close(got, expected, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("case", ["needs_grad", "float64", "autocast", "onednn_off", "reflect_padding", "unbatched"])
def test_falls_back_to_nn_conv2d(case: str, direct_calls: list[tuple[int, ...]]) -> None:
    """Autograd, other dtypes, autocast, a disabled oneDNN and what oneDNN's call cannot express run ``nn.Conv2d``."""
    conv = _conv(padding_mode="reflect", kernel_size=3, padding=1) if case == "reflect_padding" else _conv()
    reference = nn.Conv2d(16, 24, conv.kernel_size, conv.stride, conv.padding, padding_mode=conv.padding_mode)  # type: ignore[arg-type]
    reference.load_state_dict(conv.state_dict())
    x = torch.randn(16, 9, 11) if case == "unbatched" else torch.randn(2, 16, 9, 11)
    if case == "needs_grad":
        got = conv(x)
        got.sum().backward()
        assert conv.weight.grad is not None
        assert torch.equal(got, reference(x))
    elif case == "float64":
        conv.double(), reference.double()
        with torch.no_grad():
            assert torch.equal(conv(x.double()), reference(x.double()))
    elif case == "autocast":
        with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
            got, expected = conv(x), reference(x)
        assert got.dtype == torch.bfloat16 and torch.equal(got, expected)
    elif case == "onednn_off":
        with torch.no_grad(), torch.backends.mkldnn.flags(enabled=False):
            assert not onednn_inference_ok(x)
            assert torch.equal(conv(x), reference(x))
    else:
        with torch.no_grad():
            assert torch.equal(conv(x), reference(x))
    assert direct_calls == []


def test_inference_ok_needs_cpu_float32_without_gradient() -> None:
    x = torch.randn(3)
    assert onednn_inference_ok(x, None) is onednn.onednn_available()
    assert not onednn_inference_ok(x.double())
    assert not onednn_inference_ok(x, torch.randn(3, requires_grad=True))
    with torch.no_grad():
        assert onednn_inference_ok(torch.randn(3, requires_grad=True)) is onednn.onednn_available()


@needs_onednn
def test_wrong_channels_name_both_shapes() -> None:
    with torch.no_grad(), pytest.raises(ValueError, match=r"input \[1, 8, 5, 5\] has 8 channels, the layer takes 16"):
        _conv()(torch.randn(1, 8, 5, 5))


def test_swap_keeps_parameters_keys_and_subclasses() -> None:
    """Every plain ``Conv2d`` is replaced by one holding the same parameter objects; subclasses stay."""

    class OwnConv(nn.Conv2d):
        pass

    torch.manual_seed(0)
    net = nn.Sequential(
        nn.Conv2d(3, 4, 3), nn.Sequential(nn.BatchNorm2d(4), nn.Conv2d(4, 4, 1, bias=False)), OwnConv(4, 2, 1)
    )
    weights = [net[0].weight, net[1][1].weight, net[2].weight]
    keys = list(net.state_dict())
    net.eval()
    assert use_onednn_convolutions(net) is net
    assert [type(m) for m in (net[0], net[1][1], net[2])] == [OneDnnConv2d, OneDnnConv2d, OwnConv]
    swapped = [net[0].weight, net[1][1].weight, net[2].weight]
    assert all(a is b for a, b in zip(swapped, weights, strict=True))  # the same objects: optimisers keep them
    assert net[1][1].bias is None and not net[0].training
    assert list(net.state_dict()) == keys


@needs_onednn
def test_backbone_trunk_is_direct_and_equals_torchvision(
    direct_calls: list[tuple[int, ...]], monkeypatch: pytest.MonkeyPatch
) -> None:
    """By default the ResNet trunk is torchvision's; ``accel.apply`` with the opt-in kernels on sends every
    convolution to oneDNN, and the output is still torchvision's module's."""
    backbone = ResNetBackbone("resnet18", num_stages=2).eval()
    assert not any(isinstance(m, OneDnnConv2d) for m in backbone.modules())
    assert accel.apply(backbone) is backbone and not any(isinstance(m, OneDnnConv2d) for m in backbone.modules())
    monkeypatch.setattr(accel, "_enabled", True)
    accel.apply(backbone)
    torch.manual_seed(0)
    reference = torchvision.models.resnet18(weights=None)
    trunk = nn.Sequential(
        reference.conv1, reference.bn1, reference.relu, reference.maxpool, reference.layer1, reference.layer2
    )
    trunk.load_state_dict(backbone.trunk.state_dict())
    trunk.eval()
    x = torch.randn(2, 3, 64, 96, generator=torch.Generator().manual_seed(2))
    with torch.no_grad():
        got = backbone(x)
        assert len(direct_calls) == sum(isinstance(m, nn.Conv2d) for m in trunk.modules())
        expected = trunk(x.contiguous(memory_format=torch.channels_last))
    torch.testing.assert_close(got, expected, atol=1e-4, rtol=1e-4)


def test_compiled_graphs_keep_nn_conv2d(direct_calls: list[tuple[int, ...]]) -> None:
    """Under ``torch.compile`` the direct call steps aside (inductor picks its own kernels)."""
    conv = _conv(kernel_size=3, padding=1)
    x = torch.randn(1, 16, 8, 8, generator=torch.Generator().manual_seed(3))
    compiled = torch.compile(conv, backend="eager", fullgraph=True)
    with torch.no_grad():
        got = compiled(x)
        expected = F.conv2d(x, conv.weight, conv.bias, padding=1)
    assert direct_calls == []
    assert torch.equal(got, expected)


@needs_onednn
@pytest.mark.filterwarnings("ignore::FutureWarning", "ignore::torch.jit.TracerWarning")  # trace is deprecated
def test_graph_capture_records_plain_convolutions_where_documented() -> None:
    """docs/model.md, known limits: ``torch.jit.trace`` records the direct call unless oneDNN is turned off;
    ``torch.export`` records PyTorch's own convolution."""
    conv = _conv()
    x = torch.randn(1, 16, 6, 6)
    with torch.no_grad():
        assert "mkldnn" in str(torch.jit.trace(conv, x).graph)
        with torch.backends.mkldnn.flags(enabled=False):
            assert "mkldnn" not in str(torch.jit.trace(conv, x).graph)
    assert "mkldnn" not in str(torch.export.export(conv, (x,)).graph)


def test_fx_tracing_and_feature_extraction_see_plain_convolutions(monkeypatch: pytest.MonkeyPatch) -> None:
    """With ``OneDnnConv2d`` the trunk stays FX-traceable as torchvision's is (feature extraction, quantisation)."""
    from torchvision.models.feature_extraction import create_feature_extractor

    monkeypatch.setattr(accel, "_enabled", True)
    backbone = accel.apply(ResNetBackbone("resnet18", num_stages=2).eval())
    traced = torch.fx.symbolic_trace(backbone.trunk)
    assert sum(node.target is F.conv2d for node in traced.graph.nodes) == sum(
        isinstance(m, nn.Conv2d) for m in backbone.trunk.modules()
    )
    x = torch.randn(1, 3, 64, 96, generator=torch.Generator().manual_seed(4))
    with torch.no_grad():
        torch.testing.assert_close(traced(x), backbone.trunk(x), atol=1e-5, rtol=1e-5)
        features = create_feature_extractor(backbone.trunk, return_nodes={"4": "layer1"})(x)
    assert features["layer1"].shape == (1, 64, 16, 24)
