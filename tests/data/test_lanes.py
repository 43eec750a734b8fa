"""Equal-arc-length resampling of lane centre lines into double edges."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lfp_lightning.core.lanes import arc_length, centerline_to_edges, resample_polyline


def test_straight_lane_edges_closed_form() -> None:
    # centre line along +x with uneven vertex spacing; width 3.5 m
    centre = np.array([[0.0, 1.0, 0.5], [1.0, 1.0, 0.5], [7.0, 1.0, 0.5], [30.0, 1.0, 0.5]])
    left, right = centerline_to_edges(centre, 3.5, 10)
    expected_x = np.linspace(0.0, 30.0, 10)
    np.testing.assert_allclose(left[:, 0], expected_x, atol=1e-9)
    np.testing.assert_allclose(left[:, 1], 1.0 + 1.75, atol=1e-9)
    np.testing.assert_allclose(right[:, 1], 1.0 - 1.75, atol=1e-9)
    np.testing.assert_allclose(left[:, 2], 0.5)


@pytest.mark.parametrize("turn", [1.0, -1.0])
def test_circular_lane_edges_closed_form(turn: float) -> None:
    # a quarter circle of radius 20 m (left turn for turn=+1), densely sampled
    radius, width, n = 20.0, 3.0, 12
    theta = np.linspace(0.0, math.pi / 2, 2000)
    centre = np.stack([radius * np.sin(theta), turn * radius * (1 - np.cos(theta)), np.zeros_like(theta)], axis=1)
    left, right = centerline_to_edges(centre, width, n)
    angles = np.linspace(0.0, math.pi / 2, n)
    for edge, sign in ((left, 1.0), (right, -1.0)):
        # left edge is nearer the centre of a left turn: radius - w/2
        r = radius - turn * sign * width / 2
        expected = np.stack([r * np.sin(angles), turn * (radius - r * np.cos(angles))], axis=1)
        np.testing.assert_allclose(edge[:, :2], expected, atol=2e-3)
        steps = np.linalg.norm(np.diff(edge[:, :2], axis=0), axis=1)
        np.testing.assert_allclose(steps, steps.mean(), rtol=1e-3)
        np.testing.assert_allclose(steps.mean(), 2 * r * math.sin(math.pi / 4 / (n - 1)), rtol=1e-3)


def test_resample_polyline_equal_steps() -> None:
    line = np.array([[0.0, 0.0], [3.0, 4.0], [3.0, 10.0]])
    out = resample_polyline(line, 5)
    assert arc_length(line)[-1] == pytest.approx(11.0)
    # stations at s = 0, 2.75, 5.5, 8.25, 11 m along the two segments
    expected = [[0.0, 0.0], [1.65, 2.2], [3.0, 4.5], [3.0, 7.25], [3.0, 10.0]]
    np.testing.assert_allclose(out, expected, atol=1e-9)


def test_varying_width_is_interpolated() -> None:
    centre = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0]])
    left, right = centerline_to_edges(centre, [2.0, 4.0], 3)
    np.testing.assert_allclose(left[:, 1] - right[:, 1], [2.0, 3.0, 4.0])


@pytest.mark.parametrize(
    ("centre", "width", "message"),
    [
        (np.zeros((1, 3)), 3.0, "at least 2 points"),
        (np.zeros((3, 4)), 3.0, r"shape \[M, 3\]"),
        (np.array([[0.0, 0, 0], [np.nan, 0, 0]]), 3.0, "NaN or inf"),
        (np.zeros((3, 3)), 3.0, "zero length"),
        (np.array([[0.0, 0, 0], [1.0, 0, 0]]), -1.0, "width must be finite and > 0"),
    ],
)
def test_bad_centre_lines_rejected(centre: np.ndarray, width: float, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        centerline_to_edges(centre, width, 5)


def test_edges_need_at_least_one_station() -> None:
    with pytest.raises(ValueError, match="num must be >= 1"):
        centerline_to_edges([[0.0, 0.0], [10.0, 0.0]], 3.5, 0)
