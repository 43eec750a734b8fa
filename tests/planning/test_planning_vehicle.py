"""Kinematic bicycle of the closed-loop ego: limits, actuator rates, exact arcs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lfp_lightning.planning.vehicle import VehicleControl, VehicleModel, VehicleParams, VehicleState


def run(model, state, command, steps):
    states = [state]
    for _ in range(steps):
        states.append(model.step(states[-1], command))
    return states


def test_steer_is_rate_limited_and_signed_like_carla():
    model = VehicleModel()
    state = model.step(VehicleState(0.0, 0.0, 0.0, 5.0), VehicleControl(1.0, 0.0, 0.0))
    assert state.steer == pytest.approx(2.0 * 0.05)
    states = run(model, VehicleState(0.0, 0.0, 0.0, 5.0), VehicleControl(0.5, 0.0, 0.0), 40)
    assert states[-1].y < 0 and states[-1].yaw < 0  # positive steer turns right (clockwise)


def test_constant_steer_drives_the_bicycle_circle():
    params = VehicleParams(drag=0.0, rolling_decel=0.0, max_lateral_accel=100.0)
    model = VehicleModel(params)
    state = VehicleState(0.0, 0.0, 0.0, 5.0, steer=-0.3)  # already steered 0.3 to the left
    states = run(model, state, VehicleControl(-0.3, 0.0, 0.0), 200)
    xy = np.array([[s.x, s.y] for s in states])
    # circle through three far-apart points, fitted independently of the model's equations
    a, b, c = xy[0], xy[60], xy[120]
    d = 2 * (a[0] * (b[1] - c[1]) + b[0] * (c[1] - a[1]) + c[0] * (a[1] - b[1]))
    ux = ((a @ a) * (b[1] - c[1]) + (b @ b) * (c[1] - a[1]) + (c @ c) * (a[1] - b[1])) / d
    uy = ((a @ a) * (c[0] - b[0]) + (b @ b) * (a[0] - c[0]) + (c @ c) * (b[0] - a[0])) / d
    radius = math.hypot(a[0] - ux, a[1] - uy)
    assert radius == pytest.approx(params.wheelbase_m / math.tan(0.3 * params.max_steer_angle), rel=1e-6)
    assert np.linalg.norm(xy - [ux, uy], axis=1) == pytest.approx(radius, rel=1e-6)
    assert all(s.speed == pytest.approx(5.0) for s in states)


def test_speed_limits_no_reverse_and_braking_distance():
    model = VehicleModel()
    fast = run(model, VehicleState(0.0, 0.0, 0.0, 0.0), VehicleControl(0.0, 1.0, 0.0), 400)
    assert max(s.speed for s in fast) == pytest.approx(model.params.max_speed)
    stop = run(model, VehicleState(0.0, 0.0, 0.0, 10.0), VehicleControl(0.0, 0.0, 1.0), 100)
    assert stop[-1].speed == 0.0 and all(s.speed >= 0 for s in stop)
    assert 100.0 / (2 * 8.0) < stop[-1].x < 100.0 / (2 * 8.0) + 10.0 * 0.3  # ideal distance + actuator lag


def test_lateral_acceleration_is_limited():
    model = VehicleModel()
    states = run(model, VehicleState(0.0, 0.0, 0.0, 20.0, steer=1.0), VehicleControl(1.0, 0.0, 0.0), 20)
    yaw_rate = abs(states[-1].yaw - states[-2].yaw) / model.params.dt
    assert states[-1].speed * yaw_rate <= model.params.max_lateral_accel * 1.01


def test_centre_round_trip_and_bad_command():
    model = VehicleModel()
    state = model.from_centre(10.0, -3.0, 0.7, 4.0)
    assert model.centre(state) == pytest.approx((10.0, -3.0))
    with pytest.raises(ValueError, match="finite"):
        model.step(state, VehicleControl(float("nan"), 0.0, 0.0))
    with pytest.raises(ValueError, match="wheelbase_m"):
        VehicleParams(wheelbase_m=0.0)
