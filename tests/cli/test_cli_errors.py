"""Bad input to every ``lfp`` command: one clear line on stderr and exit status 2 — no traceback, no silent run.

Table-driven over the kinds of mistake (missing or corrupt paths, numbers <= 0, huge or non-finite, unknown
names, untrusted files); each case names the fragment its message must contain. Cases are checked in process
(``lfp_lightning.cli.main``), before any long work starts.
"""

from __future__ import annotations

import json
import shutil
import sys
import zlib
from pathlib import Path

import lightning.pytorch  # noqa: F401  # its log handler must bind to pytest's session stream, not to one capsys
import numpy as np
import pytest
import torch
from PIL import Image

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
    (root / "a_file").write_text("a file, not a folder\n")
    write_dataset(root / "one", towns=("t",), routes_per_town=1, frames=1)
    found = {"root": root, "data": root / "data", "text": root / "text.ckpt", "hostile": root / "hostile.ckpt"}
    found.update({"file": root / "a_file", "one": root / "one"})
    found.update(_corrupt_copies(root))
    return found


def _corrupt_copies(root: Path) -> dict[str, Path]:
    """Copies of ``root/data`` with one kind of damage each (every route's frame 0)."""
    made: dict[str, Path] = {}

    def copy(name: str) -> Path:
        made[name] = shutil.copytree(root / "data", root / name)
        return made[name]

    (copy("as_list") / "dataset.json").write_text("[]\n")
    index = json.loads((root / "data" / "dataset.json").read_text())
    index["routes"][0]["name"] = "../../.."
    (copy("dotdot") / "dataset.json").write_text(json.dumps(index))
    routes = [r["name"] for r in json.loads((root / "data" / "dataset.json").read_text())["routes"]]
    for route in routes:
        labels = copy("npz") if route == routes[0] else made["npz"]
        path = labels / route / "labels" / "0000.npz"
        path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    for route in routes:
        folder = copy("far") if route == routes[0] else made["far"]
        path = folder / route / "labels" / "0000.npz"
        with np.load(path) as archive:
            arrays = {k: archive[k] for k in archive.files}
        arrays["points"] = np.full_like(arrays["points"], 1e30)
        np.savez(path, **arrays)
        scan = folder / route / "lidar" / "0000.npy"
        np.save(scan, np.full((4, 4), 1e30, np.float32))
    for route in routes:
        folder = copy("bomb") if route == routes[0] else made["bomb"]
        Image.new("RGB", (8, 8)).save(folder / route / "rgb_front" / "0000.png")
        path = folder / route / "rgb_front" / "0000.png"
        data = bytearray(path.read_bytes())
        data[16:24] = (15000).to_bytes(4, "big") + (15000).to_bytes(4, "big")  # IHDR width, height
        data[29:33] = zlib.crc32(bytes(data[12:29])).to_bytes(4, "big")  # the chunk's CRC
        path.write_bytes(bytes(data))
    return made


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
    "generate: negative --seed": (["generate", "--out", "{root}/g", "--seed", "-1"], "--seed: expected an integer in"),
    "evaluate: negative --seed": (
        ["evaluate", "--suite", "short", "--agent", "brake", "--seed", "-1", "--out", "{root}/e2"],
        "--seed: expected an integer in",
    ),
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
    # parse errors of LightningCLI: one line, not the whole usage and a nested union message
    "fit: wrong type in a data key": (
        [*FIT, "--data.data_dir", "{data}", "--data.init_args.batch_size=abc"],
        "Parser key \"batch_size\": Expected a <class 'int'>. Got value: abc",
    ),
    "fit: negative gradient_clip_val": (
        [*FIT, "--data.data_dir", "{data}", "--trainer.gradient_clip_val=-1"],
        "trainer.gradient_clip_val: expected a finite value >= 0",
    ),
    # paths: a file where a folder is expected, an empty path
    "generate: --out under a file": (["generate", "--out", "{file}/ds", "--routes", "1"], "is a file, not a folder"),
    "evaluate: empty --out": (
        ["evaluate", "--suite", "short", "--agent", "brake", "--out", ""],
        "--out: give a folder",
    ),
    "evaluate: --record under a file": (
        ["evaluate", "--suite", "short", "--agent", "brake", "--record", "{file}/v", "--out", "{root}/e4"],
        "--record",
    ),
    "bench: --dataset missing": (["bench", "--only", "features", "--dataset", "{root}/nope"], "does not exist"),
    "export: checkpoint naming an untrusted class": (["export", "{hostile}", "{root}/x.ckpt"], "this.LFPNet"),
    # unknown names
    "bench: unknown device": (["bench", "--device", "tpu"], "--device: expected cpu or cuda"),
    "bench: unknown town": (["bench", "--town", "nowhere"], "--town: unknown town 'nowhere'"),
    "evaluate: unknown weather": (
        ["evaluate", "--suite", "short", "--agent", "brake", "--weather", "Sunny", "--out", "{root}/e5"],
        "unknown preset 'Sunny'",
    ),
    "evaluate: unknown device": (
        ["evaluate", "--suite", "short", "--untrained", "D", "--device", "tpu", "--out", "{root}/e6"],
        "--device: expected cpu or cuda",
    ),
    # numbers: huge sizes refused up front
    "generate: huge --width": (["generate", "--out", "{root}/g", "--width", "1000000"], "pixels a camera image"),
    "generate: negative --perturb-lateral": (
        ["generate", "--out", "{root}/g", "--perturb-lateral", "-1"],
        "lateral_m must be a finite number >= 0",
    ),
    # corrupt data (dataset.json, route names, labels, LiDAR, image headers)
    "baseline: dataset.json holding a list": (
        ["baseline", "--train", "{as_list}", "--test", "{as_list}"],
        "expected a JSON object",
    ),
    "show: route name '../../..'": (
        ["show", "{dotdot}", "--frame", "route_0001/0", "--out", "{root}/s.png"],
        "not a plain folder name",
    ),
    "baseline: truncated labels": (["baseline", "--train", "{npz}", "--test", "{npz}"], "corrupt or truncated .npz"),
    "baseline: label points of 1e30": (["baseline", "--train", "{far}", "--test", "{far}"], "outside the BEV range"),
    "show: LiDAR of 1e30": (
        ["show", "{far}", "--frame", "route_0000/0", "--out", "{root}/s.png"],
        "beyond the rig's range",
    ),
    "show: 15000x15000 image header": (
        ["show", "{bomb}", "--frame", "route_0000/0", "--out", "{root}/s.png"],
        "DecompressionBombError",  # PIL refuses the header before the pixel check
    ),
    # empty splits
    "baseline: one route, empty test split": (["baseline", "--train", "{one}", "--test", "{one}"], "split is empty"),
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
                                                (["--workers", "0"], "--workers: expected >= 1"),
                                                (["--spread", "nan"], "--spread: expected a finite factor > 1"),
                                                (["--seeds", "0"], "--seeds: expected >= 1")])  # fmt: skip
def test_sweep_cli_refuses_nonsense_counts(argv: list[str], fragment: str, capsys: pytest.CaptureFixture[str]) -> None:
    from sweeps.loss_sweep import main as sweep_main

    assert sweep_main(argv) == 2
    assert fragment in capsys.readouterr().err


@pytest.mark.parametrize("module", ["loss_sweep", "ablations", "closed_loop"])
def test_sweep_cli_bad_data_is_one_line(
    module: str, files: dict[str, Path], capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    import importlib

    monkeypatch.delenv("LFP_DEBUG", raising=False)
    sweep_main = importlib.import_module(f"sweeps.{module}").main
    argv = ["--profile", "test", "--data", str(files["as_list"]), "--no-wandb", "--out", str(files["root"] / "sw")]
    assert sweep_main(argv) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and f"python -m sweeps.{module}: error:" in err, err
    assert "expected a JSON object" in err
