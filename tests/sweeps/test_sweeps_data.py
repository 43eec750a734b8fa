"""The sweeps' dataset: a finished folder is used as it is; an interrupted generation is not mistaken for one."""

from __future__ import annotations

from pathlib import Path

import pytest
from sweeps.data import ensure_dataset
from sweeps.profiles import get_profile

from lfp_lightning.data import DatasetWriter
from synthetic import tiny_rig, write_dataset


def test_a_finished_dataset_is_used_and_an_unfinished_one_is_not(tmp_path: Path) -> None:
    finished = tmp_path / "finished"
    write_dataset(finished, frames=1)
    assert ensure_dataset(finished, get_profile("test")) == finished
    unfinished = tmp_path / "unfinished"
    DatasetWriter(unfinished, rig=tiny_rig(), n_lanes=4, n_points=8)  # dataset.json written, no route indexed yet
    with pytest.raises(ValueError, match=r"no finished dataset\.json"):
        ensure_dataset(unfinished, get_profile("test"))  # the test profile cannot generate: it must not train on it
