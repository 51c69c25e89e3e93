"""Point-mass UAV and straight-line motion."""

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from uav_aca.services.kernels.angles import velocity_from
from uav_aca.services.kernels.dynamics import point_mass_step, straight_step
from uav_aca.services.kernels.guidance import G

DEG = math.pi / 180.0
RMAX = 30 * DEG
GMAX = 20 * DEG
VMIN, VMAX = 20.0, 60.0
TAU_R, TAU_V = 0.5, 2.0


def step(pos, v, psi, gam, roll, rc, qc, vc, dt, **kw):
    return point_mass_step(pos, v, psi, gam, roll, rc, qc, vc, dt, TAU_R, TAU_V,
                           RMAX, GMAX, VMIN, VMAX, **kw)


def test_coordinated_turn_rate():
    dt = 0.01
    phi = 30 * DEG
    s = step([0, 0, 0], 40.0, 0.0, 0.0, phi, phi, 0.0, 40.0, dt)
    rate = G * math.tan(phi) / 40.0
    assert s.heading_rad[0] == pytest.approx(rate * dt, rel=1e-12)
    assert s.roll_rad[0] == pytest.approx(phi)
    assert s.speed_mps[0] == pytest.approx(40.0)


def test_left_bank_turns_left():
    s = step([0, 0, 0], 40.0, 0.0, 0.0, -0.3, -0.3, 0.0, 40.0, 0.1)
    assert s.heading_rad[0] < 0


def test_straight_flight_exact():
    rng = np.random.default_rng(7)
    n = 10
    pos = rng.normal(0, 1000, (n, 3))
    v = rng.uniform(VMIN, VMAX, n)
    psi = rng.uniform(-math.pi, math.pi, n)
    gam = rng.uniform(-GMAX, GMAX, n)
    dt = 0.5
    s = step(pos, v, psi, gam, 0.0, 0.0, 0.0, v, dt)
    expected = pos + velocity_from(v, psi, gam) * dt
    np.testing.assert_allclose(s.position, expected, rtol=0, atol=1e-9)
    np.testing.assert_allclose(s.heading_rad, psi)
    np.testing.assert_allclose(s.flight_path_rad, gam)
    np.testing.assert_array_equal(s.speed_mps, v)


def test_speed_lag_exact_value():
    dt = 0.3
    s = step([0, 0, 0], 30.0, 0.0, 0.0, 0.0, 0.0, 0.0, 50.0, dt)
    assert s.speed_mps[0] == pytest.approx(50.0 + (30.0 - 50.0) * math.exp(-dt / TAU_V),
                                           rel=1e-14)
    # command clamped to V_max
    s = step([0, 0, 0], 30.0, 0.0, 0.0, 0.0, 0.0, 0.0, 500.0, dt)
    assert s.speed_mps[0] == pytest.approx(VMAX + (30.0 - VMAX) * math.exp(-dt / TAU_V))
    # many steps converge exponentially to the target
    v = 30.0
    for _ in range(200):
        v = step([0, 0, 0], v, 0.0, 0.0, 0.0, 0.0, 0.0, 50.0, 0.1).speed_mps[0]
    assert v == pytest.approx(50.0 + (30.0 - 50.0) * math.exp(-20.0 / TAU_V), rel=1e-12)


def test_roll_lag_exact_and_clamped():
    dt = 0.1
    s = step([0, 0, 0], 40.0, 0.0, 0.0, 0.0, 0.2, 0.0, 40.0, dt)
    assert s.roll_rad[0] == pytest.approx(0.2 * (1 - math.exp(-dt / TAU_R)))
    s = step([0, 0, 0], 40.0, 0.0, 0.0, 0.0, 1.4, 0.0, 40.0, dt)  # cmd clamped to RMAX
    assert s.roll_rad[0] == pytest.approx(RMAX * (1 - math.exp(-dt / TAU_R)))
    s = point_mass_step([0, 0, 0], 40.0, 0.0, 0.0, 0.0, 0.2, 0.0, 40.0, dt, 0.0, 0.0,
                        RMAX, GMAX, VMIN, VMAX)  # tau = 0: no lag
    assert s.roll_rad[0] == 0.2 and s.speed_mps[0] == 40.0


def test_gamma_integrates_and_clamps():
    s = step([0, 0, 0], 40.0, 0.0, 0.0, 0.0, 0.0, 0.1, 40.0, 0.5)
    assert s.flight_path_rad[0] == pytest.approx(0.05)
    assert s.position[0, 2] == pytest.approx(0.25 * 40 * math.sin(0.05))
    s = step([0, 0, 0], 40.0, 0.0, GMAX - 0.01, 0.0, 0.0, 0.1, 40.0, 1.0)
    assert s.flight_path_rad[0] == pytest.approx(GMAX)
    s = step([0, 0, 0], 40.0, 0.0, -GMAX + 0.01, 0.0, 0.0, -0.1, 40.0, 1.0)
    assert s.flight_path_rad[0] == pytest.approx(-GMAX)


def test_heading_wraps():
    s = step([0, 0, 0], 40.0, math.pi - 0.001, 0.0, RMAX, RMAX, 0.0, 40.0, 0.1)
    assert -math.pi < s.heading_rad[0] < 0


def test_low_speed_turn_guard_finite():
    s = point_mass_step([0, 0, 0], 0.0, 0.0, 0.0, RMAX, RMAX, 0.0, 0.0, 0.1, TAU_R,
                        TAU_V, RMAX, GMAX, 0.0, VMAX)
    assert np.all(np.isfinite(s.position)) and math.isfinite(s.heading_rad[0])
    assert s.heading_rad[0] == pytest.approx(
        math.remainder(0.1 * G * math.tan(RMAX) / 0.1, 2 * math.pi))


def test_inputs_not_modified_and_new_arrays():
    pos = np.zeros((2, 3))
    v = np.full(2, 40.0)
    s = step(pos, v, 0.0, 0.0, 0.0, 0.1, 0.0, 50.0, 0.1)
    assert np.all(pos == 0) and np.all(v == 40.0)
    assert s.position is not pos and s.speed_mps is not v


def test_bad_parameters_rejected():
    with pytest.raises(ValueError):
        point_mass_step([0, 0, 0], 40, 0, 0, 0, 0, 0, 40, 0.1, TAU_R, TAU_V, RMAX, GMAX,
                        70.0, 60.0)
    with pytest.raises(ValueError):
        point_mass_step([0, 0, 0], 40, 0, 0, 0, 0, 0, 40, -0.1, TAU_R, TAU_V, RMAX, GMAX,
                        VMIN, VMAX)


def test_straight_step():
    pos = np.array([[1.0, 2, 3], [0, 0, 0]])
    vel = np.array([[10.0, -5, 1], [0, 40, 0]])
    np.testing.assert_allclose(straight_step(pos, vel, 0.5), pos + 0.5 * vel)
    np.testing.assert_allclose(straight_step(pos, vel, np.array([1.0, 2.0])),
                               pos + np.array([[1.0], [2.0]]) * vel)


def test_vectorised_equals_rows():
    rng = np.random.default_rng(2024)
    n = 50
    pos = rng.normal(0, 500, (n, 3))
    v = rng.uniform(0, 70, n)
    psi = rng.uniform(-math.pi, math.pi, n)
    gam = rng.uniform(-0.5, 0.5, n)
    roll = rng.uniform(-0.6, 0.6, n)
    rc = rng.uniform(-1, 1, n)
    qc = rng.uniform(-0.3, 0.3, n)
    vc = rng.uniform(0, 80, n)
    dt = rng.uniform(0, 1, n)
    b = step(pos, v, psi, gam, roll, rc, qc, vc, dt)
    for i in range(n):
        r = step(pos[i], v[i], psi[i], gam[i], roll[i], rc[i], qc[i], vc[i], dt[i])
        for x, y in zip(b, r):
            np.testing.assert_array_equal(x[i], y[0])


@settings(max_examples=200, deadline=None)
@given(st.floats(0, 100), st.floats(-4, 4), st.floats(-1.5, 1.5), st.floats(-1.5, 1.5),
       st.floats(-10, 10), st.floats(-10, 10), st.floats(-1e3, 1e3), st.floats(0, 2))
def test_step_finite_and_bounded(v, psi, gam, roll, rc, qc, vc, dt):
    s = step([0, 0, 0], v, psi, gam, roll, rc, qc, vc, dt)
    assert all(np.all(np.isfinite(a)) for a in s)
    assert -math.pi < s.heading_rad[0] <= math.pi
    assert abs(s.flight_path_rad[0]) <= GMAX
    # lags move monotonically toward the clamped commands
    phi_c = min(max(rc, -RMAX), RMAX)
    assert min(roll, phi_c) - 1e-12 <= s.roll_rad[0] <= max(roll, phi_c) + 1e-12
    v_c = min(max(vc, VMIN), VMAX)
    assert min(v, v_c) - 1e-12 <= s.speed_mps[0] <= max(v, v_c) + 1e-12
