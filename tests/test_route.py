"""Route following (carrot chasing) and waypoint switching."""

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from uav_aca.services.kernels.route import route_desired_velocity

V = 40.0
LOOK = 200.0
ACC = 20.0

# one vehicle, leg from (0,0,0) north to (0,1000,0), then east to (1000,1000,0)
WPS = np.array([[[0.0, 1000, 0], [1000, 1000, 0]]])


def rdv(pos, vel=(0, V, 0), wps=WPS, n=2, idx=0, start=(0, 0, 0), **kw):
    return route_desired_velocity(pos, vel, wps, n, idx, start, V, LOOK, ACC, **kw)


def test_on_leg_flies_along_leg():
    r = rdv([0, 300, 0])
    np.testing.assert_allclose(r.v_desired, [[0, V, 0]], atol=1e-12)
    assert r.cross_track_m[0] == pytest.approx(0.0)
    assert r.wp_index[0] == 0
    np.testing.assert_array_equal(r.leg_start, [[0, 0, 0]])


def test_off_leg_returns_at_carrot_angle():
    r = rdv([100, 300, 0])  # 100 m right (east) of a northbound leg
    v = r.v_desired[0]
    assert np.linalg.norm(v) == pytest.approx(V)
    assert v[0] < 0 and v[1] > 0  # back toward the leg, still along it
    assert math.atan2(-v[0], v[1]) == pytest.approx(math.atan(100 / LOOK))
    assert r.cross_track_m[0] == pytest.approx(100.0)


def test_off_leg_vertical_cross_track():
    r = rdv([0, 300, 50])
    assert r.cross_track_m[0] == pytest.approx(50.0)
    assert r.v_desired[0, 2] < 0


def test_carrot_clamped_at_waypoint():
    r = rdv([30, 900, 0])  # carrot would be beyond the waypoint -> aim at it
    d = np.array([0, 1000, 0]) - np.array([30, 900, 0])
    np.testing.assert_allclose(r.v_desired[0], V * d / np.linalg.norm(d))


def test_switch_on_acceptance():
    r = rdv([10, 990, 0])  # 14 m from the waypoint, not yet past the plane
    assert r.wp_index[0] == 1
    np.testing.assert_array_equal(r.leg_start[0], [0, 1000, 0])
    # now following the east leg
    assert r.v_desired[0, 0] > 0


def test_switch_on_passing_plane():
    r = rdv([300, 1005, 0])  # far outside acceptance but past the plane y = 1000
    assert r.wp_index[0] == 1
    np.testing.assert_array_equal(r.leg_start[0], [0, 1000, 0])
    # carrot on the east leg at x = 300 + LOOK
    d = np.array([300 + LOOK, 1000, 0]) - np.array([300, 1005, 0])
    np.testing.assert_allclose(r.v_desired[0], V * d / np.linalg.norm(d))
    assert r.cross_track_m[0] == pytest.approx(5.0)


def test_no_switch_before_plane():
    r = rdv([300, 950, 0])
    assert r.wp_index[0] == 0


def test_past_last_waypoint_holds_velocity():
    vel = np.array([3.0, 4.0, 0.0])
    r = rdv([2000, 1000, 0], vel=vel, idx=1, start=(0, 1000, 0))
    assert r.wp_index[0] == 2
    np.testing.assert_allclose(r.v_desired[0], V * vel / 5.0)
    assert r.cross_track_m[0] == 0.0
    # already finished stays finished
    r2 = rdv([0, 0, 0], vel=vel, idx=2, start=(1000, 1000, 0))
    assert r2.wp_index[0] == 2
    np.testing.assert_allclose(r2.v_desired[0], V * vel / 5.0)


def test_no_waypoints_and_zero_velocity():
    r = rdv([0, 0, 0], vel=(0, 0, 10), n=0)
    np.testing.assert_allclose(r.v_desired[0], [0, 0, V])
    r = rdv([0, 0, 0], vel=(0, 0, 0), n=0)
    np.testing.assert_array_equal(r.v_desired[0], [0, 0, 0])


def test_zero_length_leg_skipped():
    wps = np.array([[[0.0, 0, 0], [0, 1000, 0]]])  # first waypoint == leg start
    r = rdv([500, -500, 0], wps=wps, start=(0, 0, 0))  # far from both, before plane 2
    assert r.wp_index[0] == 1
    np.testing.assert_array_equal(r.leg_start[0], [0, 0, 0])


def test_multiple_switches_in_one_call():
    wps = np.array([[[0.0, 100, 0], [0, 200, 0], [0, 300, 0], [500, 300, 0]]])
    r = rdv([0, 305, 0], wps=wps, n=4)
    assert r.wp_index[0] == 3
    np.testing.assert_array_equal(r.leg_start[0], [0, 300, 0])


def test_padding_ignored_and_inputs_untouched():
    wps = np.array([[[0.0, 1000, 0], [np.nan, np.nan, np.nan]]])
    idx = np.array([0])
    start = np.zeros((1, 3))
    r = route_desired_velocity([0, 10, 0], [0, V, 0], wps, np.array([1]), idx, start,
                               V, LOOK, ACC)
    assert np.all(np.isfinite(r.v_desired))
    assert idx[0] == 0 and np.all(start == 0)


def test_bad_inputs_rejected():
    with pytest.raises(ValueError):
        rdv([0, 0, 0], n=3)
    with pytest.raises(ValueError):
        rdv([0, 0, 0], idx=-1)
    with pytest.raises(ValueError):
        route_desired_velocity([0, 0, 0], [0, V, 0], WPS, 2, 0, (0, 0, 0), V, 0.0, ACC)


def _random_routes(seed, n=40, w=5):
    rng = np.random.default_rng(seed)
    pos = rng.normal(0, 800, (n, 3))
    vel = rng.normal(0, 30, (n, 3))
    wps = rng.normal(0, 1500, (n, w, 3))
    nwp = rng.integers(0, w + 1, n)
    idx = np.minimum(rng.integers(0, w + 1, n), nwp)
    start = rng.normal(0, 800, (n, 3))
    wps[3, 1] = wps[3, 0]  # a zero-length leg
    return pos, vel, wps, nwp, idx, start


def test_vectorised_equals_rows():
    pos, vel, wps, nwp, idx, start = _random_routes(99)
    b = route_desired_velocity(pos, vel, wps, nwp, idx, start, V, LOOK, ACC)
    for i in range(pos.shape[0]):
        r = route_desired_velocity(pos[i], vel[i], wps[i:i + 1], nwp[i], idx[i],
                                   start[i], V, LOOK, ACC)
        for x, y in zip(b, r):
            np.testing.assert_array_equal(x[i], y[0])


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2**32 - 1),
       st.lists(st.floats(-1e4, 1e4), min_size=3, max_size=3))
def test_translation_invariance(seed, shift):
    pos, vel, wps, nwp, idx, start = _random_routes(seed)
    s = np.array(shift)
    a = route_desired_velocity(pos, vel, wps, nwp, idx, start, V, LOOK, ACC)
    b = route_desired_velocity(pos + s, vel, wps + s, nwp, idx, start + s, V, LOOK, ACC)
    # switching decisions exactly at a boundary may flip by rounding; compare
    # the rows where both made the same decision (all of them, generically)
    same = a.wp_index == b.wp_index
    assert same.mean() > 0.9
    np.testing.assert_allclose(a.v_desired[same], b.v_desired[same], atol=1e-6)
    np.testing.assert_allclose(a.cross_track_m[same], b.cross_track_m[same], atol=1e-6)
    np.testing.assert_allclose(a.leg_start[same], b.leg_start[same] - s, atol=1e-6)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-1e4, 1e4), min_size=3, max_size=3),
       st.lists(st.floats(-1e3, 1e3), min_size=3, max_size=3),
       st.integers(0, 2**32 - 1), st.floats(0, 100), st.floats(1e-3, 1e4),
       st.floats(0, 1e3))
def test_outputs_finite_speed_cruise(pos, vel, seed, cruise, look, acc):
    rng = np.random.default_rng(seed)
    wps = rng.normal(0, 3000, (1, 4, 3))
    r = route_desired_velocity(pos, vel, wps, 4, 0, rng.normal(0, 3000, 3), cruise,
                               look, acc)
    assert all(np.all(np.isfinite(x)) for x in (r.v_desired, r.leg_start, r.cross_track_m))
    sp = np.linalg.norm(r.v_desired[0])
    if r.wp_index[0] < 4 or np.any(np.array(vel) != 0):
        assert sp == pytest.approx(cruise, abs=1e-9)
    assert r.cross_track_m[0] >= 0.0
    assert 0 <= r.wp_index[0] <= 4


def test_closed_loop_returns_to_leg():
    """Kinematic closed loop (velocity follows v_d exactly): a vehicle starting
    300 m off the leg converges onto it and switches waypoints in order."""
    pos = np.array([[300.0, 0, 0]])
    vel = np.array([[0.0, V, 0]])
    idx, start = 0, np.zeros((1, 3))
    wps = np.array([[[0.0, 3000, 0], [3000, 3000, 0]]])
    xt = []
    for _ in range(120):
        r = route_desired_velocity(pos, vel, wps, 2, idx, start, V, LOOK, ACC)
        vel, idx, start = r.v_desired, r.wp_index, r.leg_start
        xt.append(r.cross_track_m[0])
        pos = pos + vel * 1.0
    assert xt[0] == pytest.approx(300.0)
    assert xt[60] < 5.0
    assert idx[0] == 1
