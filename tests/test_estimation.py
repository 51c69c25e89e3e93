"""The estimation step: confirmation, radar tracking, association, coasting, robustness."""

import math

import msgspec
import numpy as np
import pytest

from uav_aca.schemas import Adsb, Detection, Detections, Header, load_scenario
from uav_aca.services.estimation import step as est

CONFIG = est.EstimationConfig(vehicle="own")
SECOND = 10**9


def msg(stamp_ns, detections, observer=(0.0, 0.0, 0.0), scan=True, vehicle="own"):
    extra = {} if observer is None else {"observer_position": [float(v) for v in observer]}
    return Detections(header=Header(stamp_ns=stamp_ns, seq=0, source="test"), vehicle=vehicle,
                      detections=detections, scan=scan, **extra)


def perfect(target_id, p, v):
    return Detection(sensor="perfect", target_id=target_id, position=[float(a) for a in p],
                     velocity=[float(a) for a in v])


def radar(p, o, rng, range_std=10.0, angle_std=0.002):
    e, n, u = np.subtract(p, o)
    r = math.sqrt(e * e + n * n + u * u) + rng.normal() * range_std
    az = math.atan2(e, n) + rng.normal() * angle_std
    az = (az + math.pi) % (2 * math.pi) - math.pi
    el = math.atan2(u, math.hypot(e, n)) + rng.normal() * angle_std
    return Detection(sensor="radar", range_m=r, azimuth_rad=az, elevation_rad=el,
                     range_std_m=range_std, angle_std_rad=angle_std)


def run(messages, config=CONFIG, state=None):
    state = state or est.EstimationState()
    outs = []
    for m in messages:
        state, out = est.step(state, m, config)
        outs.append(out)
    return state, outs


def by_id(tracks):
    return {t.track_id: t for t in tracks.tracks}


def assert_finite(tracks):
    for t in tracks.tracks:
        assert all(math.isfinite(v) for v in t.position + t.velocity + t.covariance)


def test_perfect_target_is_confirmed_after_m_scans_and_equals_truth():
    p0, v = np.array([2000.0, -500.0, 1000.0]), np.array([-40.0, 10.0, 1.5])
    messages = [msg(k * SECOND // 10, [perfect("intruder", p0 + v * k / 10, v)]) for k in range(50)]
    _, outs = run(messages)
    assert [len(o.tracks) for o in outs[:3]] == [0, 0, 1]  # confirm_m = 3 scans
    for k, out in enumerate(outs[2:], start=2):
        (t,) = out.tracks
        assert t.track_id == "intruder" and t.status == "confirmed" and t.hits == k + 1
        assert out.header.stamp_ns == k * SECOND // 10 and out.header.source == "estimation"
        assert out.header.seq == k and out.vehicle == "own"
        assert np.linalg.norm(np.subtract(t.position, p0 + v * k / 10)) < 1e-3
        assert np.linalg.norm(np.subtract(t.velocity, v)) < 1e-3
        P = np.reshape(t.covariance, (6, 6))
        assert np.array_equal(P, P.T) and np.linalg.eigvalsh(P).min() > 0


def radar_run(seed, n_scans=60, observer_v=(30.0, 0.0, 0.0), shuffle=False, targets=None, clutter=0):
    """A moving observer's 1 Hz radar on constant-velocity targets; returns truth and outputs."""
    rng = np.random.default_rng(seed)
    targets = targets or [(np.array([4000.0, 3000.0, 1200.0]), np.array([-35.0, -10.0, 0.0]))]
    o0, ov = np.array([0.0, 0.0, 1000.0]), np.array(observer_v)
    messages = []
    for k in range(n_scans):
        t = float(k)
        o = o0 + ov * t
        dets = [radar(p + v * t, o, rng) for p, v in targets]
        for _ in range(clutter):
            dets.append(radar(o + rng.uniform([-8000, -8000, -1000], [8000, 8000, 1000]), o, rng))
        if shuffle:
            dets = [dets[i] for i in rng.permutation(len(dets))]
        messages.append(msg(k * SECOND, dets, observer=o))
    return targets, run(messages)


def test_radar_target_gives_a_confirmed_track_within_a_few_sigmas():
    targets, (state, outs) = radar_run(seed=1)
    (p0, v), t_end = targets[0], 59.0
    assert [len(o.tracks) for o in outs[:3]] == [0, 0, 1]
    (t,) = outs[-1].tracks
    assert t.track_id == "T1" and t.status == "confirmed" and t.hits == 60
    P = np.reshape(t.covariance, (6, 6))
    e = np.subtract(t.position, p0 + v * t_end)
    assert e @ np.linalg.solve(P[:3, :3], e) < 16.27  # chi2(3) at 99.9 %
    assert np.linalg.norm(e) < 3 * math.sqrt(np.trace(P[:3, :3]))
    ev = np.subtract(t.velocity, v)
    assert ev @ np.linalg.solve(P[3:, 3:], ev) < 16.27
    assert np.linalg.norm(ev) < 3.0
    assert state.rejected == 0 and len(state.tracks) == 1


def test_crossing_targets_keep_their_ids():
    # A flies east, B crosses its path at 11.5 deg, 20 m lower, both at (0, 5000) at t = 50 s:
    # within 30 m of each other (radar noise ~5 m per axis) for 5 scans. Order shuffled.
    a = (np.array([-2000.0, 5000.0, 1200.0]), np.array([40.0, 0.0, 0.0]))
    vb = 40.0 * np.array([math.cos(0.2), math.sin(0.2), 0.0])
    b = (np.array([0.0, 5000.0, 1180.0]) - 50.0 * vb, vb)
    rng = np.random.default_rng(7)
    o = np.array([0.0, 0.0, 1000.0])
    messages = []
    for k in range(90):
        dets = [radar(p + v * k, o, rng, range_std=5.0, angle_std=0.001) for p, v in (a, b)]
        if rng.random() < 0.5:
            dets.reverse()
        messages.append(msg(k * SECOND, dets, observer=o))
    _, outs = run(messages)
    first = by_id(outs[5])
    assert len(first) == 2
    ida = min(first, key=lambda i: np.linalg.norm(np.subtract(first[i].position, a[0] + 5 * a[1])))
    idb = next(i for i in first if i != ida)
    close = 0
    for k, out in enumerate(outs[5:], start=5):
        tr = by_id(out)
        assert set(tr) == {ida, idb}
        assert np.linalg.norm(np.subtract(tr[ida].position, a[0] + k * a[1])) < 25.0
        assert np.linalg.norm(np.subtract(tr[idb].position, b[0] + k * b[1])) < 25.0
        close += np.linalg.norm(a[0] + k * a[1] - b[0] - k * b[1]) < 30.0
    assert close == 5


def test_missing_target_coasts_then_is_deleted_and_non_scans_count_no_miss():
    p0, v = np.array([1000.0, 1000.0, 1000.0]), np.array([20.0, 0.0, 0.0])
    messages = [msg(k * SECOND, [perfect("x", p0 + v * k, v)]) for k in range(5)]
    state, outs = run(messages)
    assert outs[-1].tracks[0].status == "confirmed"
    stamp = 4 * SECOND
    for miss in range(1, 10):
        # a non-scan tick in between: predicted, no miss counted
        stamp += SECOND // 2
        state, out = est.step(state, msg(stamp, [], scan=False), CONFIG)
        assert out.tracks[0].misses == miss - 1
        stamp += SECOND // 2
        state, out = est.step(state, msg(stamp, []), CONFIG)
        (t,) = out.tracks
        assert t.status == "coasting" and t.misses == miss
        np.testing.assert_allclose(t.position, p0 + v * stamp / SECOND, atol=1e-6)
        assert np.trace(np.reshape(t.covariance, (6, 6))[:3, :3]) > 3 * 0.01**2
    # the target comes back once: confirmed again
    stamp += SECOND
    state, out = est.step(state, msg(stamp, [perfect("x", p0 + v * stamp / SECOND, v)]), CONFIG)
    assert out.tracks[0].status == "confirmed" and out.tracks[0].misses == 0
    for miss in range(1, CONFIG.delete_coasting_misses + 1):
        stamp += SECOND
        state, out = est.step(state, msg(stamp, []), CONFIG)
        assert len(out.tracks) == (1 if miss < CONFIG.delete_coasting_misses else 0)
    assert state.tracks == []


def test_tentative_tracks_die_unpublished():
    # two scans then gone: never confirmed, deleted after 3 misses
    messages = [msg(k * SECOND, [perfect("x", [100.0 * k, 0, 0], [100.0, 0, 0])]) for k in range(2)]
    messages += [msg((2 + k) * SECOND, []) for k in range(3)]
    state, outs = run(messages)
    assert all(o.tracks == [] for o in outs)
    assert [t.status for t in run(messages[:4])[0].tracks] == ["tentative"]
    assert state.tracks == []


def test_false_alarms_do_not_become_confirmed_tracks():
    targets, (state, outs) = radar_run(seed=3, n_scans=80, clutter=3, shuffle=True)
    (p0, v), = targets
    for k, out in enumerate(outs[2:], start=2):
        (t,) = out.tracks  # the one real target, nothing from the 240 false alarms
        assert np.linalg.norm(np.subtract(t.position, p0 + v * k)) < 100.0
    assert len(state.tracks) <= 1 + 3 * CONFIG.confirm_n  # tentative ones die within N scans
    assert state.next_id > 100  # false alarms did start (and lose) tentative tracks


def test_radar_of_an_identified_aircraft_updates_its_track():
    rng = np.random.default_rng(5)
    p0, v = np.array([3000.0, 2000.0, 1100.0]), np.array([-30.0, 0.0, 0.0])
    o = np.array([0.0, 0.0, 1000.0])
    messages = []
    for k in range(20):
        p = p0 + v * k
        adsb = Detection(sensor="adsb", target_id="n123", position=(p + rng.normal(size=3) * 5).tolist(),
                         velocity=(v + rng.normal(size=3) * 0.5).tolist(), position_std_m=5.0,
                         velocity_std_mps=0.5)
        messages.append(msg(k * SECOND, [radar(p, o, rng), adsb], observer=o))
    state, outs = run(messages)
    assert [t.track_id for t in outs[-1].tracks] == ["n123"]
    assert [t.track_id for t in state.tracks] == ["n123"]
    assert state.next_id == 1


def test_determinism_and_no_mutation():
    enc = msgspec.json.encode
    _, (s1, o1) = radar_run(seed=11, n_scans=30, clutter=2, shuffle=True)
    _, (s2, o2) = radar_run(seed=11, n_scans=30, clutter=2, shuffle=True)
    assert [enc(o) for o in o1] == [enc(o) for o in o2] and enc(s1) == enc(s2)
    _, (s3, o3) = radar_run(seed=12, n_scans=30, clutter=2, shuffle=True)
    assert [enc(o) for o in o1] != [enc(o) for o in o3]
    # the step never modifies its input state
    before = enc(s1)
    rng = np.random.default_rng(0)
    est.step(s1, msg(31 * SECOND, [radar([2000.0, 2000.0, 1200.0], [900.0, 0.0, 1000.0], rng)],
                     observer=[900.0, 0.0, 1000.0]), CONFIG)
    assert enc(s1) == before
    # the state survives an encode/decode round trip (it can be recorded)
    assert msgspec.json.decode(before, type=est.EstimationState) == s1


def test_bad_detections_are_rejected_and_counted():
    nan, inf = math.nan, math.inf
    good = perfect("x", [100.0, 0.0, 0.0], [10.0, 0.0, 0.0])
    bad = [
        Detection(sensor="radar", range_m=nan, azimuth_rad=0.1, elevation_rad=0.0),
        Detection(sensor="radar", range_m=1000.0, azimuth_rad=inf, elevation_rad=0.0),
        Detection(sensor="radar", range_m=-5.0, azimuth_rad=0.1, elevation_rad=0.0),
        Detection(sensor="radar", range_m=1000.0, azimuth_rad=0.1, elevation_rad=2.0),
        Detection(sensor="radar", range_m=1000.0, azimuth_rad=0.1),
        Detection(sensor="radar", range_m=1000.0, azimuth_rad=0.1, elevation_rad=0.0, range_std_m=-1.0),
        Detection(sensor="perfect", target_id="y", position=[1.0, nan, 0.0]),
        Detection(sensor="adsb", target_id="z", position=[1.0, 2.0, 3.0], velocity=[inf, 0.0, 0.0]),
        Detection(sensor="adsb", target_id="w", position=[1.0, 2.0, 3.0], position_std_m=nan),
        Detection(sensor="perfect", target_id=""),
    ]
    state, out = est.step(est.EstimationState(), msg(0, [good, *bad]), CONFIG)
    assert state.rejected == len(bad)
    assert [t.track_id for t in state.tracks] == ["x"]
    # radar without an observer position: rejected
    state, _ = est.step(state, msg(SECOND, [good, Detection(sensor="radar", range_m=1e3, azimuth_rad=0.0,
                                                           elevation_rad=0.0)], observer=None), CONFIG)
    assert state.rejected == len(bad) + 1
    # a message older than the last one, and one from another observer: rejected whole
    s_old, out_old = est.step(state, msg(SECOND // 2, [good]), CONFIG)
    assert s_old.rejected == state.rejected + 1 and s_old.tracks == state.tracks
    assert out_old.header.stamp_ns == SECOND and s_old.last_stamp_ns == SECOND
    s_other, _ = est.step(s_old, msg(2 * SECOND, [good], vehicle="other"), CONFIG)
    assert s_other.rejected == s_old.rejected + 1 and s_other.tracks == state.tracks
    # then it goes on: the next good scan confirms the track, nothing is NaN
    s_next, out = est.step(s_other, msg(2 * SECOND, [perfect("x", [120.0, 0.0, 0.0], [10.0, 0.0, 0.0])]), CONFIG)
    assert [t.track_id for t in out.tracks] == ["x"] and s_next.rejected == s_other.rejected
    assert_finite(out)
    # absurd but finite input never produces NaN: the track is dropped as diverged instead
    huge = perfect("h", [1e300, 1e300, 0.0], [1e300, 0.0, 0.0])
    s_h, out = est.step(s_next, msg(3 * SECOND, [huge, perfect("x", [130.0, 0.0, 0.0], [10.0, 0.0, 0.0])]), CONFIG)
    s_h, out = est.step(s_h, msg(400 * SECOND, [huge]), CONFIG)
    assert_finite(out)
    for t in s_h.tracks:
        assert all(math.isfinite(v) for v in t.x + t.P)


def test_anonymous_ids_are_deterministic_and_skip_ids_in_use():
    state = est.EstimationState(next_id=1)
    # an identified intruder named "T1" holds that id: the first radar track becomes T2
    state, _ = est.step(state, msg(0, [perfect("T1", [100.0, 0.0, 0.0], [0.0, 0.0, 0.0])]), CONFIG)
    rng = np.random.default_rng(2)
    state, _ = est.step(state, msg(SECOND, [radar([5000.0, 0.0, 0.0], [0.0, 0.0, 0.0], rng)]), CONFIG)
    assert [t.track_id for t in state.tracks] == ["T1", "T2"] and state.next_id == 3
    # an identified detection whose id an anonymous track holds is rejected, not merged
    state, _ = est.step(state, msg(2 * SECOND, [perfect("T2", [0.0, 9000.0, 0.0], [0.0, 0.0, 0.0])]), CONFIG)
    assert state.rejected == 1 and [t.identified for t in state.tracks] == [True, False]


def test_config_from_scenario_and_validation():
    scenario = load_scenario("""
name = "unit"
duration_s = 10.0
dt_s = 0.1
[separation]
minimum_m = 150.0
lookahead_s = 60.0
[[vehicles]]
id = "own"
position = [0.0, 0.0, 1000.0]
velocity = [40.0, 0.0, 0.0]
""")
    # Coasting lasts COAST_S = 10 s of scans: 100 ticks of the perfect sensor at 0.1 s, 10 ADS-B reports at 1 Hz.
    assert est.EstimationConfig.from_scenario(scenario, "own") == msgspec.structs.replace(
        CONFIG, delete_coasting_misses=100)
    adsb = msgspec.structs.replace(scenario, sensors=Adsb())
    assert est.EstimationConfig.from_scenario(adsb, "own").delete_coasting_misses == 10
    with pytest.raises(ValueError):
        est.EstimationConfig.from_scenario(scenario, "nobody")
    with pytest.raises(ValueError):
        est.EstimationConfig(vehicle="own", confirm_m=6, confirm_n=5)
    with pytest.raises(ValueError):
        est.EstimationConfig(vehicle="own", position_std_floor_m=0.0)


def test_a_track_that_diverges_between_scans_is_dropped_without_a_scan():
    config = est.EstimationConfig(vehicle="own", max_position_std_m=150.0)
    o = [0.0, 0.0, 1000.0]
    rng = np.random.default_rng(8)
    state, _ = est.step(est.EstimationState(), msg(0, [radar([4000.0, 0.0, 1000.0], o, rng)], observer=o), config)
    # velocity sigma 100 m/s: the position sigma passes 150 m within the second, no scan needed to drop it
    state, _ = est.step(state, msg(SECOND // 10, [], scan=False), config)
    assert [t.status for t in state.tracks] == ["tentative"] and state.tracks[0].misses == 0
    state, out = est.step(state, msg(SECOND, [], scan=False), config)
    assert state.tracks == [] and out.tracks == [] and state.rejected == 0 and state.next_id == 2


def test_a_doppler_radar_track_knows_its_radial_velocity_from_the_first_scans():
    """Range rates (pulse-Doppler) used with the observer's velocity: the velocity along the line of sight is
    known to about the Doppler's sigma from the first scan; a range rate without observer velocity is left out,
    a bad one rejects its detection."""
    rng = np.random.default_rng(5)
    p, v = np.array([3000.0, 1000.0, 1100.0]), np.array([-50.0, 0.0, 0.0])
    o, ov = np.array([0.0, 0.0, 1000.0]), np.array([30.0, 0.0, 0.0])
    dt = SECOND // 10

    def scan(k, rate_noise=0.5, velocity=True, rate=None):
        t = k / 10
        pk, ok = p + v * t, o + ov * t
        det = radar(pk, ok, rng)
        los = (pk - ok) / np.linalg.norm(pk - ok)
        true_rate = float(los @ (v - ov)) + rng.normal() * rate_noise
        det = msgspec.structs.replace(det, range_rate_mps=true_rate if rate is None else rate,
                                      range_rate_std_mps=rate_noise)
        extra = {"observer_velocity": [float(x) for x in ov]} if velocity else {}
        return msgspec.structs.replace(msg(k * dt, [det], observer=ok), **extra), los

    messages, los = zip(*[scan(k) for k in range(3)])
    _, outs = run(list(messages))
    (t,) = outs[-1].tracks
    P = np.reshape(t.covariance, (6, 6))
    u = los[-1]
    assert math.sqrt(u @ P[3:, 3:] @ u) < 0.5  # radial: the Doppler's sigma, fused over 3 scans
    assert math.sqrt(np.trace(P[3:, 3:]) - u @ P[3:, 3:] @ u) > 20.0  # cross-range: still the positions'
    assert abs(u @ (np.array(t.velocity) - v)) < 1.5

    plain, _ = zip(*[scan(k, velocity=False) for k in range(3)])
    state, outs_plain = run(list(plain))
    (t_plain,) = outs_plain[-1].tracks
    assert state.rejected == 0 and math.sqrt(u @ np.reshape(t_plain.covariance, (6, 6))[3:, 3:] @ u) > 20.0

    for bad in (math.nan, math.inf):
        m, _ = scan(0, rate=bad)
        state, _ = run([m])
        assert state.rejected == 1 and not state.tracks
    m, _ = scan(0)
    m = msgspec.structs.replace(m, detections=[msgspec.structs.replace(m.detections[0], range_rate_std_mps=-1.0)])
    assert run([m])[0].rejected == 1
