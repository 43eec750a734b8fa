"""Constant-prior files (``lfp baseline --save``) are validated when loaded: shapes, class indices, finiteness,
metres inside the BEV box; each bad file is refused with its name and the field at fault, also by
``lfp evaluate --prior`` before any route is driven."""

from __future__ import annotations

import dataclasses
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from lfp_lightning.cli import main
from lfp_lightning.training.baseline import ConstantPrior


def _prior(n_lanes: int = 3, n_points: int = 4) -> ConstantPrior:
    rng = np.random.default_rng(0)
    points = rng.uniform(-10, 40, (n_lanes, 2, n_points, 3)).astype(np.float32)
    points[..., 1] = rng.uniform(-20, 20, points.shape[:-1])
    points[..., 2] = 0.0
    flags = rng.random((n_lanes, 2, n_points)) > 0.5
    lanes = rng.random(n_lanes) > 0.5
    return ConstantPrior(points, flags, ~flags, lanes, ~lanes, lanes | True, 6.5, 1, 12)


def _save_raw(path: Path, **changes: object) -> Path:
    arrays = {k: np.asarray(v) for k, v in dataclasses.asdict(_prior()).items()}
    for name, value in changes.items():
        if value is None:
            arrays.pop(name)
        else:
            arrays[name] = np.asarray(value)
    np.savez(path, **arrays)  # type: ignore[arg-type]
    return path


def _scaled(factor: float) -> np.ndarray:
    return _prior().points * factor


def _with_nan() -> np.ndarray:
    points = _prior().points.copy()
    points[1, 0, 2, 0] = np.nan
    return points


BAD: dict[str, tuple[Callable[[], dict[str, object]], str]] = {
    "signal 17": (lambda: {"signal": 17}, "signal: expected a class index 0..3"),
    "signal -1": (lambda: {"signal": -1}, "signal: expected a class index"),
    "signal as text": (lambda: {"signal": "red"}, "signal: expected a number"),
    "occ of another N_p": (lambda: {"occ": np.zeros((3, 2, 5), bool)}, "occ: expected bool [3, 2, 4]"),
    "exist of another N_d": (lambda: {"exist": np.ones(4, bool)}, "exist: expected bool [3]"),
    "plan as floats": (lambda: {"plan": np.zeros((3, 2, 4), np.float32)}, "plan: expected bool"),
    "points without z": (lambda: {"points": np.zeros((3, 2, 4, 2), np.float32)}, "points: expected shape"),
    "points with NaN": (lambda: {"points": _with_nan()}, "points: 1 values are NaN or infinite"),
    "points x 1e6": (lambda: {"points": _scaled(1e6)}, "outside the BEV box"),
    "speed negative": (lambda: {"speed": -3.0}, "speed: expected 0..70 m/s"),
    "speed inf": (lambda: {"speed": np.inf}, "speed: expected 0..70 m/s"),
    "no fitted frames": (lambda: {"frames": 0}, "frames: expected >= 1"),
    "an array missing": (lambda: {"direction": None}, "expected the arrays"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_a_bad_prior_file_is_refused_naming_file_and_field(case: str, tmp_path: Path) -> None:
    changes, fragment = BAD[case]
    path = _save_raw(tmp_path / "prior.npz", **changes())
    with pytest.raises(ValueError, match=r"prior\.npz") as caught:
        ConstantPrior.load(path)
    assert fragment in str(caught.value), str(caught.value)


def test_a_good_prior_round_trips(tmp_path: Path) -> None:
    prior = _prior()
    prior.save(tmp_path / "p.npz")
    again = ConstantPrior.load(tmp_path / "p.npz")
    assert np.array_equal(again.points, prior.points) and again.signal == prior.signal
    assert again.speed == pytest.approx(prior.speed)


def test_a_prior_is_validated_when_built_too() -> None:
    with pytest.raises(ValueError, match="signal"):
        dataclasses.replace(_prior(), signal=9)


def test_lfp_evaluate_refuses_a_bad_prior_before_driving(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(sys, "argv", ["lfp"])
    path = _save_raw(tmp_path / "bad.npz", signal=17)
    args = ["evaluate", "--suite", "short", "--prior", str(path), "--routes", "1", "--out", str(tmp_path / "e")]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(path) in err[0] and "signal: expected a class index" in err[0], err
    assert not (tmp_path / "e").exists() or not any((tmp_path / "e").rglob("*.json"))
