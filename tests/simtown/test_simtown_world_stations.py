"""Label station placement (``NearestPointStations``, ``EqualArcStations``) on lanes with closed-form answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lfp_lightning.core.lanes import centerline_to_edges
from lfp_lightning.simtown.labels import (
    EqualArcStations,
    NearestPointStations,
    station_placement_from_json,
)


def _straight(x0: float, x1: float, y: float = 0.0, n: int = 81) -> tuple[np.ndarray, np.ndarray]:
    x = np.linspace(x0, x1, n)
    world = np.stack([x, np.full(n, y), np.zeros(n)], axis=1)
    arc = np.abs(x - x0) + 100.0  # a lane arc that does not start at 0 (a piece of a longer lane)
    return world, arc


def _stations(placement, world, arc, ego=(0.0, 0.0), count=10) -> tuple[np.ndarray, np.ndarray]:
    part, part_arc = placement.stretch(world, arc, np.asarray(ego), count)
    left, right = centerline_to_edges(part, 3.0, count)
    return (left + right) / 2, part_arc


def test_ego_lane_stations_start_under_the_ego_and_step_four_metres() -> None:
    world, arc = _straight(-20.0, 60.0, y=0.3)
    mid, part_arc = _stations(NearestPointStations(4.0), world, arc)
    assert np.allclose(mid[:, 0], np.arange(10) * 4.0, atol=1e-6)
    assert np.allclose(mid[:, 1], 0.3)
    assert part_arc[0] == pytest.approx(120.0) and part_arc[-1] == pytest.approx(156.0)


def test_same_road_same_stations_wherever_the_box_cuts_it() -> None:
    placement = NearestPointStations(4.0)
    a, _ = _stations(placement, *_straight(-20.0, 60.0))
    b, _ = _stations(placement, *_straight(-7.0, 44.0))
    assert np.allclose(a, b, atol=1e-6)
    c, _ = _stations(EqualArcStations(), *_straight(-20.0, 60.0))
    d, _ = _stations(EqualArcStations(), *_straight(-7.0, 44.0))
    assert not np.allclose(c, d, atol=1.0)  # the old placement moves with the cut


def test_lane_ending_beside_the_ego_runs_back_against_travel() -> None:
    world, arc = _straight(-20.0, 0.5)  # travels +x, ends just ahead of the ego
    mid, part_arc = _stations(NearestPointStations(2.0), world, arc)
    assert mid[0, 0] == pytest.approx(0.0, abs=1e-6)
    assert np.allclose(np.diff(mid[:, 0]), -2.0, atol=1e-6)
    assert np.all(np.diff(part_arc) < 0)  # arc (used for plan spans) follows the station order


def test_short_lane_is_covered_whole_at_equal_spacing() -> None:
    world, arc = _straight(10.0, 22.0)  # 12 m, shorter than the 36 m reach
    mid, _ = _stations(NearestPointStations(4.0), world, arc)
    assert mid[0, 0] == pytest.approx(10.0) and mid[-1, 0] == pytest.approx(22.0)
    assert np.allclose(np.diff(mid[:, 0]), 12.0 / 9, atol=1e-6)


def test_lane_crossing_ahead_runs_with_its_travel_direction() -> None:
    y = np.linspace(30.0, -30.0, 61)  # travels -y at x = 25
    world = np.stack([np.full(61, 25.0), y, np.zeros(61)], axis=1)
    mid, _ = _stations(NearestPointStations(4.0), world, np.abs(y - 30.0), count=8)  # 28 m reach, 30 m there
    assert mid[0, 1] == pytest.approx(0.0, abs=1e-6) and np.allclose(np.diff(mid[:, 1]), -4.0, atol=1e-6)
    short, _ = _stations(NearestPointStations(4.0), world, np.abs(y - 30.0), count=10)  # 36 m reach: what there is
    assert short[-1, 1] == pytest.approx(-30.0) and np.allclose(np.diff(short[:, 1]), -30.0 / 9, atol=1e-6)


def test_curved_lane_stations_are_equally_spaced_along_the_arc() -> None:
    theta = np.linspace(-math.pi / 2, math.pi / 2, 400)  # circle of radius 20 m through the ego, heading +x
    world = np.stack([20 * np.cos(theta), 20 + 20 * np.sin(theta), np.zeros(400)], axis=1)
    world = world[np.argsort(theta)]
    mid, _ = _stations(NearestPointStations(3.0), world, 20 * (theta + math.pi / 2), count=8)
    radius_ok = np.hypot(mid[:, 0], mid[:, 1] - 20)
    chord = 2 * 20 * math.sin(3.0 / 40)  # chord of a 3 m arc at r = 20 m
    assert np.allclose(np.linalg.norm(np.diff(mid[:, :2], axis=0), axis=1), chord, atol=0.02)
    assert np.allclose(radius_ok, 20, atol=0.01)


def test_placements_round_trip_through_json_and_reject_bad_values() -> None:
    for placement in (NearestPointStations(2.5), EqualArcStations()):
        assert station_placement_from_json(placement.to_json()) == placement
    assert station_placement_from_json(None) == EqualArcStations()  # datasets made before placements were recorded
    with pytest.raises(ValueError, match="unknown kind"):
        station_placement_from_json({"kind": "bogus"})
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="spacing_m"):
            NearestPointStations(bad)
