"""Bad input to every ``lfp`` command: one clear line on stderr and exit status 2 — no traceback, no silent run.

Table-driven over the kinds of mistake (missing or corrupt paths, numbers <= 0, huge or non-finite, unknown
names, untrusted files); each case names the fragment its message must contain. Cases are checked in process
(``lfp_lightning.cli.main``), before any long work starts.
"""

from __future__ import annotations

import sys
from pathlib import Path

import lightning.pytorch  # noqa: F401  # its log handler must bind to pytest's session stream, not to one capsys
import pytest
import torch

from lfp_lightning.cli import main
from paths import CONFIGS
from synthetic import write_dataset

CONFIG = str(CONFIGS / "tiny.yaml")


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("cli_errors")
    write_dataset(root / "data", towns=("t",), routes_per_town=4, frames=1)
    (root / "text.ckpt").write_text("not a checkpoint\n")
    hostile = {"hyper_parameters": {"net": {"class_path": "this.LFPNet", "init_args": {}}}, "state_dict": {}}
    torch.save(hostile, root / "hostile.ckpt")
    return {"root": root, "data": root / "data", "text": root / "text.ckpt", "hostile": root / "hostile.ckpt"}


FIT = ["fit", "--config", CONFIG, "--trainer.logger=false", "--trainer.enable_checkpointing=false"]
CASES: dict[str, tuple[list[str], str]] = {
    # paths
    "fit: missing dataset": ([*FIT, "--data.data_dir", "{root}/nope"], "dataset folder does not exist"),
    "test: missing checkpoint": (
        ["test", "--config", CONFIG, "--data.data_dir", "{data}", "--ckpt_path", "{root}/missing.ckpt"],
        "not found",
    ),
    "test: text file as checkpoint": (
        ["test", "--config", CONFIG, "--data.data_dir", "{data}", "--ckpt_path", "{text}"],
        "not a readable checkpoint",
    ),
    "test: checkpoint naming an untrusted class": (
        ["test", "--config", CONFIG, "--data.data_dir", "{data}", "--ckpt_path", "{hostile}"],
        "names the class 'this.LFPNet'",
    ),
    "generate: empty --out": (["generate", "--out", "", "--routes", "1"], "empty path would write into the current"),
    "evaluate: untrusted checkpoint": (
        ["evaluate", "--suite", "short", "--ckpt", "{hostile}", "--routes", "1", "--out", "{root}/e1"],
        "this.LFPNet",
    ),
    "baseline: missing training set": (
        ["baseline", "--train", "{root}/nope", "--test", "{data}", "--out", "{root}/b.json"],
        "dataset folder does not exist",
    ),
    "export: missing checkpoint": (["export", "{root}/missing.ckpt", "{root}/x.ckpt"], "does not exist"),
    # numbers <= 0, huge, non-finite
    "fit: batch_size 0": ([*FIT, "--data.data_dir", "{data}", "--data.batch_size=0"], "batch_size must be > 0"),
    "fit: lr -1": ([*FIT, "--data.data_dir", "{data}", "--model.lr=-1"], "need lr > 0"),
    "fit: max_epochs -5": ([*FIT, "--data.data_dir", "{data}", "--trainer.max_epochs=-5"], "max_epochs"),
    "generate: --routes 0": (["generate", "--out", "{root}/g", "--routes", "0"], "must be a positive number"),
    "generate: huge --frames-per-route": (
        ["generate", "--out", "{root}/g", "--frames-per-route", "1000000000"],
        "at most 10000",
    ),
    "evaluate: --max-steps 0": (
        ["evaluate", "--suite", "short", "--agent", "expert", "--max-steps", "0", "--out", "{root}/e2"],
        "max_steps: must be > 0",
    ),
    "evaluate: --traffic -5": (
        ["evaluate", "--suite", "short", "--agent", "expert", "--traffic", "-5", "--out", "{root}/e3"],
        "vehicles_per_lane_km",
    ),
    "quickstart: --lr inf": (
        ["quickstart", "--lr", "inf", "--data", "{root}/q", "--out", "{root}/q"],
        "--lr: must be a finite number",
    ),
    "bench: --repeats 0": (["bench", "--repeats", "0"], "repeats"),
    # unknown names
    "fit: unknown backbone": (
        [*FIT, "--data.data_dir", "{data}", "--model.net.init_args.image_branch.init_args.backbone=resnet999"],
        "resnet999",
    ),
    "generate: unknown test town": (["generate", "--out", "{root}/g", "--test-towns", "nowhere"], "nowhere"),
    "generate: test town not generated": (
        ["generate", "--out", "{root}/g", "--towns", "town_grid", "--test-towns", "town_eval"],
        "not among --towns",
    ),
    "lfp: unknown command": (["frobnicate"], "unknown command"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_bad_input_is_one_clear_line_and_exit_2(
    case: str, files: dict[str, Path], capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(files["root"])  # nothing may land in the working folder
    monkeypatch.delenv("LFP_DEBUG", raising=False)
    argv, fragment = CASES[case]
    argv = [a.format(**{k: str(v) for k, v in files.items()}) for a in argv]
    imported_before = "this" in sys.modules
    status = main(argv)
    err = capsys.readouterr().err
    assert status == 2, f"{case}: exit {status}\n{err}"
    assert "Traceback" not in err, err
    assert fragment in err, f"{case}: {fragment!r} not in\n{err}"
    assert imported_before or "this" not in sys.modules, "an untrusted module was imported"
    assert not (files["root"] / "dataset.json").exists()


def test_lfp_debug_keeps_the_traceback(files: dict[str, Path], monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("LFP_DEBUG", "1")
    monkeypatch.chdir(files["root"])
    with pytest.raises(ValueError, match="dataset folder does not exist"):
        main([*FIT, "--data.data_dir", str(files["root"] / "nope")])


@pytest.mark.parametrize(("argv", "fragment"), [(["--trials", "-1"], "--trials: expected >= 1"),
                                                (["--workers", "0"], "--workers: expected >= 1")])  # fmt: skip
def test_sweep_cli_refuses_nonsense_counts(argv: list[str], fragment: str, capsys: pytest.CaptureFixture[str]) -> None:
    from sweeps.loss_sweep import main as sweep_main

    assert sweep_main(argv) == 2
    assert fragment in capsys.readouterr().err
