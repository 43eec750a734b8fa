"""Checkpoints written before the folder layout of issue 32 load through every public loader and compute what they
computed before the move.

``checkpoints/lfp_cpu.ckpt`` names ``lfp_lightning.loss.LFPLoss`` and ``lfp_lightning.matching.SlotOrderMatcher``,
modules that now live in ``training/``; ``core.trusted.MOVED_CLASS_PATHS`` rewrites such class paths when a
checkpoint is read. ``data/lfp_cpu_output.pt`` holds the shipped network's output on ``reference_input()``,
computed on one thread by the code of commit 380a07a (before the move, through ``agents.lfp_agent.load_net``).
Each loader's network must give it bit for bit (``torch.equal``) under the torch version and CPU capability it was
made with (its ``meta``), elsewhere within float rounding.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import torch
from lightning.pytorch import LightningDataModule
from torch import Tensor, nn

import import_graph  # tests/import_graph.py
from lfp_lightning.agents.lfp_agent import load_net
from lfp_lightning.cli import main
from lfp_lightning.cli.lightning_cli import LFPArgumentParser, LFPLightningCLI
from lfp_lightning.core.trusted import MOVED_CLASS_PATHS, check_checkpoint_classes, upgrade_class_paths
from lfp_lightning.training.loss import LFPLoss
from lfp_lightning.training.matching import SlotOrderMatcher
from lfp_lightning.training.module import LFPModule
from model_helpers import MICRO, sensor_batch
from paths import CONFIGS, ROOT
from synthetic import tiny_rig, write_dataset

CHECKPOINT = ROOT / "checkpoints" / "lfp_cpu.ckpt"
REFERENCE = Path(__file__).resolve().parent / "data" / "lfp_cpu_output.pt"
OLD_LOSS, OLD_MATCHER = "lfp_lightning.loss.LFPLoss", "lfp_lightning.matching.SlotOrderMatcher"


def reference_input() -> Any:
    """Two frames of the shipped checkpoint's rig shape: 4 views of 64 x 128, 3000 LiDAR points (seeded)."""
    return sensor_batch(dataclasses.replace(MICRO, num_views=4, image_size=(64, 128)), batch=2, points=3000, seed=0)


def outputs(net: nn.Module) -> dict[str, Tensor]:
    """``net``'s ``LFPOutput`` on ``reference_input()`` (eval, one thread), flattened to ``{field: tensor}``."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with torch.no_grad():
            out = net.eval()(reference_input())
    finally:
        torch.set_num_threads(threads)
    flat = {f"lanes.{f.name}": getattr(out.lanes, f.name) for f in dataclasses.fields(out.lanes)}
    flat.update({name: getattr(out, name) for name in ("lane_prior", "lane_weight", "speed", "signal")})
    flat.update({f"aux.{name}": value for name, value in out.aux.items()})
    return flat


def class_paths(value: Any) -> Iterator[str]:
    if isinstance(value, dict):
        for key, item in value.items():
            if key in ("class_path", "_class_path"):
                yield item
            else:
                yield from class_paths(item)
    elif isinstance(value, (list, tuple)):
        for item in value:
            yield from class_paths(item)


@pytest.fixture(scope="module")
def reference() -> dict[str, Any]:
    return torch.load(REFERENCE, map_location="cpu", weights_only=True)


def assert_as_before(net: nn.Module, reference: dict[str, Any]) -> None:
    got, expected, meta = outputs(net), reference["outputs"], reference["meta"]
    assert sorted(got) == sorted(expected)
    same_machine = meta["torch"] == str(torch.__version__) and meta["cpu_capability"] == (
        torch.backends.cpu.get_cpu_capability()
    )
    for name, value in expected.items():
        if same_machine:
            assert torch.equal(got[name], value), f"{name} differs from the output before the move"
        else:
            torch.testing.assert_close(got[name], value, rtol=1e-4, atol=1e-5, msg=f"{name} differs")


def test_the_shipped_checkpoint_names_old_class_paths() -> None:
    hparams = torch.load(CHECKPOINT, map_location="cpu", weights_only=True)["hyper_parameters"]
    assert {OLD_LOSS, OLD_MATCHER} <= set(class_paths(hparams))
    upgraded = check_checkpoint_classes(CHECKPOINT)
    assert upgraded["loss"]["class_path"] == "lfp_lightning.training.loss.LFPLoss"
    assert upgraded["loss"]["init_args"]["matcher"]["class_path"] == "lfp_lightning.training.matching.SlotOrderMatcher"
    assert upgraded["net"] == hparams["net"]  # lfp_lightning.model.* did not move


def test_upgrade_rewrites_moved_modules_exactly() -> None:
    hparams = {
        "net": {"class_path": "lfp_lightning.model.LFPNet", "init_args": {}},
        "loss": {"class_path": OLD_LOSS, "init_args": {"matcher": {"class_path": OLD_MATCHER}}},
        "parts": [{"class_path": "lfp_lightning.closed_loop.runner.ClosedLoopRunner"}],
        "_class_path": "lfp_lightning.module.LFPModule",
        "new": {"class_path": "lfp_lightning.closed_loop.runner.runner.ClosedLoopRunner"},
        "other": {"class_path": "my_project.loss.Loss"},
    }
    before = repr(hparams)
    upgraded = upgrade_class_paths(hparams)
    assert repr(hparams) == before  # the input is not changed
    assert upgraded["net"] == hparams["net"]
    assert upgraded["loss"]["class_path"] == "lfp_lightning.training.loss.LFPLoss"
    assert upgraded["loss"]["init_args"]["matcher"]["class_path"] == "lfp_lightning.training.matching.SlotOrderMatcher"
    assert upgraded["parts"][0]["class_path"] == "lfp_lightning.closed_loop.runner.runner.ClosedLoopRunner"
    assert upgraded["_class_path"] == "lfp_lightning.training.module.LFPModule"
    assert upgraded["new"] == hparams["new"] and upgraded["other"] == hparams["other"]


def test_the_map_names_every_module_at_its_new_home_only() -> None:
    known = import_graph.modules()
    for old, new in MOVED_CLASS_PATHS.items():
        assert new in known and known[new].name != "__init__.py", f"{new}: no such module"
        # the old name is gone, or is now the folder of the module that took its place (closed_loop.runner)
        assert old not in known or known[old].name == "__init__.py", f"{old} still exists"


def test_load_net(reference: dict[str, Any]) -> None:
    assert_as_before(load_net(CHECKPOINT), reference)


def test_lfp_module_load_from_checkpoint(reference: dict[str, Any]) -> None:
    module = LFPModule.load_from_checkpoint(CHECKPOINT, map_location="cpu", weights_only=True)
    assert type(module.loss) is LFPLoss and type(module.loss.matcher) is SlotOrderMatcher
    assert_as_before(module.net, reference)


def test_lfp_export(tmp_path: Path, reference: dict[str, Any]) -> None:
    target = tmp_path / "exported.ckpt"
    assert main(["export", str(CHECKPOINT), str(target)]) == 0
    hparams = torch.load(target, map_location="cpu", weights_only=True)["hyper_parameters"]
    written = set(class_paths(hparams))
    assert "lfp_lightning.training.loss.LFPLoss" in written and not written & {OLD_LOSS, OLD_MATCHER}
    assert_as_before(load_net(target), reference)
    assert_as_before(LFPModule.load_from_checkpoint(target, map_location="cpu").net, reference)


def test_lightning_cli_ckpt_path(tmp_path: Path, reference: dict[str, Any]) -> None:
    """``lfp validate --ckpt_path`` builds the model from the checkpoint's hyper-parameters, over the config's
    (``tiny.yaml``: N_d = 12, its loss at the new home; the checkpoint's N_d = 8)."""
    data = tmp_path / "data"
    splits = {"train": ["town_a"], "val": ["town_b"], "test": ["town_c"]}
    write_dataset(data, rig=tiny_rig(width=128, height=64), n_lanes=8, n_points=20, frames=2, splits=splits)
    args = ["validate", "--config", str(CONFIGS / "tiny.yaml"), f"--data.init_args.data_dir={data}"]
    args += [f"--ckpt_path={CHECKPOINT}", f"--trainer.default_root_dir={tmp_path}", "--trainer.logger=false"]
    args += ["--trainer.limit_val_batches=1", "--trainer.enable_progress_bar=false", "--trainer.accelerator=cpu"]
    cli = LFPLightningCLI(
        LFPModule,
        LightningDataModule,
        subclass_mode_data=True,
        parser_class=LFPArgumentParser,
        args=args,
        save_config_kwargs={"overwrite": True},
        auto_configure_optimizers=False,
    )
    assert cli.config["validate"]["model"]["loss"]["class_path"] == "lfp_lightning.training.loss.LFPLoss"
    assert cli.model.net.num_lanes == 8 and type(cli.model.loss.matcher) is SlotOrderMatcher
    assert_as_before(cli.model.net, reference)
