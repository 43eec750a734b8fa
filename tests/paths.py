"""Folders the tests read: the repository, its configs, this test folder (for subprocesses' PYTHONPATH) and CARLA's
public benchmark files beside the checkout (read in place, never copied; tests skip naming them when absent)."""

from __future__ import annotations

from pathlib import Path

TESTS_DIR = Path(__file__).resolve().parent
ROOT = TESTS_DIR.parent
CONFIGS = ROOT / "configs"
CARLA_DIR = ROOT.parent / "shared" / "carla"
