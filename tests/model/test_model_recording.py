"""Recording components' constructor arguments (``RecordsInitArgs``) and what a checkpoint does without them."""

from __future__ import annotations

import copy
import pickle
from pathlib import Path

import pytest
import torch
from lightning.pytorch import Trainer
from torch import Tensor, nn

from lfp_lightning.model import LFPFusion, LFPHeads, LFPNet, RecordsInitArgs, component_config
from lfp_lightning.model.recording import ConfigNotRecordedError
from lfp_lightning.training.module import LFPModule
from lfp_lightning.variants import build
from model_helpers import MICRO, sensor_batch

HERE = __name__ + "."  # this test module's class paths, trusted when loading its checkpoints


class SharpFusion(LFPFusion):
    """A user's fusion without its own ``__init__``: it records the arguments of ``LFPFusion``'s."""

    def weights(self, lane_weight: Tensor) -> tuple[Tensor, Tensor]:
        alpha, beta = super().weights(lane_weight)
        return alpha.square(), beta


class PlainHeads(nn.Module):
    """A user's plain ``nn.Module`` heads (no ``RecordsInitArgs``), wrapping the project's."""

    def __init__(self, embed_dim: int, num_lanes: int, points_per_lane: int) -> None:
        super().__init__()
        self.embed_dim, self.num_lanes, self.points_per_lane = embed_dim, num_lanes, points_per_lane
        self.inner = LFPHeads(embed_dim, num_lanes, points_per_lane)

    def forward(self, *features: Tensor) -> tuple[object, Tensor, Tensor]:
        return self.inner(*features)


class Scaled(RecordsInitArgs, nn.Module):
    def __init__(self, size: int, **options: float) -> None:
        super().__init__()
        self.size, self.options = size, options


def _net(fusion: nn.Module | None = None, heads: nn.Module | None = None) -> LFPNet:
    torch.manual_seed(0)
    net = build("D", MICRO)
    return LFPNet(net.image_branch, net.lidar_branch, fusion or net.fusion, heads or net.heads)


def _save(module: LFPModule, path: Path) -> Path:
    trainer = Trainer(accelerator="cpu", logger=False, enable_progress_bar=False, enable_model_summary=False)
    trainer.strategy.connect(module)
    trainer.save_checkpoint(path)
    return path


def _same_output(a: nn.Module, b: nn.Module) -> bool:
    sensors = sensor_batch(MICRO, batch=1)
    with torch.no_grad():
        out_a, out_b = a.eval()(sensors), b.eval()(sensors)
    return torch.equal(out_a.lanes.points, out_b.lanes.points) and torch.equal(out_a.signal, out_b.signal)


def test_arguments_are_recorded_with_defaults_without_touching_init() -> None:
    heads = LFPHeads(32, num_lanes=4)
    assert heads.init_args == {"embed_dim": 32, "num_lanes": 4, "points_per_lane": 20}
    assert "__wrapped__" not in vars(LFPHeads.__init__)  # the constructor is the class's own function
    assert Scaled(3, gain=2.0).init_args == {"size": 3, "gain": 2.0}  # **kwargs kept by name


def test_a_subclass_without_its_own_init_records_and_round_trips(tmp_path: Path) -> None:
    fusion = SharpFusion(detach_lane_weight=False)
    assert component_config(fusion) == {
        "class_path": f"{HERE}SharpFusion",
        "init_args": {"detach_lane_weight": False},
    }
    module = LFPModule(_net(fusion=fusion))
    path = _save(module, tmp_path / "sharp.ckpt")
    restored = LFPModule.load_from_checkpoint(path, weights_only=True, trusted_classes=[HERE])
    assert type(restored.net.fusion) is SharpFusion and restored.net.fusion.detach_lane_weight is False
    assert _same_output(module.net, restored.net)


def test_copies_and_pickles_keep_the_record() -> None:
    heads = LFPHeads(16, 4, 8)
    for clone in (copy.deepcopy(heads), pickle.loads(pickle.dumps(heads))):
        assert clone.init_args == heads.init_args


def test_component_config_names_the_part_that_did_not_record() -> None:
    with pytest.raises(ConfigNotRecordedError, match=r"net\.init_args\.heads is a .*PlainHeads, which did not"):
        component_config(_net(heads=PlainHeads(32, 4, 8)), "net")


def test_a_plain_component_keeps_weights_only_and_must_be_passed_back(tmp_path: Path) -> None:
    """Fallback for a component without a record: a warning, weights in the checkpoint, the net passed back."""
    with pytest.warns(UserWarning, match=r"net\.init_args\.heads is a .*PlainHeads.*load_from_checkpoint\(path, net="):
        module = LFPModule(_net(heads=PlainHeads(32, 4, 8)))
    assert module.hparams["net"] is None and module.hparams["not_recorded"] == ["net"]
    assert module.hparams["loss"]["class_path"] == "lfp_lightning.training.loss.LFPLoss"
    with torch.no_grad():
        for parameter in module.net.parameters():
            parameter.add_(0.01 * torch.randn_like(parameter))  # weights differ from a fresh build
    path = _save(module, tmp_path / "plain.ckpt")
    assert torch.load(path, weights_only=True)["hyper_parameters"]["net"] is None
    with pytest.raises(ValueError, match=r"stores the weights of its net but not their configuration.*net=\.\.\."):
        LFPModule.load_from_checkpoint(path, weights_only=True)
    with pytest.warns(UserWarning, match="did not record"):
        restored = LFPModule.load_from_checkpoint(path, weights_only=True, net=_net(heads=PlainHeads(32, 4, 8)))
    assert _same_output(module.net, restored.net)
