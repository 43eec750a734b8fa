"""Checkpoints are data: only trusted class paths are imported; a diverged run stops naming step and field."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch
from torchmetrics import MetricCollection

from lfp_lightning.agents.lfp_agent import load_net
from lfp_lightning.core.trusted import UntrustedCheckpointError, check_class_paths
from lfp_lightning.training.module import LFPModule, NonFiniteLossError
from lfp_lightning.variants import build
from model_helpers import MICRO, labelled_batch


def _hostile(tmp_path: Path, where: str) -> Path:
    """A checkpoint whose hyper-parameters name ``this`` (a module that prints on import) at ``where``."""
    hparams = {"net": {"class_path": "lfp_lightning.model.net.LFPNet", "init_args": {"fusion": {}}}, "lr": 1e-3}
    if where == "net":
        hparams["net"]["class_path"] = "this.LFPNet"
    else:
        hparams["net"]["init_args"]["fusion"] = {"class_path": "this.Fusion", "init_args": {}}
    path = tmp_path / f"{where}.ckpt"
    torch.save({"hyper_parameters": hparams, "state_dict": {}}, path)
    return path


@pytest.mark.parametrize("where", ["net", "nested"])
def test_untrusted_class_paths_are_refused_before_any_import(tmp_path: Path, where: str) -> None:
    assert "this" not in sys.modules
    path = _hostile(tmp_path, where)
    expected = "net" if where == "net" else r"net\.init_args\.fusion"
    with pytest.raises(
        UntrustedCheckpointError, match=rf"{expected} names the class 'this\.\w+'.*nothing was imported"
    ):
        LFPModule.load_from_checkpoint(path, weights_only=True)
    with pytest.raises(UntrustedCheckpointError, match="this"):
        load_net(path)
    assert "this" not in sys.modules


def test_trusted_prefixes_can_be_extended(monkeypatch: pytest.MonkeyPatch) -> None:
    hparams = {
        "net": {"class_path": "my_project.nets.Net"},
        "loss": {"class_path": "lfp_lightning.training.loss.LFPLoss"},
    }
    with pytest.raises(UntrustedCheckpointError, match=r"my_project\.nets\.Net"):
        check_class_paths(hparams, "ckpt")
    check_class_paths(hparams, "ckpt", trusted=["my_project."])
    monkeypatch.setenv("LFP_TRUSTED_CLASSES", "other., my_project.nets.")
    check_class_paths(hparams, "ckpt")
    with pytest.raises(UntrustedCheckpointError):
        check_class_paths({"x": [{"class_path": 5}]}, "ckpt")  # not even a string


def test_a_real_checkpoint_still_loads(tmp_path: Path) -> None:
    module = LFPModule(build("D", MICRO), metrics=MetricCollection({}))
    path = tmp_path / "ok.ckpt"
    torch.save({"hyper_parameters": dict(module.hparams), "state_dict": module.state_dict(),
                "pytorch-lightning_version": "2.6.0"}, path)  # fmt: skip
    restored = LFPModule.load_from_checkpoint(path, weights_only=True)
    assert torch.equal(restored.net.heads.speed[-1].weight, module.net.heads.speed[-1].weight)


@pytest.mark.parametrize("split", ["train", "val"])
def test_non_finite_output_stops_with_the_step_and_the_field(split: str) -> None:
    module = LFPModule(build("D", MICRO), lr=1e-3, metrics=MetricCollection({}))
    with torch.no_grad():
        module.net.heads.speed[-1].weight.fill_(float("nan"))
    with pytest.raises(NonFiniteLossError, match=rf"{split} step 0: the network output is NaN or inf in \['speed'\]"):
        (module.training_step if split == "train" else module.validation_step)(labelled_batch(MICRO), 0)
