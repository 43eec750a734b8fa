"""Fixtures several test files share: the held-out SimTown town, its short route suite, a three-town dataset.

Each is built once per session and only read by the tests; a test that changes one builds its own.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from synthetic import THREE_TOWN_SPLITS, tiny_rig, write_dataset


@pytest.fixture(scope="session", autouse=True)
def _simtown_cache(tmp_path_factory: pytest.TempPathFactory) -> Any:
    """One SimTown cache (networks, meshes) for the session, not the user's: ``$LFP_CACHE_DIR`` points into the
    session's temp folder (child processes inherit it); tests that need their own set it again."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("LFP_CACHE_DIR", str(tmp_path_factory.mktemp("lfp_cache")))
        yield


@pytest.fixture(scope="session")
def eval_town() -> Any:
    """SimTown's held-out evaluation town (``simtown.towns.EVAL_TOWN``), its SUMO network built or reused."""
    from lfp_lightning.simtown.towns import EVAL_TOWN, load_town

    return load_town(EVAL_TOWN)


@pytest.fixture(scope="session")
def short_suite(eval_town: Any) -> tuple[Any, ...]:
    """The leaderboard-style short route suite on ``eval_town``."""
    from lfp_lightning.closed_loop.routes import generate_suite

    return tuple(generate_suite(eval_town, "short"))


@pytest.fixture(scope="session")
def three_town_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A format-v1 dataset of one 2-frame route per town (``THREE_TOWN_SPLITS``), 128 × 64 images, N_d = 4, N_p = 8:
    the data the sweeps' end-to-end tests train, test and drive with."""
    root = tmp_path_factory.mktemp("three_town") / "data"
    write_dataset(root, frames=2, rig=tiny_rig(128, 64), n_lanes=4, n_points=8, splits=THREE_TOWN_SPLITS)
    return root
