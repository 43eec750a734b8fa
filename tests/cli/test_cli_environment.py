"""The ``lfp`` SimTown commands keep numpy's BLAS on one thread unless the user chose a count."""

from __future__ import annotations

import os

import pytest

from lfp_lightning import cli


@pytest.fixture()
def no_blas_setting(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "placeholder")  # recorded, so that the test's value is undone
    monkeypatch.delenv("OPENBLAS_NUM_THREADS")


@pytest.mark.usefixtures("no_blas_setting")
def test_simtown_commands_set_one_blas_thread_before_numpy_loads(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["generate", "--help"]) == 0
    assert os.environ["OPENBLAS_NUM_THREADS"] == cli.SIMTOWN_BLAS_THREADS == "1"
    assert "usage" in capsys.readouterr().out


@pytest.mark.usefixtures("no_blas_setting")
def test_other_commands_and_a_users_own_setting_are_left_alone(monkeypatch: pytest.MonkeyPatch) -> None:
    assert cli.main(["export", "--help"]) == 0
    assert "OPENBLAS_NUM_THREADS" not in os.environ
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "4")
    assert cli.main(["generate", "--help"]) == 0
    assert os.environ["OPENBLAS_NUM_THREADS"] == "4"
