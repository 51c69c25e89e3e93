"""Guidance law (eqs. 26-27, Tables 1-2) and the angle helpers."""

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from uav_aca.services.kernels.angles import heading_flight_path, velocity_from, wrap_pi
from uav_aca.services.kernels.guidance import G, guidance_commands

DEG = math.pi / 180.0
PHI_MAX = 30.0 * DEG
Q_MAX = 0.2
DT = 0.1
TAU = 1.0
HDB = 1.0 * DEG
PDB = 0.5 * DEG


def cmds(v, v_cmd, prev=0.0, dt=DT, tau=TAU, **kw):
    return guidance_commands(v, v_cmd, prev, dt, tau, PHI_MAX, Q_MAX, HDB, PDB, **kw)


# ---------------------------------------------------------------- angles
def test_wrap_pi_range_and_endpoints():
    a = np.array([math.pi, -math.pi, 3 * math.pi, -3 * math.pi, 0.0, 2 * math.pi, 7.0])
    w = wrap_pi(a)
    assert np.all(w > -math.pi) and np.all(w <= math.pi)
    assert w[0] == math.pi and w[1] == math.pi
    assert w[4] == 0.0 and abs(w[5]) < 1e-15
    assert w[6] == pytest.approx(7.0 - 2 * math.pi)
    assert isinstance(wrap_pi(1.0), float)


@settings(deadline=None)  # first call may JIT-compile
@given(st.floats(-1e4, 1e4))
def test_wrap_pi_property(a):
    w = wrap_pi(a)
    assert -math.pi < w <= math.pi
    k = (a - w) / (2 * math.pi)
    assert abs(k - round(k)) < 1e-9


def test_heading_flight_path_conventions():
    v = np.array([[0.0, 10, 0], [10, 0, 0], [-10, 0, 0], [-0.0, -10, 0],
                  [0, 10, 10], [0, 0, 0], [0, 0, -5]])
    psi, gam = heading_flight_path(v)
    np.testing.assert_allclose(psi, [0, math.pi / 2, -math.pi / 2, math.pi, 0, 0, 0])
    np.testing.assert_allclose(gam, [0, 0, 0, 0, math.pi / 4, 0, -math.pi / 2])


@settings(deadline=None)  # first call may JIT-compile
@given(st.floats(0.1, 100), st.floats(-3.1, 3.1), st.floats(-1.5, 1.5))
def test_velocity_from_roundtrip(speed, psi, gam):
    v = velocity_from(speed, psi, gam)
    assert v.shape == (1, 3)
    assert np.linalg.norm(v) == pytest.approx(speed)
    p, g = heading_flight_path(v)
    assert p[0] == pytest.approx(psi, abs=1e-9)
    assert g[0] == pytest.approx(gam, abs=1e-9)


# ---------------------------------------------------------------- roll
def test_right_turn_saturates_and_rate_limits():
    # north -> east: e = +pi/2, right turn, target saturates at +30 deg
    r = cmds([0, 40, 0], [40, 0, 0], prev=0.0)
    target = math.atan(40 * (math.pi / 2) / (G * TAU))
    assert target > PHI_MAX  # saturated
    assert r.roll_cmd_rad[0] == pytest.approx(PHI_MAX * DT)  # rate-limited from 0
    # after enough steps it reaches the saturated target
    prev = 0.0
    for _ in range(20):
        prev = cmds([0, 40, 0], [40, 0, 0], prev=prev).roll_cmd_rad[0]
    assert prev == pytest.approx(PHI_MAX)


def test_left_turn_negative_roll():
    r = cmds([0, 40, 0], [-40, 0, 0], prev=0.0)
    assert r.roll_cmd_rad[0] == pytest.approx(-PHI_MAX * DT)


def test_unsaturated_roll_target():
    e = 5.0 * DEG
    v_cmd = [40 * math.sin(e), 40 * math.cos(e), 0]
    r = cmds([0, 40, 0], v_cmd, prev=0.0, dt=10.0)  # rate limit inactive
    # dead-zone: the error beyond the 1 deg band drives the turn
    assert r.roll_cmd_rad[0] == pytest.approx(math.atan(40 * (e - HDB) / (G * TAU)))


def test_roll_target_is_continuous_at_the_deadband_edge():
    just_outside = HDB * (1 + 1e-6)
    v_cmd = [40 * math.sin(just_outside), 40 * math.cos(just_outside), 0]
    assert abs(cmds([0, 40, 0], v_cmd, dt=10.0).roll_cmd_rad[0]) < 1e-7


def test_heading_error_wraps_across_south():
    # heading 170 deg, command -170 deg: shortest is +20 deg (right)
    v = velocity_from(40, 170 * DEG, 0)
    vc = velocity_from(40, -170 * DEG, 0)
    assert cmds(v, vc).roll_cmd_rad[0] > 0


def test_deadband_wings_level():
    e = 0.5 * DEG  # inside the 1 deg dead-band
    v_cmd = [40 * math.sin(e), 40 * math.cos(e), 0]
    r = cmds([0, 40, 0], v_cmd, prev=0.0)
    assert r.roll_cmd_rad[0] == 0.0
    # from a banked previous command it rolls back toward level
    r = cmds([0, 40, 0], v_cmd, prev=0.2)
    assert r.roll_cmd_rad[0] == pytest.approx(0.2 - PHI_MAX * DT)


def test_custom_roll_rate():
    r = cmds([0, 40, 0], [40, 0, 0], roll_rate_max_radps=0.05)
    assert r.roll_cmd_rad[0] == pytest.approx(0.05 * DT)


# ---------------------------------------------------------------- pitch / speed
def test_pitch_rate_climb_descend_hold():
    v = [0, 40, 0]
    small = 2.0 * DEG
    climb = velocity_from(40, 0, small)
    r = cmds(v, climb)
    assert r.pitch_rate_cmd_radps[0] == pytest.approx((small - PDB) / TAU)
    r = cmds(v, velocity_from(40, 0, -small))
    assert r.pitch_rate_cmd_radps[0] == pytest.approx(-(small - PDB) / TAU)
    r = cmds(v, velocity_from(40, 0, 0.3 * DEG))  # inside path dead-band
    assert r.pitch_rate_cmd_radps[0] == 0.0
    r = cmds(v, velocity_from(40, 0, 45 * DEG))  # saturates
    assert r.pitch_rate_cmd_radps[0] == pytest.approx(Q_MAX)
    r = cmds(v, velocity_from(40, 0, -45 * DEG))
    assert r.pitch_rate_cmd_radps[0] == pytest.approx(-Q_MAX)


def test_speed_command_is_norm():
    r = cmds([0, 40, 0], [3, 4, 12])
    assert r.speed_cmd_mps[0] == pytest.approx(13.0)


# ---------------------------------------------------------------- degenerate
def test_degenerate_inputs_hold():
    r = cmds([0, 0, 0], [40, 0, 0], prev=0.0)  # v = 0
    assert r.roll_cmd_rad[0] == 0.0 and np.all(np.isfinite(r))
    r = cmds([0, 40, 0], [0, 0, 10], prev=0.0)  # vertical command
    assert r.roll_cmd_rad[0] == 0.0
    assert r.pitch_rate_cmd_radps[0] == pytest.approx(Q_MAX)
    r = cmds([0, 40, 2], [0, 0, 0], prev=0.1)  # zero command: hold all
    assert r.roll_cmd_rad[0] == pytest.approx(0.1 - PHI_MAX * DT)
    assert r.pitch_rate_cmd_radps[0] == 0.0 and r.speed_cmd_mps[0] == 0.0


def test_bad_parameters_rejected():
    with pytest.raises(ValueError):
        cmds([0, 40, 0], [40, 0, 0], tau=0.0)
    with pytest.raises(ValueError):
        guidance_commands([0, 40, 0], [40, 0, 0], 0, DT, TAU, 2.0, Q_MAX, HDB, PDB)
    with pytest.raises(ValueError):
        guidance_commands(np.zeros((2, 3)), np.zeros((3, 3)), 0, DT, TAU, PHI_MAX,
                          Q_MAX, HDB, PDB)


# ---------------------------------------------------------------- properties
vec = st.lists(st.floats(-1e4, 1e4), min_size=3, max_size=3)


@settings(max_examples=300, deadline=None)
@given(vec, vec, st.floats(-10, 10), st.floats(0, 10), st.floats(1e-3, 100),
       st.floats(0, 1.5), st.floats(0, 5), st.floats(0, 1), st.floats(0, 1))
def test_commands_finite_and_within_limits(v, vc, prev, dt, tau, rmax, qmax, hdb, pdb):
    r = guidance_commands(v, vc, prev, dt, tau, rmax, qmax, hdb, pdb)
    assert all(np.all(np.isfinite(a)) for a in r)
    assert abs(r.roll_cmd_rad[0]) <= rmax
    assert abs(r.pitch_rate_cmd_radps[0]) <= qmax
    assert r.speed_cmd_mps[0] >= 0.0
    # rate limit (from the previous command clamped into the limits)
    p = min(max(prev, -rmax), rmax)
    assert abs(r.roll_cmd_rad[0] - p) <= rmax * dt * (1 + 1e-12) + 1e-15


def test_vectorised_equals_rows():
    rng = np.random.default_rng(12345)
    n = 64
    v = rng.normal(0, 30, (n, 3))
    vc = rng.normal(0, 30, (n, 3))
    v[0] = 0.0
    vc[1] = 0.0
    prev = rng.uniform(-0.6, 0.6, n)
    tau = rng.uniform(0.5, 3, n)
    batch = guidance_commands(v, vc, prev, DT, tau, PHI_MAX, Q_MAX, HDB, PDB)
    for i in range(n):
        row = guidance_commands(v[i], vc[i], prev[i], DT, tau[i], PHI_MAX, Q_MAX, HDB, PDB)
        for b, r in zip(batch, row):
            assert b[i] == r[0]
