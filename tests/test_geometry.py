"""Conflict prediction kernels: hand-worked cases and properties."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uav_aca.services.kernels.geometry import detect, in_collision_cone

coord = st.floats(-5000, 5000, allow_nan=False, allow_infinity=False)
# Below 1e-100 m/s a speed counts as rest: its square underflows, and no finite look-ahead tells it apart.
speed = st.floats(-80, 80, allow_nan=False, allow_infinity=False).map(lambda x: 0.0 if abs(x) < 1e-100 else x)
vec = st.tuples(coord, coord, coord)
vel = st.tuples(speed, speed, speed)


def one(det):
    return (bool(det.conflict[0]), float(det.t_cpa_s[0]), float(det.d_cpa_m[0]),
            float(det.t_in_s[0]), float(det.t_out_s[0]))


def test_head_on_hand_worked():
    # r = (4000, 0, 0), u = (80, 0, 0): CPA at 50 s, 0 m; LoS (4000 -/+ 150) / 80.
    c, t_cpa, d_cpa, t_in, t_out = one(detect([0, 0, 0], [40, 0, 0], [4000, 0, 0], [-40, 0, 0], 150.0, 60.0))
    assert c and t_cpa == 50.0 and d_cpa == 0.0
    assert t_in == pytest.approx(3850 / 80, abs=1e-12)
    assert t_out == pytest.approx(4150 / 80, abs=1e-12)


def test_offset_pass_hand_worked():
    # 30 m lateral and 10 m vertical offset: d_cpa = sqrt(1000) at t = 50 s.
    c, t_cpa, d_cpa, t_in, t_out = one(detect([0, 0, 1000], [40, 0, 0], [4000, 30, 1010], [-40, 0, 0], 150.0, 60.0))
    assert c and t_cpa == 50.0
    assert d_cpa == pytest.approx(math.sqrt(1000.0), rel=1e-15)
    half = math.sqrt(150.0**2 - 1000.0) / 80.0
    assert t_in == pytest.approx(50 - half, rel=1e-14) and t_out == pytest.approx(50 + half, rel=1e-14)


def test_lookahead_truncates():
    # The same encounter, look-ahead 30 s: CPA clamped to T, no conflict yet.
    c, t_cpa, d_cpa, t_in, _ = one(detect([0, 0, 0], [40, 0, 0], [4000, 0, 0], [-40, 0, 0], 150.0, 30.0))
    assert not c and t_cpa == 30.0 and d_cpa == pytest.approx(4000 - 80 * 30) and math.isnan(t_in)


def test_interval_clipped_to_lookahead():
    c, _, _, t_in, t_out = one(detect([0, 0, 0], [40, 0, 0], [4000, 0, 0], [-40, 0, 0], 150.0, 50.0))
    assert c and t_in == pytest.approx(48.125) and t_out == 50.0


def test_diverging():
    c, t_cpa, d_cpa, *_ = one(detect([0, 0, 0], [-10, 0, 0], [1000, 0, 0], [0, 0, 0], 150.0, 60.0))
    assert not c and t_cpa == 0.0 and d_cpa == 1000.0


def test_zero_relative_velocity():
    c, t_cpa, d_cpa, *_ = one(detect([0, 0, 0], [30, 5, 1], [400, 0, 0], [30, 5, 1], 150.0, 60.0))
    assert not c and t_cpa == 0.0 and d_cpa == 400.0


def test_zero_relative_velocity_inside_is_conflict_for_whole_horizon():
    c, _, _, t_in, t_out = one(detect([0, 0, 0], [30, 0, 0], [100, 0, 0], [30, 0, 0], 150.0, 60.0))
    assert c and t_in == 0.0 and t_out == 60.0


def test_already_inside():
    c, _, _, t_in, t_out = one(detect([0, 0, 0], [10, 0, 0], [100, 0, 0], [0, 0, 0], 150.0, 60.0))
    assert c and t_in == 0.0 and t_out == pytest.approx(25.0)


def test_purely_vertical():
    # Intruder 500 m above, closing at 20 m/s vertically.
    c, t_cpa, d_cpa, t_in, t_out = one(detect([0, 0, 0], [40, 0, 0], [0, 0, 500], [40, 0, -20], 150.0, 60.0))
    assert c and t_cpa == 25.0 and d_cpa == 0.0 and t_in == 17.5 and t_out == 32.5


def test_cylinder_excludes_pass_above_the_half_height():
    args = ([0, 0, 0], [40, 0, 0], [4000, 0, 100], [-40, 0, 0], 150.0, 60.0)
    assert detect(*args).conflict[0]  # sphere: 100 m < 150 m
    assert not detect(*args, half_height_m=30.0).conflict[0]


def test_cylinder_vertical_interval():
    # Horizontally coincident, climbing into an intruder 300 m above: |300 - 10 t| < 30.
    c, _, _, t_in, t_out = one(detect([0, 0, 0], [0, 0, 10], [0, 0, 300], [0, 0, 0], 150.0, 60.0, 30.0))
    assert c and t_in == pytest.approx(27.0) and t_out == pytest.approx(33.0)


def test_cylinder_horizontal_and_vertical_must_overlap():
    # Horizontal LoS during (48.1, 51.9) s, vertical only during (0, 3) s: no conflict.
    det = detect([0, 0, 0], [40, 0, -10], [4000, 0, 0], [-40, 0, 0], 150.0, 60.0, 30.0)
    assert not det.conflict[0]


def test_theorem_1_hand_worked():
    # Half-angle asin(150/4000); a lateral miss of 149 m is inside, 151 m outside.
    inside = in_collision_cone([0, 0, 0], [80, 149 / 50, 0], [4000, 0, 0], [0, 0, 0], 150.0)
    outside = in_collision_cone([0, 0, 0], [80, 151 / 50 * 1.001, 0], [4000, 0, 0], [0, 0, 0], 150.0)
    assert inside[0] and not outside[0]


@settings(max_examples=300, deadline=None)
@given(vec, vel, vec, vel, st.floats(10, 500), st.floats(1, 200))
def test_prop3_conflict_iff_separation_drops_below_s(p_o, v_o, p_i, v_i, sep, horizon):
    det = detect(p_o, v_o, p_i, v_i, sep, horizon)
    d_cpa = det.d_cpa_m[0]
    if abs(d_cpa - sep) < 1e-6 * sep:
        return  # on the boundary the strict inequality is decided by rounding
    r = np.subtract(p_i, p_o)
    u = np.subtract(v_o, v_i)
    t = np.linspace(0.0, horizon, 20001)
    d = np.linalg.norm(r[None, :] - t[:, None] * u[None, :], axis=1)
    assert det.conflict[0] == (d_cpa < sep)
    assert d.min() >= d_cpa - 1e-7 * max(1.0, d_cpa)
    if det.conflict[0]:
        t_in, t_out = det.t_in_s[0], det.t_out_s[0]
        assert 0.0 <= t_in <= det.t_cpa_s[0] + 1e-9 <= t_out + 2e-9 <= horizon + 3e-9
        for tb in (t_in, t_out):
            if 0.0 < tb < horizon:
                assert np.linalg.norm(r - tb * u) == pytest.approx(sep, rel=1e-6)


@settings(max_examples=200, deadline=None)
@given(vec, vel, vec, vel, st.floats(10, 500))
def test_theorem_1_matches_unbounded_detection(p_o, v_o, p_i, v_i, sep):
    cone = in_collision_cone(p_o, v_o, p_i, v_i, sep)[0]
    det = detect(p_o, v_o, p_i, v_i, sep, np.inf)
    if abs(det.d_cpa_m[0] - sep) > 1e-6 * sep:
        assert cone == det.conflict[0]


def random_pairs(n, seed):
    rng = np.random.default_rng(seed)
    return (rng.uniform(-5e3, 5e3, (n, 3)), rng.uniform(-60, 60, (n, 3)),
            rng.uniform(-5e3, 5e3, (n, 3)), rng.uniform(-60, 60, (n, 3)))


@pytest.mark.parametrize("half_height", [np.inf, 40.0])
def test_vectorised_equals_scalar(half_height):
    p_o, v_o, p_i, v_i = random_pairs(300, 1)
    sep = np.linspace(50, 400, 300)
    batch = detect(p_o, v_o, p_i, v_i, sep, 60.0, half_height).block
    for k in range(300):
        row = detect(p_o[k], v_o[k], p_i[k], v_i[k], sep[k], 60.0, half_height).block[0]
        np.testing.assert_array_equal(batch[k], row)


@settings(max_examples=100, deadline=None)
@given(st.integers(-2**30, 2**30), st.integers(-2**30, 2**30), st.integers(-2**20, 2**20))
def test_translation_invariance_exact(dx, dy, dz):
    # Integer positions and shifts: the subtraction r = p_i - p_o is exact, so results are bitwise equal.
    p_o, v_o, p_i, v_i = (np.round(a) for a in random_pairs(64, 2))
    shift = np.array([dx, dy, dz], dtype=float)
    a = detect(p_o, v_o, p_i, v_i, 150.0, 60.0).block
    b = detect(p_o + shift, v_o, p_i + shift, v_i, 150.0, 60.0).block
    np.testing.assert_array_equal(a, b)


def test_shapes_are_checked():
    with pytest.raises(ValueError, match="p_intruder"):
        detect(np.zeros((2, 3)), np.zeros((2, 3)), np.zeros((3, 3)), np.zeros((2, 3)), 150.0, 60.0)
    with pytest.raises(ValueError, match="separation_m"):
        detect(np.zeros((2, 3)), np.zeros((2, 3)), np.zeros((2, 3)), np.zeros((2, 3)), [1.0, 2.0, 3.0], 60.0)
