"""Sensor kernels: polar geometry, scan timing, radar and ADS-B models."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from numba import njit

from uav_aca.services.kernels.philox import normals, poisson, stream_key, uniforms
from uav_aca.services.kernels.sensors import (
    adsb_apply, adsb_draws, adsb_params, adsb_report, polar_from_relative, radar_apply, radar_draws, radar_params,
    radar_doppler_draws, radar_range_rates, radar_scan, relative_from_polar, scan_due,
)

RADAR = dict(
    range_std_m=15.0, azimuth_std_rad=math.radians(0.3), elevation_std_rad=math.radians(0.5),
    fov_azimuth_rad=math.radians(110.0), fov_elevation_rad=math.radians(30.0), max_range_m=8000.0,
    p_detect=1.0, false_alarms_per_scan=0.0,
)
ADSB = dict(position_std_m=10.0, velocity_std_mps=0.5, max_range_m=20000.0)
OWN = np.array([100.0, -200.0, 1000.0])


def at(seed: int, tick: int = 0) -> tuple[int, int, int, int]:
    """A Philox address of the sensor draws (the perception step's is its seed, vehicle and tick)."""
    key0, key1, vehicle = stream_key(seed, "sensor")
    return key0, key1, tick, vehicle


# --------------------------------------------------------------------------
# Polar geometry
# --------------------------------------------------------------------------
@pytest.mark.parametrize(
    "rel, expected",
    [
        ([0.0, 1000.0, 0.0], (1000.0, 0.0, 0.0)),                        # north
        ([1000.0, 0.0, 0.0], (1000.0, math.pi / 2, 0.0)),                # east
        ([-1000.0, 0.0, 0.0], (1000.0, -math.pi / 2, 0.0)),              # west
        ([0.0, -1000.0, 0.0], (1000.0, math.pi, 0.0)),                   # south
        ([-0.0, -1000.0, 0.0], (1000.0, math.pi, 0.0)),                  # south, -0.0 east: +pi
        ([0.0, 0.0, 500.0], (500.0, 0.0, math.pi / 2)),                  # above
        ([0.0, 0.0, -500.0], (500.0, 0.0, -math.pi / 2)),                # below
        ([300.0, 400.0, 0.0], (500.0, math.atan2(3, 4), 0.0)),           # 3-4-5, north-east
        ([0.0, 300.0, 400.0], (500.0, 0.0, math.atan2(4, 3))),           # climbing ahead
        ([0.0, 0.0, 0.0], (0.0, 0.0, 0.0)),                              # zero: no NaN
    ],
)
def test_polar_hand_worked(rel, expected):
    r, az, el = polar_from_relative(rel)
    assert (r.shape, az.shape, el.shape) == ((1,), (1,), (1,))
    assert r[0] == pytest.approx(expected[0], abs=1e-9)
    assert az[0] == pytest.approx(expected[1], abs=1e-12)
    assert el[0] == pytest.approx(expected[2], abs=1e-12)


def test_cartesian_hand_worked_and_broadcast():
    out = relative_from_polar(1000.0, [0.0, math.pi / 2, math.pi, 0.0], [0.0, 0.0, 0.0, math.pi / 2])
    np.testing.assert_allclose(out, [[0, 1000, 0], [1000, 0, 0], [0, -1000, 0], [0, 0, 1000]], atol=1e-9)
    assert relative_from_polar(2.0, 0.0, 0.0).shape == (1, 3)
    with pytest.raises(ValueError, match="incompatible lengths"):
        relative_from_polar([1.0, 2.0], [0.0, 0.0, 0.0], 0.0)
    with pytest.raises(ValueError, match=r"rel: expected shape \(N, 3\)"):
        polar_from_relative([[1.0, 2.0]])


finite = st.floats(-1e5, 1e5, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(finite, finite, finite), min_size=1, max_size=8))
def test_cartesian_polar_cartesian_round_trip(rows):
    rel = np.array(rows)
    back = relative_from_polar(*polar_from_relative(rel))
    scale = np.maximum(np.linalg.norm(rel, axis=1, keepdims=True), 1.0)
    assert np.all(np.abs(back - rel) <= 1e-12 * scale)


@settings(max_examples=300, deadline=None)
@given(
    st.floats(1e-3, 1e5),
    st.floats(-math.pi, math.pi).filter(lambda a: a > -math.pi),
    st.floats(-1.5, 1.5),
)
def test_polar_cartesian_polar_round_trip(r, az, el):
    r2, az2, el2 = polar_from_relative(relative_from_polar(r, az, el))
    assert r2[0] == pytest.approx(r, rel=1e-12)
    assert abs(math.remainder(az2[0] - az, 2 * math.pi)) <= 1e-9
    assert el2[0] == pytest.approx(el, abs=1e-12)
    assert -math.pi < az2[0] <= math.pi


# --------------------------------------------------------------------------
# Scan timing
# --------------------------------------------------------------------------
def test_scan_timing_every_other_tick():
    dt, period = 50_000_000, 100_000_000
    due = [scan_due(k * dt, dt, period) for k in range(200_000)]
    assert due[:6] == [True, False, True, False, True, False]
    assert all(d == (k % 2 == 0) for k, d in enumerate(due))


def test_scan_timing_exact_where_floats_drift():
    # 0.3 / 0.1 is 2.9999999999999996 in floats; the integer rule scans exactly every third tick.
    dt, period = round(0.1 * 1e9), round(0.3 * 1e9)
    assert [k for k in range(30) if scan_due(k * dt, dt, period)] == list(range(0, 30, 3))
    # A period that is not a multiple of the step: one scan per crossing, never drifting.
    dt, period = 30_000_000, 100_000_000
    ticks = [k for k in range(100_000) if scan_due(k * dt, dt, period)]
    assert len(ticks) == (99_999 * dt) // period + 1
    assert all(t * dt // period == n for n, t in enumerate(ticks))     # the n-th scan follows n * period
    assert all(t * dt - n * period < dt for n, t in enumerate(ticks))  # within one step of it
    # A period shorter than the step scans every tick.
    assert all(scan_due(k * 50, 50, 7) for k in range(100))
    with pytest.raises(ValueError, match="positive"):
        scan_due(0, 0, 10)


# --------------------------------------------------------------------------
# Radar
# --------------------------------------------------------------------------
def test_radar_dead_ahead_noise_statistics():
    # Own heading north-east; n identical targets 3 km dead ahead, 1 degree up.
    heading, el, rng0 = math.pi / 4, math.radians(1.0), 3000.0
    n = 20_000
    target = OWN + relative_from_polar(rng0, heading, el)[0]
    scans = [radar_scan(OWN, heading, np.tile(target, (n // 4, 1)), at(7, s), **RADAR)
             for s in range(4)]
    assert all(s.indices.size == n // 4 and not s.false_alarm.any() for s in scans)
    r = np.concatenate([s.range_m for s in scans])
    az = np.concatenate([s.azimuth_rad for s in scans])
    e = np.concatenate([s.elevation_rad for s in scans])
    for values, truth, sigma in ((r, rng0, RADAR["range_std_m"]), (az, heading, RADAR["azimuth_std_rad"]),
                                 (e, el, RADAR["elevation_std_rad"])):
        assert abs(values.mean() - truth) < 5 * sigma / math.sqrt(n)
        assert values.std(ddof=1) == pytest.approx(sigma, rel=0.04)
    # The three errors are independent.
    corr = np.corrcoef([r - rng0, az - heading, e - el])
    assert np.all(np.abs(corr[np.triu_indices(3, 1)]) < 0.05)


def test_radar_noise_free_measures_truth():
    heading = -2.0
    rel = relative_from_polar([500.0, 7000.0], [heading + 0.5, heading - 1.5], [0.2, -0.4])
    quiet = dict(RADAR, range_std_m=0.0, azimuth_std_rad=0.0, elevation_std_rad=0.0)
    scan = radar_scan(OWN, heading, OWN + rel, at(1), **quiet)
    np.testing.assert_array_equal(scan.indices, [0, 1])
    np.testing.assert_allclose(scan.range_m, [500.0, 7000.0], rtol=1e-12)
    np.testing.assert_allclose(scan.azimuth_rad, [heading + 0.5, heading - 1.5 + 2 * math.pi], atol=1e-12)
    np.testing.assert_allclose(scan.elevation_rad, [0.2, -0.4], atol=1e-12)


def test_radar_outside_fov_or_range_never_detected():
    heading = 0.3
    fov_a, fov_e, rmax = RADAR["fov_azimuth_rad"], RADAR["fov_elevation_rad"], RADAR["max_range_m"]
    rel = relative_from_polar(
        [2000.0, 2000.0, 2000.0, 2000.0, rmax + 1.0, 1e9, 2000.0],
        [heading + math.pi, heading + fov_a + 0.01, heading - fov_a - 0.01, heading, heading, heading, heading],
        [0.0, 0.0, 0.0, fov_e + 0.01, 0.0, 0.0, -fov_e - 0.01],
    )
    inside = OWN + relative_from_polar(rmax - 1.0, heading + fov_a - 0.01, fov_e - 0.01)
    targets = np.vstack([rel + OWN, inside])
    for seed in range(200):
        scan = radar_scan(OWN, heading, targets, at(seed), **RADAR)
        np.testing.assert_array_equal(scan.indices, [targets.shape[0] - 1])


def test_radar_detection_probability():
    target = OWN + np.array([0.0, 1000.0, 0.0])
    scan = radar_scan(OWN, 0.0, np.tile(target, (20_000, 1)), at(3),
                      **dict(RADAR, p_detect=0.95))
    assert scan.indices.size / 20_000 == pytest.approx(0.95, abs=5 * math.sqrt(0.95 * 0.05 / 20_000))
    none = radar_scan(OWN, 0.0, np.tile(target, (100, 1)), at(3), **dict(RADAR, p_detect=0.0))
    assert none.indices.size == 0


@pytest.mark.parametrize("mean, scans", [(0.05, 20_000), (3.0, 2_000)])
def test_radar_false_alarm_count_and_volume(mean, scans):
    heading = 2.5
    params = dict(RADAR, false_alarms_per_scan=mean)
    counts, r, off, el = [], [], [], []
    for s in range(scans):
        scan = radar_scan(OWN, heading, np.empty((0, 3)), at(5, s), **params)
        assert scan.false_alarm.all() and scan.indices.size == 0
        counts.append(scan.range_m.size)
        r.append(scan.range_m)
        off.append(np.remainder(scan.azimuth_rad - heading + math.pi, 2 * math.pi) - math.pi)
        el.append(scan.elevation_rad)
    counts = np.array(counts)
    assert counts.mean() == pytest.approx(mean, abs=5 * math.sqrt(mean / scans))
    assert counts.var() == pytest.approx(mean, rel=0.25)  # Poisson: variance = mean
    r, off, el = np.concatenate(r), np.concatenate(off), np.concatenate(el)
    fov_a, fov_e, rmax = params["fov_azimuth_rad"], params["fov_elevation_rad"], params["max_range_m"]
    assert np.all((r >= 0) & (r <= rmax) & (np.abs(off) <= fov_a + 1e-12) & (np.abs(el) <= fov_e + 1e-12))
    if r.size > 1000:  # uniform in the volume: (r/R)^3, az and sin(el) uniform
        m = r.size
        assert np.mean((r / rmax) ** 3) == pytest.approx(0.5, abs=5 * math.sqrt(1 / 12 / m))
        assert np.mean(off) == pytest.approx(0.0, abs=5 * fov_a / math.sqrt(3 * m))
        assert np.var(off) == pytest.approx(fov_a**2 / 3, rel=0.05)
        a2 = math.sin(fov_e) ** 2  # sin(el) uniform in +-a: var a^2/3, var of its square 4 a^4 / 45
        assert np.var(np.sin(el)) == pytest.approx(a2 / 3, abs=5 * math.sqrt(4 * a2 * a2 / 45 / m))


def test_radar_draws_fixed_by_inputs_only():
    """Same generator, same scan; moving a target out of view leaves every other measurement as it was."""
    rel = relative_from_polar([1000.0, 2000.0, 3000.0], [0.1, -0.2, 0.3], [0.0, 0.05, -0.05])
    params = dict(RADAR, p_detect=0.7, false_alarms_per_scan=2.0)
    # The first tick whose scan sees all three targets and some false alarms.
    tick = next(t for t in range(1000) if (s := radar_scan(OWN, 0.0, OWN + rel, at(6, t), **params)).indices.size == 3
                and s.false_alarm.any())
    a = radar_scan(OWN, 0.0, OWN + rel, at(6, tick), **params)
    b = radar_scan(OWN, 0.0, OWN + rel, at(6, tick), **params)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(a.indices, [0, 1, 2])
    moved = rel.copy()
    moved[1] = [0.0, -2000.0, 0.0]  # behind
    c = radar_scan(OWN, 0.0, OWN + moved, at(6, tick), **params)
    np.testing.assert_array_equal(c.indices, [0, 2])
    keep = np.ones(a.range_m.size, dtype=bool)  # a's detections without target 1
    keep[1] = False
    for field in ("range_m", "azimuth_rad", "elevation_rad", "false_alarm"):
        np.testing.assert_array_equal(getattr(c, field), getattr(a, field)[keep])
    d = radar_scan(OWN, 0.0, OWN + rel, at(7, tick), **params)
    assert not np.array_equal(d.range_m[:1], a.range_m[:1])


def test_radar_rejects_bad_parameters():
    tg = np.array([[0.0, 100.0, 0.0]])
    address = at(0)
    for name, value in [("p_detect", 1.5), ("range_std_m", -1.0), ("fov_azimuth_rad", 4.0),
                        ("fov_elevation_rad", 0.0), ("max_range_m", math.inf), ("false_alarms_per_scan", math.nan)]:
        with pytest.raises(ValueError, match=name):
            radar_scan(OWN, 0.0, tg, address, **dict(RADAR, **{name: value}))
    with pytest.raises(ValueError, match="own_heading_rad"):
        radar_scan(OWN, math.nan, tg, address, **RADAR)
    with pytest.raises(ValueError, match="own_pos"):
        radar_scan(np.zeros((2, 3)), 0.0, tg, address, **RADAR)


# --------------------------------------------------------------------------
# ADS-B
# --------------------------------------------------------------------------
def test_adsb_range_and_noise():
    n = 10_000
    pos = np.vstack([np.tile(OWN + [15_000.0, 0.0, 0.0], (n, 1)), OWN + [0.0, 20_001.0, 0.0],
                     OWN + [0.0, 0.0, -25_000.0]])
    vel = np.tile([30.0, -5.0, 1.0], (n + 2, 1))
    rep = adsb_report(pos, vel, OWN, at(9), **ADSB)
    np.testing.assert_array_equal(rep.indices, np.arange(n))  # the two beyond 20 km are not heard
    for values, truth, sigma in ((rep.position, pos[:n], ADSB["position_std_m"]),
                                 (rep.velocity, vel[:n], ADSB["velocity_std_mps"])):
        err = values - truth
        assert np.all(np.abs(err.mean(axis=0)) < 5 * sigma / math.sqrt(n))
        np.testing.assert_allclose(err.std(axis=0, ddof=1), sigma, rtol=0.05)
    exact = adsb_report(pos, vel, OWN, at(9),
                        **dict(ADSB, position_std_m=0.0, velocity_std_mps=0.0, max_range_m=20_001.0))
    np.testing.assert_array_equal(exact.indices, np.arange(n + 1))
    np.testing.assert_array_equal(exact.position, pos[: n + 1])
    np.testing.assert_array_equal(exact.velocity, vel[: n + 1])


def test_adsb_reproducible_and_checked():
    pos, vel = np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]), np.zeros((2, 3))
    a = adsb_report(pos, vel, OWN, at(1), **ADSB)
    b = adsb_report(pos, vel, OWN, at(1), **ADSB)
    c = adsb_report(pos, vel, OWN, at(2), **ADSB)
    np.testing.assert_array_equal(a.position, b.position)
    assert not np.array_equal(a.position, c.position)
    with pytest.raises(ValueError, match="targets_vel"):
        adsb_report(pos, vel[:1], OWN, at(1), **ADSB)
    with pytest.raises(ValueError, match="position_std_m"):
        adsb_report(pos, vel, OWN, at(1), **dict(ADSB, position_std_m=-1.0))


# --------------------------------------------------------------------------
# Draws + apply: what a compiled campaign calls
# --------------------------------------------------------------------------
NOISY = dict(RADAR, p_detect=0.7, false_alarms_per_scan=3.0)


def test_radar_draws_are_the_documented_philox_streams():
    prm = radar_params(**NOISY)
    address = at(3, 1)
    draws = radar_draws(address, 4, prm)
    u, z = np.empty(4), np.empty(12)
    uniforms(*address[:3], address[3], 0, u)
    normals(*address[:3], address[3], 1, z)
    np.testing.assert_array_equal(draws.detect_u, u)
    np.testing.assert_array_equal(draws.noise, z.reshape(4, 3))
    count = poisson(*address, 2, 3.0)
    fa = np.empty(3 * count)
    uniforms(*address, 3, fa)
    fa = fa.reshape(count, 3)
    assert draws.false_alarms.shape == (count, 3) and count > 0
    fov_a, fov_e, r_max = NOISY["fov_azimuth_rad"], NOISY["fov_elevation_rad"], NOISY["max_range_m"]
    np.testing.assert_allclose(draws.false_alarms[:, 0], fov_a * (2 * fa[:, 0] - 1), rtol=1e-15)
    np.testing.assert_allclose(np.sin(draws.false_alarms[:, 1]), math.sin(fov_e) * (2 * fa[:, 1] - 1), rtol=1e-12)
    np.testing.assert_allclose(draws.false_alarms[:, 2], r_max * fa[:, 2] ** (1 / 3), rtol=1e-14)
    with pytest.raises(ValueError, match="p_detect"):
        radar_params(**dict(NOISY, p_detect=2.0))


def apply_radar(own, heading, targets, draws, prm):
    size = targets.shape[0] + draws.false_alarms.shape[0]
    out = np.empty(size), np.empty(size), np.empty(size), np.full(size, -7, dtype=np.int64)
    count = radar_apply(own, heading, targets, *draws, prm, *out)
    return count, out


def test_radar_apply_is_the_scan_sorted_by_measured_range():
    prm = radar_params(**NOISY)
    for seed in range(200):
        geo = np.random.default_rng([9, seed])
        heading, targets = geo.uniform(-4, 4), OWN + geo.normal(0, 3000, (int(geo.integers(0, 6)), 3))
        scan = radar_scan(OWN, heading, targets, at(seed), **NOISY)
        count, (r, az, el, target) = apply_radar(OWN, heading, targets,
                                                 radar_draws(at(seed), targets.shape[0], prm), prm)
        order = np.argsort(scan.range_m, kind="stable")
        assert count == scan.range_m.size
        np.testing.assert_array_equal(r[:count], scan.range_m[order])
        np.testing.assert_array_equal(az[:count], scan.azimuth_rad[order])
        np.testing.assert_array_equal(el[:count], scan.elevation_rad[order])
        rows = np.concatenate([scan.indices, np.full(scan.false_alarm.sum(), -1)])
        np.testing.assert_array_equal(target[:count], rows[order])  # the detected target's row, -1: false alarm
        assert np.all(target[count:] == -7)  # nothing written past the count


@njit
def _scan_compiled(own, heading, targets, u, noise, fa, prm, out_r, out_az, out_el, out_t):
    return radar_apply(own, heading, targets, u, noise, fa, prm, out_r, out_az, out_el, out_t)


@njit
def _adsb_compiled(own, tp, tv, zp, zv, prm, out_t, out_p, out_v):
    return adsb_apply(own, tp, tv, zp, zv, prm, out_t, out_p, out_v)


def test_apply_kernels_are_callable_from_njit_code():
    prm = radar_params(**NOISY)
    targets = OWN + relative_from_polar([1000.0, 2000.0], [0.1, -0.3], [0.0, 0.1])
    draws = radar_draws(at(2), 2, prm)
    count, expected = apply_radar(OWN, 0.0, targets, draws, prm)
    out = [np.empty_like(x) for x in expected]
    assert _scan_compiled(OWN, 0.0, targets, *draws, prm, *out) == count
    for x, y in zip(out, expected):
        np.testing.assert_array_equal(x[:count], y[:count])
    vel = np.ones((2, 3))
    aprm = adsb_params(**ADSB)
    z = adsb_draws(at(3), 2)
    t, p, v = np.empty(2, dtype=np.int64), np.empty((2, 3)), np.empty((2, 3))
    assert _adsb_compiled(OWN, targets, vel, *z, aprm, t, p, v) == 2
    rep = adsb_report(targets, vel, OWN, at(3), **ADSB)
    np.testing.assert_array_equal(p, rep.position)
    np.testing.assert_array_equal(v, rep.velocity)


def test_adsb_drops_reports_that_overflow():
    big = float(np.finfo(np.float64).max)
    pos = np.array([[big, 0.0, 0.0], [OWN[0], OWN[1] + 500.0, OWN[2]]])
    params = dict(ADSB, position_std_m=1e300, max_range_m=big)  # at the largest float, any positive error overflows
    reports = [adsb_report(pos, np.zeros((2, 3)), [0.0, 0.0, 0.0], at(s), **params)
               for s in range(40)]
    kept = [r.indices.tolist() for r in reports]
    assert [1] in kept and [0, 1] in kept and all(k in ([1], [0, 1]) for k in kept)
    assert all(np.isfinite(r.position).all() for r in reports)


def test_radar_range_rates_hand_worked_and_drawn_from_their_own_streams():
    """The range rate of a detection is r̂ · (v_k − v_o) plus its noise; false alarms take theirs in order."""
    own, own_v = np.zeros(3), np.array([40.0, 0.0, 0.0])
    targets = np.array([[3000.0, 0.0, 0.0], [0.0, 4000.0, 0.0], [0.0, 0.0, 0.0]])
    target_v = np.array([[-60.0, 5.0, 0.0], [0.0, 10.0, 3.0], [1.0, 1.0, 1.0]])
    who = np.array([1, -1, 0, 2, -1], dtype=np.int64)
    out = np.empty(5)
    noise, false_rates = np.array([0.5, -2.0, 7.0]), np.array([11.0, -12.0])
    radar_range_rates(own, own_v, targets, target_v, who, 5, noise, false_rates, 0.0, out)
    assert out.tolist() == [10.0, 11.0, -100.0, 0.0, -12.0]  # (a target at the observer: 0)
    radar_range_rates(own, own_v, targets, target_v, who, 5, noise, false_rates, 2.0, out)
    assert out.tolist() == [10.0 - 4.0, 11.0, -100.0 + 1.0, 14.0, -12.0]
    a = at(9, 3)
    n_draw, fa = radar_doppler_draws(*a, 4000, 4000)
    assert np.array_equal(radar_doppler_draws(*a, 4000, 4000)[0], n_draw)  # addressed, not stateful
    assert abs(n_draw.mean()) < 0.05 and abs(n_draw.std() - 1.0) < 0.05
    assert np.abs(fa).max() <= 250.0 and abs(fa.mean()) < 10.0 and fa.std() == pytest.approx(250 / 3**0.5, rel=0.05)
    # New streams: the scan's other draws are what they were (the measurement normals are another stream).
    draws = radar_draws(a, 4000, radar_params(**NOISY))
    assert not np.array_equal(draws.noise[:, 0], n_draw)
