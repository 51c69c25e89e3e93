"""The compiled track table: the estimation step it now runs equals the step it replaced, bit for bit,
and the kernels fly the same tracker from compiled code."""

import math

import msgspec
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numba import njit

from uav_aca.schemas import Detection, Detections, Header
from uav_aca.services.estimation import step as est
from uav_aca.services.kernels import ekf
from uav_aca.services.kernels import tracker as tk

SECOND = 10**9
ENC = msgspec.json.encode


# --------------------------------------------------------------------------
# The oracle: the step's association and track management as they were
# written in Python before they moved into services.kernels.tracker (the
# validation helpers, unchanged, are the step's own).
# --------------------------------------------------------------------------
class _Meas:
    def __init__(self, measurement, observer):
        self.target_id, self.polar, z, r = measurement
        self.z, self.r = np.array(z, dtype=np.float64), np.array(r, dtype=np.float64)
        self.observer = observer if self.polar else np.zeros(3)

    def update(self, x, P):
        x_new, P_new = np.empty(6), np.empty((6, 6))
        if not ekf.measurement_update(x, P, self.z, self.r, self.observer, self.polar, x_new, P_new):
            return None
        return x_new, P_new

    def distance2(self, x, P):
        return ekf.measurement_distance2(x, P, self.z, self.r, self.observer, self.polar)

    def init(self, config):
        with np.errstate(all="ignore"):
            R = np.diag(self.r)
            if self.polar:
                return ekf.init_from_polar(self.z, R, self.observer, config.init_velocity_std_mps)
            return ekf.init_from_cartesian(self.z, R, config.init_velocity_std_mps)


def _oracle_keep(x, P, P_list, config):
    if not ekf.finite_track(x, P):
        return False
    return math.sqrt(max(P_list[0] + P_list[7] + P_list[14], 0.0)) <= config.max_position_std_m


def oracle_step(state, detections, config):
    stamp = detections.header.stamp_ns
    last = state.last_stamp_ns
    if (not isinstance(stamp, int) or isinstance(stamp, bool) or (last is not None and stamp < last)
            or detections.vehicle != config.vehicle):
        held = last if last is not None else 0
        out = est._publish(state.tracks, held, state.seq, config, None)
        return msgspec.structs.replace(state, seq=state.seq + 1, rejected=state.rejected + 1), out
    rejected = state.rejected
    n = len(state.tracks)
    X = np.array([t.x for t in state.tracks], dtype=np.float64).reshape(n, 6)
    P = np.array([t.P for t in state.tracks], dtype=np.float64).reshape(n, 6, 6)
    if n and last is not None and stamp > last:
        X, P = ekf.predict_many(X, P, (stamp - last) * 1e-9, config.accel_psd_m2ps3)
    xs, Ps = list(X), list(P)
    ids = [t.track_id for t in state.tracks]
    identified = [t.identified for t in state.tracks]
    hit = [False] * n
    next_id = state.next_id
    scan = est._is_scan(detections)
    if scan:
        observer = est._observer(detections)
        measurements = []
        for det in detections.detections:
            m = est._measurement(det, observer is not None, config, False)
            if m is None:
                rejected += 1
            else:
                measurements.append(_Meas(m, observer))
        for m in (m for m in measurements if m.target_id is not None):
            if m.target_id in ids:
                j = ids.index(m.target_id)
                if not identified[j]:
                    rejected += 1
                    continue
                result = m.update(xs[j], Ps[j])
                if result is None:
                    rejected += 1
                    continue
                xs[j], Ps[j] = result
                hit[j] = True
            else:
                x0, P0 = m.init(config)
                ids.append(m.target_id)
                identified.append(True)
                xs.append(x0)
                Ps.append(P0)
                hit.append(True)
        anonymous = [m for m in measurements if m.target_id is None]
        gates = np.array([config.gate_chi2_3dof if m.z.shape[0] == 3 else config.gate_chi2_6dof
                          for m in anonymous])
        tentative = [j >= n or state.tracks[j].status == est.TENTATIVE for j in range(len(xs))]
        taken = set()
        for group in (False, True):
            rows = [j for j in range(len(xs)) if tentative[j] == group]
            cols = [i for i in range(len(anonymous)) if i not in taken]
            if not rows or not cols:
                continue
            d2 = np.array([[anonymous[i].distance2(xs[j], Ps[j]) for i in cols] for j in rows])
            for r, c in ekf.gnn_assign(d2, gates[cols]):
                j, i = rows[r], cols[c]
                result = anonymous[i].update(xs[j], Ps[j])
                if result is None:
                    continue
                xs[j], Ps[j] = result
                hit[j] = True
                taken.add(i)
        for i, m in enumerate(anonymous):
            if i in taken:
                continue
            while f"T{next_id}" in ids:
                next_id += 1
            x0, P0 = m.init(config)
            ids.append(f"T{next_id}")
            next_id += 1
            identified.append(False)
            xs.append(x0)
            Ps.append(P0)
            hit.append(True)
    mask = (1 << config.confirm_n) - 1
    tracks = []
    for j in range(len(xs)):
        x, P_list = xs[j].tolist(), Ps[j].ravel().tolist()
        if not _oracle_keep(xs[j], Ps[j], P_list, config):
            continue
        if j >= n:
            status = est.CONFIRMED if config.confirm_m <= 1 else est.TENTATIVE
            tracks.append(est.TrackRecord(track_id=ids[j], identified=identified[j], status=status, x=x, P=P_list))
            continue
        old = state.tracks[j]
        if not scan:
            tracks.append(msgspec.structs.replace(old, x=x, P=P_list))
            continue
        history = ((old.history << 1) | int(hit[j])) & mask
        age, hits = old.age + 1, old.hits + int(hit[j])
        misses = 0 if hit[j] else old.misses + 1
        count = bin(history).count("1")
        status = old.status
        if status == est.TENTATIVE:
            if count >= config.confirm_m:
                status = est.CONFIRMED
            elif (misses >= config.delete_tentative_misses
                  or count + max(config.confirm_n - age, 0) < config.confirm_m):
                continue
        elif hit[j]:
            status = est.CONFIRMED
        elif misses >= config.delete_coasting_misses:
            continue
        else:
            status = est.COASTING
        tracks.append(est.TrackRecord(track_id=ids[j], identified=identified[j], status=status, x=x, P=P_list,
                                      history=history, age=age, hits=hits, misses=misses))
    new_state = est.EstimationState(tracks=tracks, next_id=next_id, last_stamp_ns=stamp, seq=state.seq + 1,
                                    rejected=rejected)
    return new_state, est._publish(tracks, stamp, state.seq, config, None)  # fewer than MAX_TRACKS here


# --------------------------------------------------------------------------
# Random flights: targets seen by radar (anonymous) or by id, misses, false
# alarms, shuffled order, non-scans, repeated and late stamps, bad values.
# --------------------------------------------------------------------------
def _radar(p, o, rng, range_std=15.0, angle_std=0.004):
    e, n, u = np.subtract(p, o)
    az = math.atan2(e, n) + rng.normal() * angle_std
    return Detection(sensor="radar", range_m=math.sqrt(e * e + n * n + u * u) + rng.normal() * range_std,
                     azimuth_rad=(az + math.pi) % (2 * math.pi) - math.pi,
                     elevation_rad=math.atan2(u, math.hypot(e, n)) + rng.normal() * angle_std,
                     range_std_m=range_std, angle_std_rad=angle_std)


def _identified(kind, name, p, v, rng):
    if kind == "perfect":
        return Detection(sensor="perfect", target_id=name, position=list(map(float, p)), velocity=list(map(float, v)))
    pos = (p + rng.normal(size=3) * 10.0).tolist()
    if kind == "adsb":
        return Detection(sensor="adsb", target_id=name, position=pos, velocity=(v + rng.normal(size=3)).tolist(),
                         position_std_m=10.0, velocity_std_mps=1.0)
    return Detection(sensor="adsb", target_id=name, position=pos, position_std_m=10.0)


@st.composite
def flights(draw, engine=False):
    """``(config, messages)``; ``engine``: only what the Monte Carlo engine feeds (dt > 0, valid detections)."""
    confirm_n = draw(st.integers(1, 5))
    config = est.EstimationConfig(
        vehicle="own", confirm_m=draw(st.integers(1, confirm_n)), confirm_n=confirm_n,
        delete_tentative_misses=draw(st.integers(1, 3)), delete_coasting_misses=draw(st.integers(1, 4)),
        max_position_std_m=draw(st.sampled_from([1000.0, 150.0])),
        accel_psd_m2ps3=draw(st.sampled_from([0.0, 1.0, 20.0])))
    kinds = draw(st.lists(st.sampled_from(["radar", "perfect", "adsb", "adsb_position"]), max_size=3))
    names = [draw(st.sampled_from(["T1", "T2", "T3", "n123", "uav1"])) for _ in kinds]
    p_detect = draw(st.sampled_from([0.5, 0.9, 1.0]))
    clutter = draw(st.sampled_from([0.0, 0.3, 1.5]))
    near_clutter = draw(st.sampled_from([0.0, 0.3]))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    o, ov = np.array([0.0, 0.0, 1000.0]), np.array([40.0, 0.0, 0.0])
    # targets a few km out, some converging on each other (association has choices to make)
    targets = [(np.array([3000.0, 200.0 * k, 1000.0]) + rng.normal(size=3) * [800, 300, 50],
                np.array([-40.0, 0.0, 0.0]) + rng.normal(size=3) * [5, 5, 1]) for k in range(len(kinds))]
    messages, stamp, t = [], 0, 0.0
    for k in range(draw(st.integers(1, 40))):
        if k:
            steps = [10**8, SECOND // 2, SECOND] + ([] if engine else [0, -10**8])
            dt_ns = int(rng.choice(steps))
            stamp += dt_ns
            t += max(dt_ns, 0) * 1e-9
        o_now = o + ov * t
        dets = []
        for kind, name, (p, v) in zip(kinds, names, targets):
            if rng.random() < p_detect:
                p_now = p + v * t
                dets.append(_radar(p_now, o_now, rng) if kind == "radar" else _identified(kind, name, p_now, v, rng))
        for _ in range(rng.poisson(clutter)):
            dets.append(_radar(o_now + rng.uniform([-6000, -6000, -500], [6000, 6000, 500]), o_now, rng))
        for p, v in targets if rng.random() < near_clutter else []:  # false alarms beside a target
            dets.append(_radar(p + v * t + rng.normal(size=3) * 150.0, o_now, rng))
        if not engine and rng.random() < 0.1:
            dets.append(Detection(sensor="radar", range_m=math.nan, azimuth_rad=0.0, elevation_rad=0.0))
        dets = [dets[i] for i in rng.permutation(len(dets))]
        scan = bool(rng.random() < 0.8)
        messages.append(Detections(header=Header(stamp_ns=stamp, seq=k, source="perception"), vehicle="own",
                                   detections=dets, scan=scan, observer_position=o_now.tolist()))
    return config, messages


@settings(max_examples=150, deadline=None)
@given(flights())
def test_step_equals_the_python_tracker_it_replaced(flight):
    config, messages = flight
    state = reference = est.EstimationState()
    for m in messages:
        state, out = est.step(state, m, config)
        reference, expected = oracle_step(reference, m, config)
        assert ENC(out) == ENC(expected)
        assert ENC(state) == ENC(reference)


# --------------------------------------------------------------------------
# The kernels from compiled code, as the Monte Carlo engine calls them.
# --------------------------------------------------------------------------
@njit(cache=True)
def _fly(capacity, dt_s, scan, count, Z, R, dim, polar, target, observer, prm):
    """The module docstring's tick loop; per tick the published rows' key (-9: none) and state."""
    X, P = np.zeros((capacity, 6)), np.zeros((capacity, 6, 6))
    key, identified = np.zeros(capacity, np.int64), np.zeros(capacity, np.bool_)
    status, history = np.zeros(capacity, np.int64), np.zeros(capacity, np.int64)
    age, hits, misses = np.zeros(capacity, np.int64), np.zeros(capacity, np.int64), np.zeros(capacity, np.int64)
    keys_out = np.full((dt_s.shape[0], capacity), -9, np.int64)
    x_out = np.zeros((dt_s.shape[0], capacity, 6))
    n, next_id, refused = 0, 1, 0
    start = 0
    for k in range(dt_s.shape[0]):
        if k:
            tk.tracker_predict(X, P, n, dt_s[k], prm[0, tk.ACCEL_PSD])
        stop = start + count[k]
        if scan[k]:
            n, next_id, r = tk.tracker_scan(X, P, key, identified, status, history, age, hits, misses, n, next_id,
                                            Z[start:stop], R[start:stop], dim[start:stop], polar[start:stop],
                                            target[start:stop], observer[k], prm)
            refused += r
        else:
            n = tk.tracker_prune(X, P, key, identified, status, history, age, hits, misses, n, prm)
        start = stop
        rows = tk.tracker_published(status, n)
        for a in range(rows.shape[0]):
            keys_out[k, a] = key[rows[a]]
            x_out[k, a] = X[rows[a]]
    return keys_out, x_out, refused


def _engine_arrays(messages, config):
    """Valid detections packed as the engine holds them; identified keys as the tracker's docstring says."""
    names = {}
    rows = []
    for m in messages:
        o = est._observer(m)
        for det in m.detections if m.scan else []:
            target, polar, z, r = est._measurement(det, True, config, False)
            if target is None:
                key = tk.NO_TARGET
            elif target[0] == "T":
                key = int(target[1:])
            else:
                key = names.setdefault(target, -2 - len(names))
            rows.append((z + [0.0] * (6 - len(z)), r + [0.0] * (6 - len(r)), len(z), polar, key))
        assert o is not None
    Z = np.array([r[0] for r in rows], dtype=np.float64).reshape(-1, 6)
    R = np.array([r[1] for r in rows], dtype=np.float64).reshape(-1, 6)
    dim, polar, target = (np.array([r[c] for r in rows], dtype=t) for c, t in ((2, np.int64), (3, np.bool_),
                                                                                 (4, np.int64)))
    stamps = np.array([m.header.stamp_ns for m in messages])
    dt_s = np.diff(stamps, prepend=stamps[0]) * 1e-9
    scan = np.array([m.scan for m in messages])
    count = np.array([len(m.detections) if m.scan else 0 for m in messages], dtype=np.int64)
    observer = np.array([m.observer_position for m in messages], dtype=np.float64)
    return names, (dt_s, scan, count, Z, R, dim, polar, target, observer)


@settings(max_examples=60, deadline=None)
@given(flights(engine=True))
def test_compiled_tick_loop_equals_the_service(flight):
    config, messages = flight
    names, arrays = _engine_arrays(messages, config)
    capacity = arrays[3].shape[0] + 1  # n + D never exceeds the detections seen so far
    keys_out, x_out, refused = _fly(capacity, *arrays, est.estimation_params(config))
    id_of = {k: name for name, k in names.items()}
    state = est.EstimationState()
    for k, m in enumerate(messages):
        state, out = est.step(state, m, config)
        got = [id_of.get(key, f"T{key}") for key in keys_out[k] if key != -9]
        assert got == [t.track_id for t in out.tracks]
        for a, t in enumerate(out.tracks):
            assert x_out[k, a].tolist() == t.position + t.velocity
    assert refused == state.rejected


# --------------------------------------------------------------------------
# Table mechanics
# --------------------------------------------------------------------------
def _table(capacity):
    return dict(X=np.zeros((capacity, 6)), P=np.zeros((capacity, 6, 6)), key=np.zeros(capacity, np.int64),
                identified=np.zeros(capacity, np.bool_), status=np.zeros(capacity, np.int64),
                history=np.zeros(capacity, np.int64), age=np.zeros(capacity, np.int64),
                hits=np.zeros(capacity, np.int64), misses=np.zeros(capacity, np.int64))


def _scan(table, n, next_id, positions, prm, target=None):
    d = len(positions)
    Z = np.zeros((d, 6))
    Z[:, :3] = np.reshape(positions, (d, 3))
    R = np.zeros((d, 6))
    R[:, :3] = 25.0
    target = np.full(d, tk.NO_TARGET, np.int64) if target is None else np.asarray(target, np.int64)
    return tk.tracker_scan(*table.values(), n, next_id, Z, R, np.full(d, 3, np.int64), np.zeros(d, np.bool_),
                           target, np.zeros(3), prm)


PRM = est.estimation_params(est.EstimationConfig(vehicle="own"))


def test_a_scan_that_may_not_fit_writes_nothing_and_returns_minus_one():
    table = _table(3)
    assert _scan(table, 0, 1, [[1000.0, 0, 0], [0, 2000.0, 0]], PRM) == (2, 3, 0)
    before = {name: a.copy() for name, a in table.items()}
    # two tracks held + two detections > 3 rows (even though both would associate)
    assert _scan(table, 2, 3, [[1000.0, 0, 0], [0, 2000.0, 0]], PRM) == (-1, 3, 0)
    assert all(np.array_equal(before[name], a) for name, a in table.items())
    assert _scan(table, 2, 3, [[1000.0, 0, 0]], PRM) == (2, 3, 0)  # n + D = M fits
    assert table["hits"][:2].tolist() == [2, 1] and table["key"][:2].tolist() == [1, 2]
    assert _scan(table, -1, 3, [], PRM)[0] == -1


def test_published_rows_are_confirmed_and_coasting_in_creation_order():
    table = _table(8)
    n, next_id = 0, 1
    points = [[1000.0, 0, 0], [0, 2000.0, 0], [0, 0, 3000.0]]
    for scan in range(3):  # three hits: confirmed (3 of 5)
        n, next_id, _ = _scan(table, n, next_id, points, PRM)
    n, next_id, _ = _scan(table, n, next_id, [points[0], points[2], [5000.0, 5000.0, 0]], PRM)
    assert table["key"][:n].tolist() == [1, 2, 3, 4]
    assert table["status"][:n].tolist() == [tk.CONFIRMED, tk.COASTING, tk.CONFIRMED, tk.TENTATIVE]
    assert tk.tracker_published(table["status"], n).tolist() == [0, 1, 2]
    assert tk.tracker_published(table["status"], 0).tolist() == []


def test_deleted_rows_are_compacted_keeping_creation_order():
    table = _table(8)
    n, next_id = 0, 1
    points = [[1000.0, 0, 0], [0, 2000.0, 0], [0, 0, 3000.0]]
    n, next_id, _ = _scan(table, n, next_id, points, PRM)
    for _ in range(2):  # the middle one misses twice: still tentative (3 of 5 still reachable)
        n, next_id, _ = _scan(table, n, next_id, [points[0], points[2]], PRM)
    assert table["key"][:n].tolist() == [1, 2, 3] and table["misses"][:n].tolist() == [0, 2, 0]
    n, next_id, _ = _scan(table, n, next_id, [points[0], points[2]], PRM)  # third miss: deleted
    assert n == 2 and table["key"][:n].tolist() == [1, 3] and table["hits"][:n].tolist() == [4, 4]
    np.testing.assert_allclose(table["X"][1, :3], points[2], atol=1e-6)


def test_identified_keys_share_the_namespace_of_anonymous_ones():
    table = _table(8)
    n, next_id, refused = _scan(table, 0, 1, [[1000.0, 0, 0]], PRM, target=[1])  # target "T1"
    assert (n, next_id, refused) == (1, 1, 0) and table["identified"][0]
    n, next_id, refused = _scan(table, n, next_id, [[0, 5000.0, 0]], PRM)  # anonymous: skips key 1
    assert (n, next_id, refused) == (2, 3, 0) and table["key"][:2].tolist() == [1, 2]
    n, next_id, refused = _scan(table, n, next_id, [[0, 9000.0, 0]], PRM, target=[2])  # held by an anonymous track
    assert refused == 1 and table["hits"][:n].tolist() == [1, 1]


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_gating_shares_each_track_s_model_and_factor_bit_for_bit(seed):
    """A track's distances to the scan's detections, from one model per measurement kind and one factorised
    S per variance vector, are ``measurement_distance2``'s pair by pair (mixed kinds, repeated and distinct
    variances, singular S), and its update from that model is ``measurement_update``'s."""
    rng = np.random.default_rng(seed)
    t, d = rng.integers(1, 5), rng.integers(1, 7)
    observer = rng.normal(size=3) * 100
    X = np.concatenate([observer + rng.normal(size=(t, 3)) * 3000, rng.normal(size=(t, 3)) * 30], axis=1)
    P = np.stack([(lambda A: A @ A.T)(rng.normal(size=(6, 6)) * 10) for _ in range(t)])
    if rng.random() < 0.3:
        P[rng.integers(t)] = 0.0
    kind = rng.integers(0, 3, d)
    dim, polar = np.where(kind == 2, 6, 3), kind == 0
    Z, R = rng.normal(size=(d, 6)) * 1000, np.zeros((d, 6))
    pool = np.array([[225.0, 1e-5, 1e-5, 4.0, 4.0, 4.0], [9.0, 9.0, 9.0, 1.0, 1.0, 1.0], np.zeros(6)])
    for i in range(d):
        R[i] = pool[rng.integers(3)]
        if polar[i]:
            Z[i, :3] = [rng.uniform(100, 9000), rng.uniform(-3.1, 3.1), rng.uniform(-1.5, 1.5)]
    rows, cols = rng.permutation(t)[:rng.integers(1, t + 1)], rng.permutation(d)[:rng.integers(1, d + 1)]
    stack, kind = ekf.workspaces(len(rows)), np.empty(len(rows), dtype=np.int64)
    d2 = tk._distances(X, P, rows, cols, Z, R, dim, polar, observer, stack, kind)
    expected = [[ekf.measurement_distance2(X[j], P[j], Z[i, :dim[i]], R[i, :dim[i]], observer, polar[i])
                 for i in cols] for j in rows]
    assert np.array_equal(d2, np.array(expected))
    # Each row's update from the model its gating kept is the update from scratch.
    x1, P1, x2, P2 = np.empty(6), np.empty((6, 6)), np.empty(6), np.empty((6, 6))
    for a, j in enumerate(rows):
        i = next(i for i in cols[::-1] if tk._kind(dim[i], polar[i]) == kind[a])  # the last kind gated
        z, r = Z[i, :dim[i]], R[i, :dim[i]]
        ok = ekf.projected_update(X[j], P[j], z, r, polar[i], ekf.workspace_of(stack, a), x1, P1)
        assert ok == ekf.measurement_update(X[j], P[j], z, r, observer, polar[i], x2, P2)
        assert not ok or (np.array_equal(x1, x2) and np.array_equal(P1, P2))


def test_predict_equals_predict_many_and_prune_drops_diverged_rows():
    rng = np.random.default_rng(4)
    table = _table(5)
    X, P = table["X"], table["P"]
    X[:4] = rng.normal(size=(4, 6)) * 1000
    for j in range(4):
        A = rng.normal(size=(6, 6))
        P[j] = A @ A.T
    P[2, 0, 0] = 1e7  # sqrt(trace P_pos) > 1000 m
    expected = ekf.predict_many(X[:4], P[:4], 0.25, 1.0)
    tk.tracker_predict(X, P, 4, 0.25, 1.0)
    assert np.array_equal(X[:4], expected[0]) and np.array_equal(P[:4], expected[1])
    assert not X[4].any()  # rows beyond n untouched
    table["key"][:4] = [1, 2, 3, 4]
    assert tk.tracker_prune(*table.values(), 4, PRM) == 3
    assert table["key"][:3].tolist() == [1, 2, 4] and np.array_equal(X[2], expected[0][3])


def test_parameter_block_checks_and_caches():
    config = est.EstimationConfig(vehicle="own", confirm_m=2)
    prm = est.estimation_params(config)
    assert est.estimation_params(config) is prm and prm.shape == (1, 10)
    assert prm[0, tk.GATE_4DOF] == 13.277
    assert prm[0, tk.CONFIRM_M] == 2.0 and prm[0, tk.INIT_VELOCITY_VAR] == 100.0**2
    good = dict(accel_psd=1.0, gate_3dof=11.3, gate_6dof=16.8, confirm_m=3, confirm_n=5, delete_tentative_misses=3,
                delete_coasting_misses=10, max_position_std=1000.0, init_velocity_std=100.0, gate_4dof=13.277)
    assert np.array_equal(tk.tracker_params(**good), est.estimation_params(est.EstimationConfig(
        vehicle="x", gate_chi2_3dof=11.3, gate_chi2_6dof=16.8)))
    for bad in (dict(confirm_m=6), dict(confirm_n=63, confirm_m=3), dict(gate_3dof=0.0), dict(accel_psd=-1.0),
                dict(max_position_std=math.nan), dict(delete_coasting_misses=0), dict(confirm_m=2.5),
                dict(gate_4dof=0.0)):
        with pytest.raises(ValueError):
            tk.tracker_params(**{**good, **bad})


@pytest.mark.parametrize("track_id, key", [("T1", 1), ("T42", 42), ("T05", None), ("T0", None), ("T+5", None),
                                           ("T\u0665", None), ("T", None), ("uav1", None), ("t3", None),
                                           (f"T{2**62}", None)])
def test_only_the_spelling_of_anonymous_ids_maps_to_their_keys(track_id, key):
    assert est._anonymous_key(track_id) == key
