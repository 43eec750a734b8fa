"""Folders the tests read: the repository, its configs, this test folder (for subprocesses' PYTHONPATH) and CARLA's
public benchmark files beside the checkout (read in place, never copied; tests skip naming them when absent); and
``load_script`` for the scripts under ``scripts/``, which are files, not a package."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import ModuleType

TESTS_DIR = Path(__file__).resolve().parent
ROOT = TESTS_DIR.parent
CONFIGS = ROOT / "configs"
CARLA_DIR = ROOT.parent / "shared" / "carla"


def load_script(name: str) -> ModuleType:
    """``scripts/<name>.py`` (``name`` may hold a folder: ``lab/fusion_weights``) imported as a module (its ``main``
    not run)."""
    spec = importlib.util.spec_from_file_location(name.replace("/", "."), ROOT / "scripts" / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
