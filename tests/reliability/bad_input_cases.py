"""The bad-input matrix: some 250 mistakes a user can make with every ``lfp`` command and sweep CLI, the fixtures
they need, and how an answer is classified (``tests/reliability/test_bad_inputs.py`` runs them).

The project's rule (docs/reliability.md): a mistake of the user's making is answered with ONE clear line on stderr
and exit status 2, or handled as documented — no traceback, no silent acceptance, no hang. An answer is:

* ``clear``: exit 2, no traceback, and after argparse's usage block and Lightning's info lines exactly one
  message line, the last one;
* ``traceback``: a ``Traceback`` on stderr;
* ``silent``: exit 0 for an input that should have been refused;
* ``documented``: exit 0 (or a clear exit 2) for an input whose handling is documented (the note says where);
* ``other``: any other exit status, or exit 2 with a message of several lines;
* ``hang``: still running at the timeout (killed with its process group).

The fixtures (tiny datasets from ``tests/synthetic.py``, corrupt copies, text and hostile checkpoints) are made in a
temporary folder and the cases run there, so nothing lands in the repository.
"""

from __future__ import annotations

import json
import re
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from paths import CONFIGS

TINY = str(CONFIGS / "tiny.yaml")

# commands whose cases build a Lightning trainer or drive a route (1-14 s each): the ``slow`` part of the matrix
SLOW_COMMANDS = frozenset({"fit", "validate", "test", "predict", "evaluate", "ablations"})


# outputs the cases write under the fixture folder, removed before each case so that every case starts the same
SCRATCH = ("g", "e", "qs", "qd", "sw", "b", "x.ckpt", "s.png", "s.jpg", "m.json", "b.json")


@dataclass(frozen=True)
class Case:
    command: str  # the command probed (table column)
    category: str
    name: str
    argv: tuple[str, ...]  # after the program; ``{key}`` is a fixture path
    expect: str = "refuse"  # refuse | accept (documented handling)
    note: str = ""
    module: str | None = None  # ``sweeps.xxx`` instead of ``lfp``

    @property
    def id(self) -> str:
        """The pytest id: command, category and input."""
        return f"{self.command}|{self.category}|{self.name}"

    @property
    def slow(self) -> bool:
        return self.command in SLOW_COMMANDS


def all_cases() -> list[Case]:
    """Every case, in the order of the table in docs/reliability.md."""
    cases: list[Case] = []

    def add(command: str, category: str, name: str, *argv: str, **kw: str) -> None:
        cases.append(Case(command, category, name, tuple(argv), **kw))

    # LightningCLI: quick runs on the 12-lane data (the tiny model's sizes), one batch each
    q = ("--trainer.logger=false", "--trainer.enable_checkpointing=false", "--trainer.enable_progress_bar=false")
    q += ("--trainer.max_epochs=1", "--trainer.limit_train_batches=1", "--trainer.limit_val_batches=1")
    fit = ("fit", "--config", TINY, *q)
    fit12 = (*fit, "--data.data_dir", "{data12}")
    lim = ("--trainer.logger=false", "--trainer.enable_progress_bar=false", "--trainer.limit_test_batches=1")

    # ---- paths ----
    add("fit", "paths", "missing dataset folder", *fit, "--data.data_dir", "{root}/nope")
    add("fit", "paths", "empty dataset path", *fit, "--data.data_dir", "")
    add("fit", "paths", "a file as dataset folder", *fit, "--data.data_dir", "{file}")
    add("fit", "paths", "missing --config file", "fit", "--config", "{root}/nope.yaml")
    add("fit", "paths", "text file as --config", "fit", "--config", "{text}")
    add("fit", "paths", "--ckpt_path missing", *fit12, "--ckpt_path", "{root}/missing.ckpt")
    add("fit", "paths", "--ckpt_path text file", *fit12, "--ckpt_path", "{text}")
    add("fit", "paths", "--ckpt_path untrusted class", *fit12, "--ckpt_path", "{hostile}")
    add("fit", "paths", "unwritable default_root_dir", *fit12, "--trainer.logger=true",
        "--trainer.default_root_dir", "/sys/lfp_probe")  # fmt: skip
    add("fit", "paths", "default_root_dir under a file", *fit12, "--trainer.logger=true",
        "--trainer.default_root_dir", "{file}/sub")  # fmt: skip
    for sub in ("validate", "test", "predict"):
        base = (sub, "--config", TINY, *lim[:2], "--data.data_dir", "{data12}")
        add(sub, "paths", "missing dataset folder", sub, "--config", TINY, "--data.data_dir", "{root}/nope")
        add(sub, "paths", "--ckpt_path missing", *base, "--ckpt_path", "{root}/missing.ckpt")
        add(sub, "paths", "--ckpt_path text file", *base, "--ckpt_path", "{text}")
        add(sub, "paths", "--ckpt_path untrusted class", *base, "--ckpt_path", "{hostile}")
        add(sub, "paths", "--ckpt_path empty file", *base, "--ckpt_path", "{empty}")
    add("generate", "paths", "empty --out", "generate", "--out", "", "--routes", "1")
    add("generate", "paths", "--out is a file", "generate", "--out", "{file}", "--routes", "1")
    add("generate", "paths", "--out under a file", "generate", "--out", "{file}/ds", "--routes", "1")
    add("generate", "paths", "unwritable --out", "generate", "--out", "/sys/lfp_probe", "--routes", "1")
    add("generate", "paths", "--towns missing .net.xml", "generate", "--out", "{root}/g", "--towns",
        "{root}/nope.net.xml", "--test-towns", "nope")  # fmt: skip
    add("generate", "paths", "--towns text file as .net.xml", "generate", "--out", "{root}/g", "--towns",
        "{textnet}", "--test-towns", "textnet", "--routes", "1", "--frames-per-route", "1")  # fmt: skip
    show = ("show", "{data12}", "--frame", "route_0000/0")
    add("show", "paths", "missing dataset", "show", "{root}/nope", "--frame", "route_0000/0", "--out", "{root}/s.png")
    add("show", "paths", "empty dataset path", "show", "", "--frame", "route_0000/0", "--out", "{root}/s.png")
    add("show", "paths", "a file as dataset", "show", "{file}", "--frame", "route_0000/0", "--out", "{root}/s.png")
    add("show", "paths", "--out not .png", *show, "--out", "{root}/s.jpg")
    add("show", "paths", "unwritable --out", *show, "--out", "/sys/lfp_probe.png")
    add("show", "paths", "--out under a file", *show, "--out", "{file}/s.png")
    add("show", "paths", "--out is a folder", *show, "--out", "{folder_png}")
    add("show", "paths", "route '../..' in --frame", "show", "{data12}", "--frame", "../../0", "--out", "{root}/s.png")
    add("show", "paths", "absolute route in --frame", "show", "{data12}", "--frame", "/etc/0", "--out", "{root}/s.png")
    add("show", "paths", "unknown route", "show", "{data12}", "--frame", "route_9999/0", "--out", "{root}/s.png")
    add("show", "numbers", "frame index out of range", "show", "{data12}", "--frame", "route_0000/99", "--out",
        "{root}/s.png")  # fmt: skip
    add("show", "numbers", "frame index -1", "show", "{data12}", "--frame", "route_0000/-1", "--out", "{root}/s.png")
    add("show", "paths", "--frame without index", "show", "{data12}", "--frame", "route_0000", "--out", "{root}/s.png")
    add("quickstart", "paths", "--data is a file", "quickstart", "--data", "{file}", "--out", "{root}/qs")
    add("quickstart", "paths", "--checkpoint text file", "quickstart", "--data", "{root}/qd", "--out", "{root}/qs",
        "--checkpoint", "{text}", "--routes", "0")  # fmt: skip
    add("bench", "paths", "--dataset missing", "bench", "--only", "features", "--quick", "--dataset", "{root}/nope")
    add("bench", "paths", "--dataset a file", "bench", "--only", "features", "--quick", "--dataset", "{file}")
    add("bench", "paths", "--out is a file", "bench", "--only", "features", "--quick", "--scan", "ring", "--out",
        "{file}", "--dataset", "{data12}")  # fmt: skip
    ev = ("evaluate", "--suite", "short", "--routes", "1", "--max-steps", "5")
    add("evaluate", "paths", "--ckpt missing", *ev, "--ckpt", "{root}/missing.ckpt", "--out", "{root}/e")
    add("evaluate", "paths", "--ckpt text file", *ev, "--ckpt", "{text}", "--out", "{root}/e")
    add("evaluate", "paths", "--ckpt untrusted class", *ev, "--ckpt", "{hostile}", "--out", "{root}/e")
    add("evaluate", "paths", "--ckpt empty file", *ev, "--ckpt", "{empty}", "--out", "{root}/e")
    add("evaluate", "paths", "--ckpt empty NAME=", *ev, "--ckpt", "=", "--out", "{root}/e")
    add("evaluate", "paths", "--out is a file", *ev, "--agent", "brake", "--out", "{file}")
    add("evaluate", "paths", "--out under a file", *ev, "--agent", "brake", "--out", "{file}/e")
    add("evaluate", "paths", "empty --out", *ev, "--agent", "brake", "--out", "")
    add("evaluate", "paths", "--rig missing", *ev, "--agent", "brake", "--rig", "{root}/nope", "--out", "{root}/e")
    add("evaluate", "paths", "--rig text file", *ev, "--agent", "brake", "--rig", "{text}", "--out", "{root}/e")
    add("evaluate", "paths", "--suite xml: missing file", "evaluate", "--suite", "xml:{root}/nope.xml", "--net",
        "{root}/nope.net.xml", "--agent", "brake", "--out", "{root}/e")  # fmt: skip
    add("evaluate", "paths", "--suite xml: without --net", "evaluate", "--suite", "xml:{root}/r.xml", "--agent",
        "brake", "--out", "{root}/e")  # fmt: skip
    add("evaluate", "paths", "--suite xml: text file", "evaluate", "--suite", "xml:{text}", "--net", "{textnet}",
        "--agent", "brake", "--out", "{root}/e")  # fmt: skip
    add("evaluate", "paths", "--record under a file", *ev, "--agent", "brake", "--record", "{file}/v", "--out",
        "{root}/e")  # fmt: skip
    bl = ("baseline", "--test", "{data12}")
    add("baseline", "paths", "missing --train", "baseline", "--train", "{root}/nope", "--test", "{data12}")
    add("baseline", "paths", "missing --test", "baseline", "--train", "{data12}", "--test", "{root}/nope")
    add("baseline", "paths", "--prior text file", *bl, "--prior", "{text}")
    add("baseline", "paths", "--prior missing", *bl, "--prior", "{root}/nope.npz")
    add("baseline", "paths", "--out under a file", *bl, "--train", "{data12}", "--out", "{file}/m.json")
    add("baseline", "paths", "--save unwritable", *bl, "--train", "{data12}", "--save", "/sys/lfp_probe.npz")
    add("baseline", "paths", "empty --train", "baseline", "--train", "", "--test", "{data12}")
    add("export", "paths", "missing source", "export", "{root}/missing.ckpt", "{root}/x.ckpt")
    add("export", "paths", "text file as source", "export", "{text}", "{root}/x.ckpt")
    add("export", "paths", "empty file as source", "export", "{empty}", "{root}/x.ckpt")
    add("export", "paths", "checkpoint holding a list", "export", "{listckpt}", "{root}/x.ckpt")
    add("export", "paths", "checkpoint naming an untrusted class", "export", "{hostile}", "{root}/x.ckpt")
    add("export", "paths", "target under a file", "export", "{goodckpt}", "{file}/x.ckpt")
    add("export", "paths", "target unwritable", "export", "{goodckpt}", "/sys/lfp_probe.ckpt")
    add("export", "paths", "target is a folder", "export", "{goodckpt}", "{root}")
    add("export", "paths", "empty target", "export", "{goodckpt}", "")
    add("export", "paths", "--rig missing", "export", "{goodckpt}", "{root}/x.ckpt", "--rig", "{root}/nope")
    add("export", "paths", "--rig a file", "export", "{goodckpt}", "{root}/x.ckpt", "--rig", "{file}")
    sw = ("--no-wandb", "--out", "{root}/sw")
    add("loss_sweep", "paths", "--data missing (test profile)", "--profile", "test", "--data", "{root}/nope", *sw,
        module="sweeps.loss_sweep")  # fmt: skip
    add("loss_sweep", "paths", "--data a file", "--profile", "test", "--data", "{file}", *sw,
        module="sweeps.loss_sweep")  # fmt: skip
    add("loss_sweep", "paths", "--storage text file", "--storage", "{text}", "--profile", "test", "--data",
        "{data12}", *sw, module="sweeps.loss_sweep")  # fmt: skip
    add("ablations", "paths", "--data missing (test profile)", "--profile", "test", "--data", "{root}/nope", *sw,
        module="sweeps.ablations")  # fmt: skip
    add("ablations", "paths", "--out under a file", "--profile", "test", "--data", "{data12}", "--no-wandb",
        "--out", "{file}/sw", module="sweeps.ablations")  # fmt: skip
    add("closed_loop", "paths", "--data missing (test profile)", "--profile", "test", "--data", "{root}/nope", *sw,
        module="sweeps.closed_loop")  # fmt: skip

    # ---- numbers <= 0, huge, non-finite ----
    for key, value in (
        ("data.batch_size", "0"), ("data.num_workers", "-1"), ("model.lr", "-1"), ("model.lr", "inf"),
        ("model.lr", "nan"), ("model.lr", "1e30"), ("model.weight_decay", "nan"), ("model.betas", "[1.5,0.9]"),
        ("trainer.max_epochs", "-5"), ("trainer.gradient_clip_val", "-1"), ("data.val_fraction", "1.5"),
        ("trainer.devices", "0"),
    ):  # fmt: skip
        note = ""
        expect = "refuse"
        if key == "model.lr" and value == "1e30":
            note = "a finite lr > 0 is accepted (docs/reliability.md: finite lr > 0); a diverging run stops at once"
            expect = "accept"
        if key == "seed_everything":
            note = "Lightning accepts any seed in the uint32 range after wrapping"
            expect = "accept"
        add("fit", "numbers", f"{key}={value}", *fit12, f"--{key}={value}", expect=expect, note=note)
    g = ("generate", "--out", "{root}/g", "--no-progress")
    for option, value in (
        ("--routes", "0"), ("--routes", "1000000000"), ("--frames-per-route", "1000000000"), ("--workers", "0"),
        ("--width", "8"), ("--width", "1000000"), ("--n-lanes", "0"), ("--n-points", "7"),
        ("--station-spacing", "0"), ("--station-spacing", "nan"), ("--perturb", "2"), ("--perturb", "nan"),
        ("--perturb-lateral", "-1"), ("--perturb-yaw", "inf"), ("--routes", "abc"),
    ):  # fmt: skip
        expect, note = "refuse", ""
        if option == "--width" and value == "1000000":
            note = "must be refused up front (would allocate terabytes per camera)"
        add("generate", "numbers", f"{option} {value}", *g, option, value, expect=expect, note=note)
    for option, value in (("--max-steps", "0"), ("--max-steps", "-1"), ("--traffic", "-5"), ("--traffic", "nan"),
                          ("--traffic", "1e9"), ("--routes", "0"), ("--workers", "0"),
                          ("--occupancy-threshold", "1.5"), ("--occupancy-threshold", "nan")):  # fmt: skip
        add("evaluate", "numbers", f"{option} {value}", "evaluate", "--suite", "short", "--agent", "brake", option,
            value, "--out", "{root}/e")  # fmt: skip
    qs = ("quickstart", "--data", "{root}/qd", "--out", "{root}/qs")
    for option, value in (("--lr", "inf"), ("--lr", "nan"), ("--lr", "0"), ("--routes", "0"),
                          ("--frames-per-route", "1000000000"), ("--epochs", "0"), ("--batch-size", "0"),
                          ("--height", "-5"), ("--width", "8"), ("--n-lanes", "0"),
                          ("--drive-routes", "-1")):  # fmt: skip
        add("quickstart", "numbers", f"{option} {value}", *qs, option, value)
    bench_numbers = (("--repeats", "0"), ("--warmup", "-1"), ("--threads", "0"), ("--feature-scans", "0"))
    for option, value in bench_numbers:
        add("bench", "numbers", f"{option} {value}", "bench", "--quick", "--out", "{root}/b", option, value)
    add("loss_sweep", "numbers", "--trials -1", "--trials", "-1", *sw, module="sweeps.loss_sweep")
    add("loss_sweep", "numbers", "--trials 0", "--trials", "0", *sw, module="sweeps.loss_sweep")
    add("loss_sweep", "numbers", "--workers 0", "--workers", "0", *sw, module="sweeps.loss_sweep")
    add("loss_sweep", "numbers", "--seeds 0", "--seeds", "0", "--data", "{data12}", "--profile", "test", *sw,
        module="sweeps.loss_sweep")  # fmt: skip
    add("loss_sweep", "numbers", "--spread 1", "--spread", "1", "--data", "{data12}", "--profile", "test", *sw,
        module="sweeps.loss_sweep")  # fmt: skip
    add("loss_sweep", "numbers", "--spread nan", "--spread", "nan", "--data", "{data12}", "--profile", "test", *sw,
        module="sweeps.loss_sweep")  # fmt: skip
    add("ablations", "numbers", "--seeds 0", "--seeds", "0", *sw, module="sweeps.ablations")
    add("ablations", "numbers", "--seeds -3", "--seeds", "-3", *sw, module="sweeps.ablations")
    cl = ("--profile", "test", "--data", "{data12}", *sw)
    for option, value in (("--workers", "0"), ("--routes", "0"), ("--max-steps", "0"), ("--traffic", "-5"),
                          ("--traffic", "nan")):  # fmt: skip
        add("closed_loop", "numbers", f"{option} {value}", *cl, option, value, module="sweeps.closed_loop")

    # ---- unknown names ----
    add("fit", "names", "unknown backbone", *fit12,
        "--model.net.init_args.image_branch.init_args.backbone=resnet999")  # fmt: skip
    add("fit", "names", "unknown net class_path", *fit12, "--model.net.class_path=lfp_lightning.model.Nope")
    add("fit", "names", "untrusted net class_path", *fit12, "--model.net.class_path=os.system")
    add("fit", "names", "unknown config key", *fit12, "--model.bogus=1")
    add("fit", "names", "unknown key in a config file", "fit", "--config", TINY, "--config", "{badkey_yaml}")
    add("fit", "names", "unknown data key", *fit12, "--data.init_args.nope=1")
    add("fit", "names", "wrong type batch_size", *fit12, "--data.init_args.batch_size=abc")
    add("fit", "names", "unknown accelerator", *fit12, "--trainer.accelerator=tpu9")
    add("fit", "names", "unknown split name", *fit12, "--data.init_args.splits={{nope: [t]}}")
    add("fit", "names", "split naming an unknown town", *fit12, "--data.init_args.splits={{val: [nowhere]}}")
    add("fit", "names", "predict_split unknown", *fit12, "--data.init_args.predict_split=dev")
    add("fit", "names", "unknown subcommand", "train", "--config", TINY)
    add("generate", "names", "unknown town", *g, "--towns", "nowhere", "--test-towns", "nowhere")
    add("generate", "names", "unknown test town", *g, "--test-towns", "nowhere")
    add("generate", "names", "test town not generated", *g, "--towns", "town_grid", "--test-towns", "town_eval")
    add("generate", "names", "unknown weather", *g, "--weathers", "Sunny")
    add("evaluate", "names", "unknown suite", "evaluate", "--suite", "medium", "--agent", "brake", "--out", "{root}/e")
    add("evaluate", "names", "unknown agent", "evaluate", "--suite", "short", "--agent", "robot", "--out", "{root}/e")
    add("evaluate", "names", "unknown weather", *ev, "--agent", "brake", "--weather", "Sunny", "--out", "{root}/e")
    add("evaluate", "names", "unknown device", *ev, "--untrained", "D", "--device", "tpu", "--out", "{root}/e")
    add("evaluate", "names", "unknown variant", *ev, "--untrained", "Z", "--out", "{root}/e")
    add("evaluate", "names", "no agent", *ev, "--out", "{root}/e")
    add("quickstart", "names", "unknown variant", *qs, "--variant", "Z")
    add("bench", "names", "unknown config", "bench", "--configs", "huge")
    add("bench", "names", "unknown variant", "bench", "--variants", "Z")
    add("bench", "names", "unknown benchmark", "bench", "--only", "speed")
    add("bench", "names", "unknown device", "bench", "--device", "tpu")
    add("bench", "names", "cuda without a GPU", "bench", "--device", "cuda", note="refused when torch sees no GPU")
    add("bench", "names", "unknown town", "bench", "--only", "features", "--quick", "--town", "nowhere", "--out",
        "{root}/b")  # fmt: skip
    add("baseline", "names", "unknown --train-split", *bl, "--train", "{data12}", "--train-split", "dev")
    add("baseline", "names", "unknown --test-split", *bl, "--train", "{data12}", "--test-split", "dev")
    add("loss_sweep", "names", "unknown profile", "--profile", "huge", *sw, module="sweeps.loss_sweep")
    add("loss_sweep", "names", "unknown search", "--search", "arch", *sw, module="sweeps.loss_sweep")
    add("loss_sweep", "names", "unknown variant", "--variant", "Z", *sw, module="sweeps.loss_sweep")
    add("loss_sweep", "names", "unknown storage URL", "--storage", "nosuchdb://x", "--profile", "test", "--data",
        "{data12}", *sw, module="sweeps.loss_sweep")  # fmt: skip
    add("ablations", "names", "unknown variant", "--variants", "Z", *sw, module="sweeps.ablations")
    add("closed_loop", "names", "unknown suite", *cl, "--suite", "medium", module="sweeps.closed_loop")
    add("closed_loop", "names", "unknown reference agent", *cl, "--references", "robot", module="sweeps.closed_loop")
    add("lfp", "names", "unknown command", "frobnicate")
    add("lfp", "names", "no command", expect="accept", note="prints the usage, exit 2 (lfp_lightning/cli/__init__.py)")

    # ---- incompatible sizes ----
    add("fit", "sizes", "64x32 4-lane data with tiny.yaml (12 lanes, 20 points)", *fit, "--data.data_dir", "{data}")
    add("fit", "sizes", "64x32 images with tiny.yaml (lanes match)", *fit, "--data.data_dir", "{data12s}")
    add("fit", "sizes", "n_points 20 data, model 10 points", *fit12,
        "--model.net.init_args.image_branch.init_args.points_per_lane=10",
        "--model.net.init_args.heads.init_args.points_per_lane=10")  # fmt: skip
    add("fit", "sizes", "branch and heads disagree on num_lanes", *fit12,
        "--model.net.init_args.heads.init_args.num_lanes=6")  # fmt: skip
    add("fit", "sizes", "embed_dim not divisible by heads", *fit12,
        "--model.net.init_args.image_branch.init_args.num_heads=5")  # fmt: skip
    add("fit", "sizes", "odd points_per_lane", *fit12,
        "--model.net.init_args.image_branch.init_args.points_per_lane=7",
        "--model.net.init_args.heads.init_args.points_per_lane=7")  # fmt: skip
    add("test", "sizes", "4-lane data with tiny.yaml", "test", "--config", TINY, *lim, "--data.data_dir", "{data}")
    add("baseline", "sizes", "prior of 4 lanes scored on 12-lane data", *bl, "--prior", "{prior4}")
    add("evaluate", "sizes", "--rig with a different camera count", *ev, "--untrained", "D", "--rig", "{rig2}",
        "--out", "{root}/e")  # fmt: skip

    # ---- corrupt data ----
    corrupt = {
        "c_list": "dataset.json holding a list",
        "c_notjson": "dataset.json not JSON",
        "c_version": "dataset.json version 99",
        "c_nlanes": "n_lanes -1",
        "c_norig": "dataset.json without 'rig'",
        "c_dotdot": "route name '../../..'",
        "c_abs": "route name absolute",
        "c_nframes": "num_frames -1",
        "c_nometa": "meta.json missing",
        "c_rigmeta": "meta.json rig differs",
        "c_npz": "truncated labels .npz",
        "c_jpeg": "JPEG with a broken header (bit flip)",
        "c_bomb": "15000x15000 JPEG header",
        "c_noimg": "missing camera image",
        "c_points": "label points of 1e30",
        "c_lidar": "LiDAR of 1e30",
        "c_lidarnan": "LiDAR NaN",
        "c_lidarshape": "LiDAR [N, 3]",
        "c_splits": "splits naming an unknown route",
    }
    for key in (
        "c_list",
        "c_notjson",
        "c_version",
        "c_nlanes",
        "c_norig",
        "c_dotdot",
        "c_abs",
        "c_nframes",
        "c_rigmeta",
        "c_npz",
        "c_jpeg",
        "c_bomb",
        "c_points",
        "c_lidar",
        "c_lidarshape",
        "c_splits",
    ):
        add("fit", "corrupt", corrupt[key], *fit, "--data.data_dir", f"{{{key}}}")
    for key in ("c_nframes", "c_points"):
        add("test", "corrupt", corrupt[key], "test", "--config", TINY, *lim, "--data.data_dir", f"{{{key}}}")
    for key in ("c_list", "c_abs", "c_nframes", "c_npz", "c_points", "c_lidar"):
        add("baseline", "corrupt", corrupt[key], "baseline", "--train", f"{{{key}}}", "--test", f"{{{key}}}")
    for key in ("c_list", "c_dotdot", "c_nometa", "c_jpeg", "c_bomb", "c_noimg", "c_points", "c_lidar"):
        add("show", "corrupt", corrupt[key], "show", f"{{{key}}}", "--frame", "route_0000/0", "--out", "{root}/s.png")
    for key in ("c_list", "c_lidar"):
        add("bench", "corrupt", corrupt[key], "bench", "--only", "features", "--quick", "--dataset", f"{{{key}}}",
            "--out", "{root}/b")  # fmt: skip
    add("export", "corrupt", "--rig dataset.json a list", "export", "{goodckpt}", "{root}/x.ckpt", "--rig", "{c_list}")
    add("evaluate", "corrupt", "--rig dataset.json a list", *ev, "--agent", "brake", "--rig", "{c_list}", "--out",
        "{root}/e")  # fmt: skip
    add("evaluate", "corrupt", "--resume over a corrupt results file", *ev, "--agent", "brake", "--resume", "--out",
        "{badresults}")  # fmt: skip
    for mod in ("sweeps.loss_sweep", "sweeps.ablations", "sweeps.closed_loop"):
        add(mod.split(".")[1], "corrupt", "--data dataset.json a list", "--profile", "test", "--data", "{c_list}", *sw,
            module=mod)  # fmt: skip

    # ---- empty splits ----
    add("fit", "empty splits", "dataset with 1 route (no val or test)", *fit, "--data.data_dir", "{one_route}")
    add("fit", "empty splits", "explicit empty val split", *fit, "--data.data_dir", "{noval}")
    add(
        "fit",
        "empty splits",
        "3-route random split",
        *fit,
        "--data.data_dir",
        "{three_routes}",
        expect="accept",
        note="a random split keeps one route for val and test while train keeps one (docs/reliability.md)",
    )
    add("test", "empty splits", "dataset with 1 route (no test)", "test", "--config", TINY, *lim,
        "--data.data_dir", "{one_route}")  # fmt: skip
    add("fit", "empty splits", "dataset indexing no route", *fit, "--data.data_dir", "{c_empty}")
    add("baseline", "empty splits", "dataset with 1 route (empty test)", "baseline", "--train", "{one_route}",
        "--test", "{one_route}")  # fmt: skip
    add("baseline", "empty splits", "dataset indexing no route", "baseline", "--train", "{c_empty}", "--test",
        "{c_empty}")  # fmt: skip
    add("show", "empty splits", "dataset indexing no route", "show", "{c_empty}", "--frame", "route_0000/0", "--out",
        "{root}/s.png", expect="accept", note="lfp show also draws a finished route folder that dataset.json does "
        "not index (yet): simtown/show.py")  # fmt: skip
    add("bench", "empty splits", "--dataset indexing no route", "bench", "--only", "features", "--quick",
        "--dataset", "{c_empty}", "--out", "{root}/b")  # fmt: skip
    add("ablations", "empty splits", "--data indexing no route (test profile)", "--profile", "test", "--data",
        "{c_empty}", *sw, module="sweeps.ablations")  # fmt: skip
    return cases


# ------------------------------------------------------------------ fixtures


def _rewrite_json(path: Path, change) -> None:  # type: ignore[no-untyped-def]
    data = json.loads(path.read_text())
    path.write_text(json.dumps(change(data)))


def _each_route(root: Path) -> list[Path]:
    return sorted(p for p in root.iterdir() if p.is_dir() and (p / "meta.json").is_file())


def _patch_jpeg_size(path: Path, width: int, height: int) -> None:
    """Rewrite the SOF marker of a JPEG so that its header claims ``width`` x ``height``."""
    data = bytearray(path.read_bytes())
    i = 2
    while i < len(data):
        marker, length = data[i + 1], int.from_bytes(data[i + 2 : i + 4], "big")
        if marker in (0xC0, 0xC1, 0xC2):
            data[i + 5 : i + 7] = height.to_bytes(2, "big")
            data[i + 7 : i + 9] = width.to_bytes(2, "big")
            break
        i += 2 + length
    path.write_bytes(bytes(data))


def build_fixtures(root: Path) -> dict[str, str]:
    import torch

    from lfp_lightning.data import read_dataset_info
    from lfp_lightning.data.rig import SensorRig
    from lfp_lightning.training.baseline import ConstantPrior
    from synthetic import tiny_rig, write_dataset

    f: dict[str, Path] = {"root": root}
    write_dataset(root / "data", towns=("t",), routes_per_town=4, frames=1)  # 64x32, 4 lanes, 8 points (png)
    f["data"] = root / "data"
    data12 = root / "data12"  # what configs/tiny.yaml trains on: 12 lanes of 20 points, 256x64 images (JPEG)
    fits = {"n_lanes": 12, "n_points": 20, "rig": tiny_rig(256, 64), "frames": 1}
    write_dataset(data12, towns=("t",), routes_per_town=4, image_format="jpg", **fits)
    f["data12"] = data12
    write_dataset(root / "data12s", towns=("t",), routes_per_town=4, frames=1, n_lanes=12, n_points=20)  # 64x32
    f["data12s"] = root / "data12s"
    write_dataset(root / "one_route", towns=("t",), routes_per_town=1, **fits)
    f["one_route"] = root / "one_route"
    write_dataset(root / "three_routes", towns=("t",), routes_per_town=3, **fits)
    f["three_routes"] = root / "three_routes"
    no_val = {"train": ["a"], "val": [], "test": ["b"]}
    write_dataset(root / "noval", towns=("a", "b"), routes_per_town=1, splits=no_val, **fits)
    f["noval"] = root / "noval"

    def copy(name: str) -> Path:
        target = root / name
        shutil.copytree(data12, target)
        f[name] = target
        return target

    (copy("c_list") / "dataset.json").write_text("[]\n")
    (copy("c_notjson") / "dataset.json").write_text("{\n")
    _rewrite_json(copy("c_version") / "dataset.json", lambda d: {**d, "version": 99})
    _rewrite_json(copy("c_nlanes") / "dataset.json", lambda d: {**d, "n_lanes": -1})
    _rewrite_json(copy("c_norig") / "dataset.json", lambda d: {k: v for k, v in d.items() if k != "rig"})

    def rename_first(name: str):  # type: ignore[no-untyped-def]
        def change(d: dict) -> dict:  # type: ignore[type-arg]
            d["routes"][0]["name"] = name
            return d

        return change

    _rewrite_json(copy("c_dotdot") / "dataset.json", rename_first("../../.."))
    _rewrite_json(copy("c_abs") / "dataset.json", rename_first("/etc"))
    _rewrite_json(copy("c_empty") / "dataset.json", lambda d: {**d, "routes": [], "splits": {}})
    _rewrite_json(copy("c_splits") / "dataset.json", lambda d: {**d, "splits": {"val": ["route_9999"]}})
    for route in _each_route(copy("c_nframes")):
        _rewrite_json(route / "meta.json", lambda d: {**d, "num_frames": -1})
    for route in _each_route(copy("c_nometa")):
        (route / "meta.json").unlink()
    for route in _each_route(copy("c_rigmeta")):
        _rewrite_json(route / "meta.json", lambda d: {**d, "rig": {"cameras": []}})
    for route in _each_route(copy("c_npz")):
        path = route / "labels" / "0000.npz"
        path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    for route in _each_route(copy("c_jpeg")):
        path = route / "rgb_front" / "0000.jpg"
        data = bytearray(path.read_bytes())
        data[1] ^= 0xFF  # SOI marker
        path.write_bytes(bytes(data))
    for route in _each_route(copy("c_bomb")):
        _patch_jpeg_size(route / "rgb_front" / "0000.jpg", 15000, 15000)
    for route in _each_route(copy("c_noimg")):
        (route / "rgb_front" / "0000.jpg").unlink()
    for route in _each_route(copy("c_points")):
        path = route / "labels" / "0000.npz"
        with np.load(path) as archive:
            labels = {k: archive[k] for k in archive.files}
        labels["points"] = np.full_like(labels["points"], 1e30)
        np.savez(path, **labels)
    for key, change in (
        ("c_lidar", lambda s: np.concatenate([s[:, :3] * 0 + 1e30, s[:, 3:]], 1)),
        ("c_lidarnan", lambda s: np.where(np.arange(4) == 0, np.nan, s)),
        ("c_lidarshape", lambda s: s[:, :3]),
    ):
        for route in _each_route(copy(key)):
            path = route / "lidar" / "0000.npy"
            np.save(path, change(np.load(path)).astype(np.float32))
    # files
    (root / "text.ckpt").write_text("not a checkpoint\n")
    f["text"] = root / "text.ckpt"
    (root / "empty.ckpt").write_bytes(b"")
    f["empty"] = root / "empty.ckpt"
    (root / "a_file").write_text("a file, not a folder\n")
    f["file"] = root / "a_file"
    (root / "text.net.xml").write_text("not xml\n")
    f["textnet"] = root / "text.net.xml"
    (root / "folder.png").mkdir()
    f["folder_png"] = root / "folder.png"
    hostile = {"hyper_parameters": {"net": {"class_path": "this.LFPNet", "init_args": {}}}, "state_dict": {}}
    torch.save(hostile, root / "hostile.ckpt")
    f["hostile"] = root / "hostile.ckpt"
    torch.save([1, 2, 3], root / "list.ckpt")
    f["listckpt"] = root / "list.ckpt"
    torch.save({"hyper_parameters": {"lr": 1e-3}, "state_dict": {}}, root / "good.ckpt")  # shape of a checkpoint
    f["goodckpt"] = root / "good.ckpt"
    (root / "badkey.yaml").write_text("model:\n  not_a_parameter: 3\n")
    f["badkey_yaml"] = root / "badkey.yaml"
    info = read_dataset_info(f["data"])
    prior = ConstantPrior.fit(f["data"], [r["name"] for r in info.routes])
    prior.save(root / "prior4.npz")
    f["prior4"] = root / "prior4.npz"
    rig = SensorRig.default(width=64, height=32).to_json()
    rig["cameras"] = rig["cameras"][:2]
    (root / "rig2.json").write_text(json.dumps(rig))
    f["rig2"] = root / "rig2.json"
    results = root / "badresults"
    results.mkdir()
    for name in ("brake.json", "setup.json", "summary.json"):
        (results / name).write_text("{ truncated")
    f["badresults"] = results
    return {k: str(v) for k, v in f.items()}


# ------------------------------------------------------------------ running and classifying

_NOISE = re.compile(
    r"^(Seed set to|GPU available|TPU available|HPU available|IPU available|💡 Tip|tip: For details|"
    r"\s*warnings\.warn|You are using a CUDA device|Trainer already configured|LOCAL_RANK|`Trainer\.fit` stopped|"
    r"Loading `train_dataloader`|`Trainer\(|\s*rank_zero_warn|Restoring states|Restored all states)"
)
_SUMMARY = re.compile(r"^(\s*\| Name|-{10,}|\d+\s+\| \w+|[\d.]+\s*[KMGT]?\s+(Trainable|Non-trainable|Total|Modules))")
_WARNING = re.compile(r"^\S+\.py:\d+: ")  # a Python or Lightning warning: file:line: message


def message_lines(stderr: str) -> list[str]:
    """The lines of ``stderr`` that carry a message: without argparse's usage block, Lightning's info lines and
    Python warnings (a warning line plus its indented source line)."""
    out: list[str] = []
    in_usage = skip_next = False
    for line in stderr.splitlines():
        if not line.strip():
            in_usage = False
            continue
        if skip_next:
            skip_next = False
            if line.startswith(" "):
                continue
        if line.startswith("usage:"):
            in_usage = True
            continue
        if in_usage and line.startswith(" "):
            continue
        in_usage = False
        if _NOISE.match(line) or _SUMMARY.match(line):  # Lightning's run output (info lines, model summary)
            continue
        if _WARNING.match(line):
            skip_next = True
            continue
        out.append(line)
    return out


def classify(case: Case, rc: int | None, stderr: str) -> tuple[str, str]:
    """(class, detail)."""
    if rc is None:
        return "hang", "killed at the timeout"
    lines = message_lines(stderr)
    last = lines[-1] if lines else ""
    if "Traceback (most recent call last)" in stderr:
        exc = [ln for ln in stderr.splitlines() if re.match(r"^[\w.]+(Error|Exception|Interrupt)\b", ln)]
        return "traceback", (exc[-1] if exc else last)[:300]
    if case.expect == "accept" and rc in (0, 2):
        return "documented", f"exit {rc}" + (f": {last[:280]}" if rc else "")
    if rc == 0:
        return "silent", "exit 0"
    if rc == 2:
        if len(lines) == 1:
            return "clear", last[:300]
        return "other", f"exit 2, {len(lines)} message lines: " + " | ".join(lines[:3])[:300]
    return "other", f"exit {rc}: {last[:280]}"
