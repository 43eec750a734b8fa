"""Packaging: the core install is a Lightning plugin without the SimTown world, classifiers are trove's, and
``lfp fit`` runs without a warning from LightningCLI.

"Without SimTown" is a subprocess in which SUMO, Panda3D, trimesh, embree and PyAV cannot be imported: a
``sitecustomize`` on ``PYTHONPATH`` puts a finder first on ``sys.meta_path`` that refuses them
(``test_the_blocker_blocks`` checks that it does, so the other tests can fail).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

import pytest
import yaml

from lfp_lightning import cli
from lfp_lightning.core import extras
from lfp_lightning.data import SensorRig
from lfp_lightning.model.recording import component_config
from lfp_lightning.variants import build
from model_helpers import MICRO
from paths import ROOT, TESTS_DIR
from synthetic import THREE_TOWN_SPLITS, tiny_rig, write_dataset

# what the simtown extra installs (and trimesh, the sensor tests' reference), by top-level module
BLOCKED = ("sumo", "sumolib", "libsumo", "traci", "panda3d", "direct", "trimesh", "embreex", "av")
SIMTOWN_DISTRIBUTIONS = {"eclipse-sumo", "sumolib", "libsumo", "panda3d", "trimesh", "embreex", "av"}
HINT = "pip install 'lfp-lightning[simtown]'"

SITECUSTOMIZE = f'''
import sys

BLOCKED = {BLOCKED!r}


class BlockSimTown:
    """Refuses the SimTown extra's modules, as if they were not installed."""

    def find_spec(self, name, path=None, target=None):
        if name.partition(".")[0] in BLOCKED:
            raise ModuleNotFoundError(f"No module named {{name!r}}", name=name)
        return None


sys.meta_path.insert(0, BlockSimTown())
'''


def _pyproject() -> dict[str, Any]:
    try:
        import tomllib
    except ImportError:  # Python 3.10
        tomllib = pytest.importorskip("tomli")
    with open(ROOT / "pyproject.toml", "rb") as f:
        return tomllib.load(f)


def _name(requirement: str) -> str:
    for stop in "<>=!~[ ;":
        requirement = requirement.split(stop)[0]
    return requirement.strip().lower()


@pytest.fixture(scope="module")
def without_simtown(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    """The environment of a subprocess that cannot import the simtown extra's modules."""
    site = tmp_path_factory.mktemp("no_simtown")
    (site / "sitecustomize.py").write_text(SITECUSTOMIZE)
    path = os.pathsep.join(p for p in (str(site), str(TESTS_DIR), os.environ.get("PYTHONPATH")) if p)
    return {**os.environ, "PYTHONPATH": path, "OMP_NUM_THREADS": "1", "LFP_DEBUG": ""}


def _python(code: str, env: dict[str, str], timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=timeout)


def test_the_blocker_blocks(without_simtown: dict[str, str]) -> None:
    code = textwrap.dedent(f"""
        import importlib
        failed = []
        for name in {BLOCKED!r}:
            try:
                importlib.import_module(name)
            except ModuleNotFoundError:
                failed.append(name)
        print(",".join(failed))
    """)
    done = _python(code, without_simtown)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip().split(",") == list(BLOCKED)


def test_core_dependencies_leave_simtown_to_its_extra() -> None:
    project = _pyproject()["project"]
    core = {_name(r) for r in project["dependencies"]}
    simtown = {_name(r) for r in project["optional-dependencies"]["simtown"]}
    assert not core & SIMTOWN_DISTRIBUTIONS, core & SIMTOWN_DISTRIBUTIONS
    assert SIMTOWN_DISTRIBUTIONS - {"trimesh"} <= simtown  # trimesh: only the tests use it (the dev extra)
    assert "trimesh" in {_name(r) for r in project["optional-dependencies"]["dev"]}


def test_classifiers_are_trove_classifiers() -> None:
    trove = pytest.importorskip("trove_classifiers", reason="the dev extra installs trove-classifiers")
    classifiers = _pyproject()["project"]["classifiers"]
    assert classifiers, "no classifiers"
    unknown = [c for c in classifiers if c not in trove.classifiers]
    deprecated = [c for c in classifiers if c in trove.deprecated_classifiers]
    assert not unknown and not deprecated, {"unknown": unknown, "deprecated": deprecated}


def test_the_plugin_imports_and_its_commands_start_without_simtown(without_simtown: dict[str, str]) -> None:
    code = textwrap.dedent("""
        import lfp_lightning
        from lfp_lightning import LFPDataModule, LFPLoss, LFPModule, LFPNet, build_variant, default_metrics
        import lfp_lightning.callbacks
        from lfp_lightning.callbacks import LanePlotCallback, LatencyCallback, LidarFeatureCountCallback
        from lfp_lightning.callbacks import WallClockCallback
        import lfp_lightning.agents, lfp_lightning.training.baseline, lfp_lightning.bench.cli, lfp_lightning.cli.export
        import lfp_lightning.cli.lightning_cli, lfp_lightning.planning, lfp_lightning.simtown
        from lfp_lightning.core.extras import MissingExtraError

        LFPModule(build_variant("D", "tiny"))
        default_metrics()
        try:
            import lfp_lightning.simtown.towns
        except MissingExtraError as err:
            print("towns:", err)

        from lfp_lightning.cli import main
        for command in ("fit", "baseline", "export", "bench"):  # the commands of a core install start
            try:
                status = main([command, "--help"])
            except SystemExit as exit:
                status = exit.code
            print("status:", command, status)
    """)
    done = _python(code, without_simtown)
    assert done.returncode == 0, done.stderr[-3000:]
    assert f"towns: needs the simtown extra (No module named 'sumolib'): {HINT}" in done.stdout
    statuses = [line.split()[1:] for line in done.stdout.splitlines() if line.startswith("status:")]
    assert statuses == [[c, "0"] for c in ("fit", "baseline", "export", "bench")], (statuses, done.stderr[-2000:])


@pytest.mark.parametrize("command", sorted(cli.SIMTOWN_COMMANDS))
def test_simtown_commands_name_the_extra(command: str, without_simtown: dict[str, str]) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "lfp_lightning.cli", command, "--help"],
        env=without_simtown,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 2, (done.stdout, done.stderr)
    lines = done.stderr.strip().splitlines()
    assert lines == [f"lfp {command}: error: needs the simtown extra (no module named 'sumolib'): {HINT}"], lines


def test_a_missing_optional_module_later_is_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    def needs_sumo(args: list[str]) -> int:
        raise ModuleNotFoundError("No module named 'libsumo'", name="libsumo")

    assert cli.run_command("bench", needs_sumo, []) == 2
    line = capsys.readouterr().err.strip()
    assert line == f"lfp bench: error: needs the simtown extra (No module named 'libsumo'): {HINT}"

    def broken(args: list[str]) -> int:
        raise ModuleNotFoundError("No module named 'lfp_lightning.nothing'", name="lfp_lightning.nothing")

    with pytest.raises(ModuleNotFoundError):  # not an extra's module: a bug, which keeps its traceback
        cli.run_command("bench", broken, [])


def test_require_names_the_missing_module() -> None:
    extras.require("simtown", ["json", ("no_such_module_a", "os")])
    with pytest.raises(extras.MissingExtraError, match=r"'no_such_module_a' or 'no_such_module_b'.*\[simtown\]"):
        extras.require("simtown", [("no_such_module_a", "no_such_module_b")])


FIT_AND_CAPTURE = """
import json, sys, warnings
from lfp_lightning.cli import main

args = json.loads(sys.argv[1])
found = {}
with warnings.catch_warnings(record=True) as console:
    warnings.simplefilter("always")
    sys.argv = ["lfp", *args]  # as the console script: LightningCLI reads sys.argv
    found["console"] = main(None)
with warnings.catch_warnings(record=True) as in_process:
    warnings.simplefilter("always")
    sys.argv = ["host.py", "--host-option"]  # called from a program with arguments of its own (pytest, a notebook)
    found["in_process"] = main([*args, "--trainer.default_root_dir=runs_in_process"])  # a folder of its own
for name, caught in (("console", console), ("in_process", in_process)):
    found[name + "_warnings"] = [
        [w.category.__module__ + "." + w.category.__qualname__, issubclass(w.category, UserWarning),
         w.filename, w.lineno, str(w.message)[:300]]
        for w in caught
    ]
print("RESULT " + json.dumps(found))
"""


def test_lfp_fit_without_simtown_warns_nothing(tmp_path: Path, without_simtown: dict[str, str]) -> None:
    """``lfp fit`` (console script and in process) on a core install: status 0 and no UserWarning.

    Lightning's ``PossibleUserWarning`` hints about the user's data (few dataloader workers on a machine with
    more cores) are not counted; every other UserWarning is, e.g. LightningCLI's "args and sys.argv" or the
    CSV fallback when tensorboard is missing.
    """
    rig = tiny_rig()
    rig = SensorRig(cameras=rig.cameras[: MICRO.num_views], lidar=rig.lidar)
    data = tmp_path / "data"
    write_dataset(data, rig=rig, n_lanes=MICRO.num_lanes, n_points=MICRO.points_per_lane, splits=THREE_TOWN_SPLITS)
    config = {
        "model": {"warmup_steps": 1, "net": component_config(build("D", MICRO))},
        "data": {"init_args": {"data_dir": str(data), "batch_size": 2}},
        "trainer": {
            "default_root_dir": str(tmp_path / "runs"),
            "max_steps": 1,
            "limit_val_batches": 1,
            "log_every_n_steps": 1,
            "enable_progress_bar": False,
            "enable_model_summary": False,
        },
    }
    (tmp_path / "micro.yaml").write_text(yaml.safe_dump(config))
    args = ["fit", "--config", str(ROOT / "configs" / "tiny.yaml"), "--config", str(tmp_path / "micro.yaml")]
    done = subprocess.run(
        [sys.executable, "-c", FIT_AND_CAPTURE, json.dumps(args)],
        env=without_simtown,
        capture_output=True,
        text=True,
        timeout=600,
        cwd=tmp_path,
    )
    result_lines = [line for line in done.stdout.splitlines() if line.startswith("RESULT ")]
    assert done.returncode == 0 and result_lines, done.stderr[-3000:]
    found = json.loads(result_lines[-1].removeprefix("RESULT "))
    assert found["console"] == 0 and found["in_process"] == 0, done.stderr[-3000:]
    for name in ("console_warnings", "in_process_warnings"):
        user = [w for w in found[name] if w[1] and not w[0].endswith("PossibleUserWarning")]
        assert not user, (name, user)
    assert list((tmp_path / "runs").rglob("events.out.tfevents.*")), "the default logger wrote no TensorBoard log"
