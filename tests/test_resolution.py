"""Minimum-deviation resolution: hand-worked cases and the optimality properties."""

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from uav_aca.services.kernels.geometry import detect, in_collision_cone
from uav_aca.services.kernels.resolution import (
    MODE_EMERGENCY, MODE_NONE, MODE_TANGENT, detect_and_resolve, reserve_radius, resolve,
)

coord = st.floats(-3000, 3000, allow_nan=False, allow_infinity=False)
speed = st.floats(-60, 60, allow_nan=False, allow_infinity=False)
vec = st.tuples(coord, coord, coord)
vel = st.tuples(speed, speed, speed)


def one(res):
    return int(res.mode[0]), res.velocity[0].copy(), float(res.deviation_mps[0])


def test_head_on_turns_right_by_the_hand_worked_amount():
    # r = (4000, 0, 0), u_d = (80, 0, 0), S' = 200: sin(alpha) = 0.05, beta = 0 (special case).
    # e_p = e_r x z = (0, -1, 0): south, the right of an east-bound UAV.
    # v = v_i + 80 cos(a) (cos(a), -sin(a), 0) = (-40 + 79.8, -4 cos(a), 0); |dv| = 80 sin(a) = 4.
    mode, v, dev = one(resolve([0, 0, 0], [40, 0, 0], [4000, 0, 0], [-40, 0, 0], 200.0, 60.0))
    cos_a = math.sqrt(1 - 0.05**2)
    assert mode == MODE_TANGENT
    np.testing.assert_allclose(v, [39.8, -4 * cos_a, 0.0], rtol=0, atol=1e-12)
    assert dev == pytest.approx(4.0, rel=1e-13)


def test_general_case_deviation_is_u_sin_alpha_minus_beta():
    p_o, v_d, p_i, v_i, s = [0, 0, 1000], [40, 0, 0], [4000, 30, 1010], [-40, 0, 0], 175.0
    r = np.subtract(p_i, p_o)
    u = np.subtract(v_d, v_i)
    alpha = math.asin(s / np.linalg.norm(r))
    beta = math.acos(r @ u / np.linalg.norm(r) / np.linalg.norm(u))
    mode, v, dev = one(resolve(p_o, v_d, p_i, v_i, s, 60.0))
    assert mode == MODE_TANGENT
    assert dev == pytest.approx(np.linalg.norm(u) * math.sin(alpha - beta), rel=1e-12)
    # The intruder passes 30 m north and 10 m above: the UAV goes south and down, in the plane of r, u_d.
    assert v[1] < 0 and v[2] < 0
    assert np.cross(r, u) @ (v - np.asarray(v_d)) == pytest.approx(0.0, abs=1e-9)


def test_no_conflict_returns_desired_unchanged():
    mode, v, dev = one(resolve([0, 0, 0], [40, 0, 0], [4000, 500, 0], [-40, 0, 0], 200.0, 60.0))
    assert mode == MODE_NONE and dev == 0.0
    np.testing.assert_array_equal(v, [40, 0, 0])


def test_beyond_lookahead_no_resolution():
    mode, *_ = one(resolve([0, 0, 0], [40, 0, 0], [8000, 0, 0], [-40, 0, 0], 200.0, 60.0))
    assert mode == MODE_NONE


def test_diverging_and_zero_relative_velocity_need_nothing():
    assert resolve([0, 0, 0], [-40, 0, 0], [1000, 0, 0], [0, 0, 0], 200.0).mode[0] == MODE_NONE
    assert resolve([0, 0, 0], [30, 0, 0], [1000, 0, 0], [30, 0, 0], 200.0).mode[0] == MODE_NONE


def test_inside_reserve_escapes_straight_away():
    mode, v, _ = one(resolve([0, 0, 0], [40, 0, 0], [100, 0, 0], [-40, 0, 0], 200.0, 60.0, 20.0, 55.0))
    assert mode == MODE_EMERGENCY
    np.testing.assert_array_equal(v, [-55.0, 0.0, 0.0])
    mode, v, _ = one(resolve([0, 0, 0], [0, 30, 0], [0, 0, 50], [0, 0, 0], 200.0))
    assert mode == MODE_EMERGENCY  # no V_max: the desired speed, straight down and away
    np.testing.assert_array_equal(v, [0.0, 0.0, -30.0])


def test_coincident_positions_escape_to_the_right():
    mode, v, _ = one(resolve([5, 5, 5], [0, 30, 0], [5, 5, 5], [0, 0, 0], 200.0))
    assert mode == MODE_EMERGENCY
    np.testing.assert_allclose(v, [30.0, 0.0, 0.0])  # north-bound: right is east


def test_purely_vertical_special_case_turns_right_of_the_desired_track():
    # Intruder straight above, descending onto the UAV: the line of sight is vertical, e_p = right of v_d.
    mode, v, _ = one(resolve([0, 0, 0], [40, 0, 0], [0, 0, 1000], [40, 0, -20], 200.0, 60.0))
    assert mode == MODE_TANGENT
    assert v[1] < 0 and v[0] == pytest.approx(40.0)


def test_special_case_tolerance_keeps_the_side():
    # A 1e-5 rad offset to the left would pick the left tangent with no tolerance; the default keeps right.
    eps = 4000 * 1e-5
    left = resolve([0, 0, 0], [40, 0, 0], [4000, -eps, 0], [-40, 0, 0], 200.0, 60.0, special_tol_rad=0.0)
    kept = resolve([0, 0, 0], [40, 0, 0], [4000, -eps, 0], [-40, 0, 0], 200.0, 60.0)
    assert left.velocity[0, 1] > 0 and kept.velocity[0, 1] < 0


def test_speed_limits_clamp_along_the_tangent_ray():
    # Head-on, S' = 200: the unconstrained answer has |v| = sqrt(39.8^2 + (4 cos a)^2) ~ 40.0 m/s.
    free = resolve([0, 0, 0], [40, 0, 0], [4000, 0, 0], [-40, 0, 0], 200.0, 60.0)
    fast = resolve([0, 0, 0], [40, 0, 0], [4000, 0, 0], [-40, 0, 0], 200.0, 60.0, 45.0, 60.0)
    slow = resolve([0, 0, 0], [40, 0, 0], [4000, 0, 0], [-40, 0, 0], 200.0, 60.0, 20.0, 30.0)
    assert np.linalg.norm(fast.velocity[0]) == pytest.approx(45.0, rel=1e-12)
    assert np.linalg.norm(slow.velocity[0]) == pytest.approx(30.0, rel=1e-12)
    for res in (fast, slow):  # still on the same tangent ray from v_i
        d = res.velocity[0] - [-40, 0, 0]
        t = free.velocity[0] - [-40, 0, 0]
        np.testing.assert_allclose(d / np.linalg.norm(d), t / np.linalg.norm(t), atol=1e-12)


def test_constant_speed_variant_keeps_the_desired_speed():
    res = resolve([0, 0, 0], [40, 0, 0], [4000, 30, 10], [-40, 0, 0], 200.0, 60.0, constant_speed=True)
    assert res.mode[0] == MODE_TANGENT
    assert np.linalg.norm(res.velocity[0]) == pytest.approx(40.0, rel=1e-12)


def test_no_admissible_speed_on_either_tangent_escapes():
    # Overtaken by a 50 m/s intruder: the slowest velocity on a tangent ray is 50 sin(a) = 10/3 m/s,
    # so with V_max = 3 m/s neither ray is admissible and the UAV escapes at V_max.
    res = resolve([0, 0, 0], [30, 0, 0], [-3000, 0, 0], [50, 0, 0], 200.0, 200.0, 0.0, 3.0)
    assert res.mode[0] == MODE_EMERGENCY
    np.testing.assert_allclose(res.velocity[0], [3.0, 0.0, 0.0])
    ok = resolve([0, 0, 0], [30, 0, 0], [-3000, 0, 0], [50, 0, 0], 200.0, 200.0, 0.0, 10 / 3 + 1e-6)
    assert ok.mode[0] == MODE_TANGENT


def test_reserve_design():
    assert reserve_radius(150.0) == pytest.approx(150 + 0.5 * 2.0 * 25.0)
    assert reserve_radius(150.0, 3.0, 2.0, sigma_m=10.0, k_sigma=2.0, extra_m=1.0) == pytest.approx(150 + 6 + 20 + 1)
    sigma = np.array([1.0, 2.0])  # k_sigma 2 by default
    np.testing.assert_allclose(reserve_radius(np.array([100.0, 200.0]), 0.0, 0.0, sigma), [102, 204])


def cone_distance(v, p_o, p_i, v_i):
    """Unbounded-horizon closest approach of the velocity v (the quantity the cone bounds)."""
    return detect(p_o, v, p_i, v_i, 1.0, 1e12).d_cpa_m[0]


@settings(max_examples=300, deadline=None)
@given(vec, vel, vec, vel, st.floats(20, 400), st.integers(0, 2**31))
def test_resolution_is_outside_cone_and_no_worse_than_any_feasible_sample(p_o, v_d, p_i, v_i, s, seed):
    assume(np.linalg.norm(np.subtract(p_i, p_o)) > s * 1.0001)
    # v = v_i + u' cannot carry a relative velocity below the rounding of v_i itself.
    assume(np.linalg.norm(np.subtract(v_d, v_i)) > 1e-9 * max(1.0, np.linalg.norm(v_i)))
    res = resolve(p_o, v_d, p_i, v_i, s, np.inf, special_tol_rad=0.0)
    mode, v, dev = one(res)
    assert mode in (MODE_NONE, MODE_TANGENT)
    assert cone_distance(v, p_o, p_i, v_i) >= s * (1 - 1e-9)
    assert not in_collision_cone(p_o, v * (1 + 0), p_i, v_i, s * (1 - 1e-7))[0]
    rng = np.random.default_rng(seed)
    samples = np.asarray(v_d) + rng.normal(scale=max(dev, 1.0) * 2, size=(4000, 3))
    n = len(samples)
    feasible = ~in_collision_cone(np.tile(p_o, (n, 1)), samples, np.tile(p_i, (n, 1)), np.tile(v_i, (n, 1)), s)
    dist = np.linalg.norm(samples - np.asarray(v_d), axis=1)
    if feasible.any():
        assert dev <= dist[feasible].min() + 1e-9 * max(1.0, dev)


@settings(max_examples=200, deadline=None)
@given(vec, vel, vec, vel, st.floats(20, 400), st.floats(0, 40), st.floats(0, 40))
def test_speed_limited_resolution_respects_limits_and_is_optimal_on_its_ray(p_o, v_d, p_i, v_i, s, lo, span):
    v_min, v_max = lo, lo + span
    assume(np.linalg.norm(np.subtract(p_i, p_o)) > s * 1.0001)
    mode, v, dev = one(resolve(p_o, v_d, p_i, v_i, s, np.inf, v_min, v_max, special_tol_rad=0.0))
    if mode == MODE_TANGENT:
        speed_v = np.linalg.norm(v)
        assert v_min * (1 - 1e-9) - 1e-9 <= speed_v <= v_max * (1 + 1e-9) + 1e-9
        assert cone_distance(v, p_o, p_i, v_i) >= s * (1 - 1e-9)
        # Brute force along the chosen ray: no admissible s is closer to v_d.
        ray = v - np.asarray(v_i)
        length = np.linalg.norm(ray)
        if length > 1e-9:
            t = ray / length
            ss = np.linspace(0, 200, 40001)
            cand = np.asarray(v_i) + ss[:, None] * t
            sp = np.linalg.norm(cand, axis=1)
            ok = (sp >= v_min) & (sp <= v_max)
            if ok.any():
                assert dev <= np.linalg.norm(cand[ok] - np.asarray(v_d), axis=1).min() + 1e-6
    elif mode == MODE_EMERGENCY:
        assert np.linalg.norm(v) == pytest.approx(v_max, abs=1e-9)


def test_vectorised_equals_scalar():
    rng = np.random.default_rng(3)
    n = 400
    p_o = rng.uniform(-3e3, 3e3, (n, 3))
    v_d = rng.uniform(-50, 50, (n, 3))
    # Aim most intruders at the own path so most rows resolve.
    t_hit = rng.uniform(5, 80, n)
    v_i = rng.uniform(-50, 50, (n, 3))
    p_i = p_o + (v_d - v_i) * t_hit[:, None] + rng.normal(scale=100, size=(n, 3))
    reserve = rng.uniform(100, 300, n)
    v_min = rng.uniform(0, 30, n)
    v_max = v_min + rng.uniform(0, 40, n)
    det, res = detect_and_resolve(p_o, v_d, p_i, v_i, 150.0, 60.0, reserve, np.inf, v_min, v_max)
    assert (res.mode == MODE_TANGENT).sum() > n / 3
    np.testing.assert_array_equal(det.block, detect(p_o, v_d, p_i, v_i, 150.0, 60.0).block)
    np.testing.assert_array_equal(res.block, resolve(p_o, v_d, p_i, v_i, reserve, 60.0, v_min, v_max).block)
    for k in range(n):
        d1, r1 = detect_and_resolve(p_o[k], v_d[k], p_i[k], v_i[k], 150.0, 60.0, reserve[k], np.inf, v_min[k], v_max[k])
        np.testing.assert_array_equal(d1.block[0], det.block[k])
        np.testing.assert_array_equal(r1.block[0], res.block[k])


@settings(max_examples=100, deadline=None)
@given(st.integers(-2**30, 2**30), st.integers(-2**30, 2**30), st.integers(-2**20, 2**20))
def test_translation_invariance_exact(dx, dy, dz):
    rng = np.random.default_rng(4)
    p_o = np.round(rng.uniform(-3e3, 3e3, (64, 3)))
    v_d = rng.uniform(-50, 50, (64, 3))
    v_i = rng.uniform(-50, 50, (64, 3))
    p_i = p_o + np.round((v_d - v_i) * 30 + rng.normal(scale=100, size=(64, 3)))
    shift = np.array([dx, dy, dz], dtype=float)
    a = resolve(p_o, v_d, p_i, v_i, 200.0, 60.0, 10.0, 70.0).block
    b = resolve(p_o + shift, v_d, p_i + shift, v_i, 200.0, 60.0, 10.0, 70.0).block
    np.testing.assert_array_equal(a, b)
