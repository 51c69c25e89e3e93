"""EKF kernels: models, Jacobians, predict/update laws, consistency, batching."""

import math
from fractions import Fraction

import numpy as np
import pytest

from uav_aca.services.kernels import ekf

RNG_SEED = 20261212


def random_spd(rng, n=6, scale=1.0):
    A = rng.normal(size=(n, n)) * scale
    return A @ A.T + np.eye(n) * scale * 0.1


def polar_truth(p, o):
    """Independent reference of the polar model (not the kernel's code)."""
    e, n, u = np.subtract(p, o)
    return np.array([math.sqrt(e * e + n * n + u * u), math.atan2(e, n), math.atan2(u, math.hypot(e, n))])


def test_polar_measurement_values_and_jacobian_match_finite_differences():
    rng = np.random.default_rng(RNG_SEED)
    for _ in range(50):
        o = rng.uniform(-1000, 1000, 3)
        x = np.concatenate([o + rng.uniform(-5000, 5000, 3), rng.uniform(-60, 60, 3)])
        z_hat, H = ekf.polar_measurement(x, o)
        np.testing.assert_allclose(z_hat, polar_truth(x[:3], o), rtol=0, atol=1e-12 * np.abs(z_hat).max())
        fd = np.zeros((3, 6))
        h = 1e-3
        for j in range(6):
            dx = np.zeros(6)
            dx[j] = h
            zp, _ = ekf.polar_measurement(x + dx, o)
            zm, _ = ekf.polar_measurement(x - dx, o)
            d = zp - zm
            d[1] = (d[1] + math.pi) % (2 * math.pi) - math.pi
            fd[:, j] = d / (2 * h)
        np.testing.assert_allclose(H, fd, rtol=1e-6, atol=1e-12)
        assert np.all(H[:, 3:] == 0.0)


def test_polar_measurement_conventions_and_singular_geometry():
    o = np.zeros(3)
    # due east: azimuth +pi/2 (clockwise from north); straight up: elevation pi/2
    z, _ = ekf.polar_measurement([100.0, 0, 0, 0, 0, 0], o)
    assert z[1] == pytest.approx(math.pi / 2) and z[2] == 0.0
    z, _ = ekf.polar_measurement([-0.0, -100.0, 0, 0, 0, 0], o)
    assert z[1] == math.pi  # due south is +pi, never -pi
    z, H = ekf.polar_measurement([0.0, 0.0, 500.0, 0, 0, 0], o)
    assert z[0] == 500.0 and z[2] == pytest.approx(math.pi / 2)
    assert np.all(np.isfinite(H))
    z, H = ekf.polar_measurement(np.zeros(6), o)
    assert np.all(np.isfinite(z)) and np.all(np.isfinite(H))


def test_polar_to_cartesian_inverts_polar_measurement_and_its_jacobian():
    rng = np.random.default_rng(RNG_SEED + 1)
    for _ in range(30):
        o = rng.uniform(-100, 100, 3)
        z = np.array([rng.uniform(100, 9000), rng.uniform(-3.1, 3.1), rng.uniform(-1.4, 1.4)])
        p, J = ekf.polar_to_cartesian(z, o)
        back, H = ekf.polar_measurement(np.concatenate([p, np.zeros(3)]), o)
        np.testing.assert_allclose(back, z, rtol=1e-12, atol=1e-12)
        # the two Jacobians are inverse to each other
        np.testing.assert_allclose(H[:, :3] @ J, np.eye(3), atol=1e-9)
        fd = np.zeros((3, 3))
        for j in range(3):
            dz = np.zeros(3)
            dz[j] = 1e-6 * (z[0] if j == 0 else 1.0)
            fd[:, j] = (ekf.polar_to_cartesian(z + dz, o)[0] - ekf.polar_to_cartesian(z - dz, o)[0]) / (2 * dz[j])
        np.testing.assert_allclose(J, fd, rtol=1e-6, atol=1e-6)


def test_cartesian_measurement_selects_position_and_velocity():
    x = np.arange(6.0)
    z, H = ekf.cartesian_measurement(x, with_velocity=False)
    assert z.tolist() == [0.0, 1.0, 2.0] and H.shape == (3, 6) and np.array_equal(H @ x, z)
    z, H = ekf.cartesian_measurement(x, with_velocity=True)
    assert np.array_equal(z, x) and np.array_equal(H, np.eye(6))


def test_predict_moves_a_cv_state_exactly_and_grows_P_by_Q():
    x = np.array([1.0, 2.0, 3.0, 4.0, -6.0, 8.0])
    x1, P1 = ekf.predict(x, np.zeros((6, 6)), 0.5, 2.0)
    assert x1.tolist() == [3.0, -1.0, 7.0, 4.0, -6.0, 8.0]
    Q = ekf.cv_process_noise(0.5, 2.0)
    assert np.array_equal(P1, Q)
    assert Q[0, 0] == 2.0 * 0.125 / 3 and Q[0, 3] == 2.0 * 0.25 / 2 and Q[3, 3] == 1.0 and Q[0, 1] == 0.0
    # the discretisation is exact: two half steps equal one full step
    _, P2 = ekf.predict(x1, P1, 0.5, 2.0)
    np.testing.assert_allclose(P2, ekf.cv_process_noise(1.0, 2.0), rtol=1e-14, atol=1e-15)
    # a general P: F P F^T + Q
    rng = np.random.default_rng(RNG_SEED + 2)
    P0 = random_spd(rng)
    F = ekf.cv_transition(0.7)
    _, P3 = ekf.predict(x, P0, 0.7, 0.3)
    np.testing.assert_allclose(P3, F @ P0 @ F.T + ekf.cv_process_noise(0.7, 0.3), rtol=1e-13)
    assert np.array_equal(P3, P3.T)
    # dt = 0: identity
    x4, P4 = ekf.predict(x, P0, 0.0, 5.0)
    assert np.array_equal(x4, x) and np.allclose(P4, P0, rtol=0, atol=0)
    with pytest.raises(ValueError):
        ekf.predict(x, P0, -1.0, 1.0)


def test_predict_many_equals_one_by_one_exactly():
    rng = np.random.default_rng(RNG_SEED + 3)
    n = 9
    X = rng.normal(size=(n, 6)) * 1000
    P = np.stack([random_spd(rng, scale=s) for s in rng.uniform(0.1, 100, n)])
    Xb, Pb = ekf.predict_many(X, P, 0.37, 1.3)
    for k in range(n):
        xk, Pk = ekf.predict(X[k], P[k], 0.37, 1.3)
        assert np.array_equal(xk, Xb[k]) and np.array_equal(Pk, Pb[k])
    # and a sub-batch gives the same rows
    Xs, Ps = ekf.predict_many(X[3:5], P[3:5], 0.37, 1.3)
    assert np.array_equal(Xs, Xb[3:5]) and np.array_equal(Ps, Pb[3:5])
    Xe, Pe = ekf.predict_many(np.zeros((0, 6)), np.zeros((0, 6, 6)), 1.0, 1.0)
    assert Xe.shape == (0, 6) and Pe.shape == (0, 6, 6)
    with pytest.raises(ValueError):
        ekf.predict_many(X, P[:-1], 1.0, 1.0)


def test_update_joseph_form_is_symmetric_psd_and_matches_the_standard_form():
    rng = np.random.default_rng(RNG_SEED + 4)
    o = np.zeros(3)
    x = np.array([3000.0, 4000.0, 500.0, 10.0, -20.0, 0.0])
    P = random_spd(rng, scale=30.0)
    z_hat, H = ekf.polar_measurement(x, o)
    R = np.diag([25.0, 1e-6, 1e-6])
    z = z_hat + np.array([5.0, 1e-3, -1e-3])
    x1, P1, nis = ekf.update(x, P, z, z_hat, H, R)
    assert np.array_equal(P1, P1.T)
    assert np.linalg.eigvalsh(P1).min() > 0
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    nu = z - z_hat
    np.testing.assert_allclose(x1, x + K @ nu, rtol=1e-10)
    np.testing.assert_allclose(P1, (np.eye(6) - K @ H) @ P, rtol=1e-6, atol=1e-8)
    assert nis == pytest.approx(nu @ np.linalg.inv(S) @ nu, rel=1e-9)
    assert np.trace(P1) < np.trace(P)


def test_azimuth_wrap_across_pi_gives_a_small_innovation():
    o = np.zeros(3)
    # target just west of due south: predicted azimuth about -pi + 0.001
    x = np.array([-3.0, -3000.0, 0.0, 0.0, 0.0, 0.0])
    P = np.diag([100.0, 100.0, 100.0, 1.0, 1.0, 1.0])
    z_hat, H = ekf.polar_measurement(x, o)
    assert z_hat[1] < -math.pi + 0.002
    z = np.array([z_hat[0], math.pi - 0.001, 0.0])  # measured just east of due south
    nu, _ = ekf.innovation(P, z, z_hat, H, np.diag([1.0, 1e-6, 1e-6]))
    assert nu[1] == pytest.approx(-0.002, abs=1e-9)  # not 2 pi - 0.002
    x1, _, nis = ekf.update(x, P, z, z_hat, H, np.diag([1.0, 1e-6, 1e-6]))
    # the 6 m cross-range innovation moves the estimate east, towards +3 m, not around the circle
    assert 0.0 < x1[0] < 3.0 and abs(x1[1] + 3000.0) < 1.0
    assert nis < 11.0
    w = ekf.wrap_angles(np.array([0.0, 3 * math.pi, -math.pi]), (1, 2))
    assert w[1] == pytest.approx(math.pi) and w[2] == math.pi


def test_stationary_target_converges():
    rng = np.random.default_rng(RNG_SEED + 5)
    o = np.array([0.0, 0.0, 100.0])
    truth = np.array([3000.0, 4000.0, 600.0])
    R = np.diag([10.0**2, 0.002**2, 0.002**2])
    z0 = polar_truth(truth, o) + rng.normal(size=3) * np.sqrt(np.diag(R))
    x, P = ekf.init_from_polar(z0, R, o, velocity_std=50.0)
    err0 = np.linalg.norm(x[:3] - truth)
    traces = [np.trace(P[:3, :3])]
    for _ in range(200):
        x, P = ekf.predict(x, P, 1.0, 0.0)  # a stationary model: P shrinks without floor
        z_hat, H = ekf.polar_measurement(x, o)
        z = polar_truth(truth, o) + rng.normal(size=3) * np.sqrt(np.diag(R))
        x, P, _ = ekf.update(x, P, z, z_hat, H, R)
        traces.append(np.trace(P[:3, :3]))
    assert traces[-1] < traces[0] / 50
    assert all(b <= a * (1 + 1e-9) for a, b in zip(traces[1:], traces[2:]))
    e = x[:3] - truth
    assert e @ np.linalg.solve(P[:3, :3], e) < 16.27  # chi2(3) 99.9 %
    assert np.linalg.norm(e) < max(err0 / 3, 5.0)
    assert np.linalg.norm(x[3:]) < 0.5


def test_init_from_polar_covariance_matches_monte_carlo():
    rng = np.random.default_rng(RNG_SEED + 6)
    o = np.array([10.0, -20.0, 30.0])
    z = np.array([4000.0, 0.8, 0.2])
    R = np.diag([15.0**2, 0.003**2, 0.004**2])
    x, P = ekf.init_from_polar(z, R, o, velocity_std=70.0)
    samples = np.array([ekf.polar_to_cartesian(z + rng.normal(size=3) * np.sqrt(np.diag(R)), o)[0]
                        for _ in range(4000)])
    np.testing.assert_allclose(np.cov(samples.T), P[:3, :3], rtol=0.1, atol=2.0)
    assert np.array_equal(x[3:], np.zeros(3)) and np.array_equal(P[3:, 3:], np.eye(3) * 4900.0)
    x, P = ekf.init_from_cartesian(np.arange(6.0), np.eye(6) * 4.0, velocity_std=70.0)
    assert np.array_equal(x, np.arange(6.0)) and np.array_equal(P, np.eye(6) * 4.0)
    x, P = ekf.init_from_cartesian(np.arange(3.0), np.eye(3) * 4.0, velocity_std=70.0)
    assert np.array_equal(x[3:], np.zeros(3)) and P[4, 4] == 4900.0 and P[1, 1] == 4.0


@pytest.mark.parametrize("polar", [True, False, "doppler"])
def test_nis_is_chi_square_on_average(polar):
    """A consistent filter on a truth drawn from its own model: mean NIS = dof (4 with the range rate)."""
    rng = np.random.default_rng(RNG_SEED + 7 + (polar is True) + 2 * (polar == "doppler"))
    q, dt = 0.5, 1.0
    Q = ekf.cv_process_noise(dt, q)
    LQ = np.linalg.cholesky(Q)
    o, ov = np.zeros(3), np.array([30.0, 10.0, 0.0])
    if polar == "doppler":
        R = np.diag([20.0**2, 0.001**2, 0.001**2, 0.5**2])
    elif polar:
        R = np.diag([20.0**2, 0.001**2, 0.001**2])
    else:
        R = np.eye(3) * 9.0
    sd = np.sqrt(np.diag(R))
    nis_all = []
    for _ in range(80):
        truth = np.array([8000.0, 6000.0, 1000.0, -40.0, -30.0, 0.0]) + rng.normal(size=6) * [50, 50, 20, 2, 2, 1]
        P = np.diag([50.0**2, 50.0**2, 20.0**2, 4.0, 4.0, 1.0])
        x = truth + np.linalg.cholesky(P) @ rng.normal(size=6)
        for _ in range(40):
            truth = ekf.cv_transition(dt) @ truth + LQ @ rng.normal(size=6)
            x, P = ekf.predict(x, P, dt, q)
            if polar == "doppler":
                rel = truth[:3] - o
                rate = rel @ (truth[3:] - ov) / np.linalg.norm(rel)
                z = np.append(polar_truth(truth[:3], o), rate) + rng.normal(size=4) * sd
                z_hat, H = ekf.polar_measurement(x, o, ov)
                x, P, nis = ekf.update(x, P, z, z_hat, H, R)
            elif polar:
                z = polar_truth(truth[:3], o) + rng.normal(size=3) * sd
                z_hat, H = ekf.polar_measurement(x, o)
                x, P, nis = ekf.update(x, P, z, z_hat, H, R)
            else:
                z = truth[:3] + rng.normal(size=3) * sd
                z_hat, H = ekf.cartesian_measurement(x, with_velocity=False)
                x, P, nis = ekf.update(x, P, z, z_hat, H, R, angle_rows=())
            nis_all.append(nis)
    mean, dof = float(np.mean(nis_all)), 4 if polar == "doppler" else 3
    assert dof - 0.2 < mean < dof + 0.2, mean  # 3200 samples: sd of the mean ~ 0.04-0.05


def brute_force_assignment_value(d2, gate):
    """max sum(gate - d2) over partial matchings of admissible pairs, by enumeration."""
    t, d = d2.shape
    best = 0.0

    def rec(i, used, value):
        nonlocal best
        if i == t:
            best = max(best, value)
            return
        rec(i + 1, used, value)
        for j in range(d):
            if j not in used and d2[i, j] <= gate[j]:
                rec(i + 1, used | {j}, value + gate[j] - d2[i, j])

    rec(0, frozenset(), 0.0)
    return best


def test_gnn_assign_is_the_optimal_gated_assignment():
    rng = np.random.default_rng(RNG_SEED + 9)
    for _ in range(300):
        t, d = rng.integers(0, 5, size=2)
        d2 = rng.exponential(8.0, size=(t, d))
        d2[rng.random((t, d)) < 0.15] = np.inf
        d2[rng.random((t, d)) < 0.05] = np.nan
        gate = rng.choice([11.345, 16.812], size=d)
        pairs = ekf.gnn_assign(d2, gate)
        rows, cols = [p[0] for p in pairs], [p[1] for p in pairs]
        assert len(set(rows)) == len(rows) and len(set(cols)) == len(cols) and rows == sorted(rows)
        assert all(d2[i, j] <= gate[j] for i, j in pairs)
        value = sum(gate[j] - d2[i, j] for i, j in pairs)
        assert value == pytest.approx(brute_force_assignment_value(d2, gate), abs=1e-9)
        assert ekf.gnn_assign(d2, gate) == pairs  # deterministic


def test_gnn_assign_beats_greedy_nearest_first():
    # greedy takes (0, 0) first and leaves track 1 without its only admissible detection
    assert ekf.gnn_assign(np.array([[1.0, 5.0], [3.0, np.inf]]), 11.345) == [(0, 1), (1, 0)]
    # ties resolve to the lowest indices
    assert ekf.gnn_assign(np.array([[2.0, 2.0], [2.0, 2.0]]), 11.345) == [(0, 0), (1, 1)]
    assert ekf.gnn_assign(np.zeros((0, 3)), 11.345) == [] and ekf.gnn_assign(np.zeros((2, 0)), 1.0) == []
    assert ekf.gnn_assign(np.array([[12.0]]), 11.345) == []


@pytest.mark.parametrize("polar", [True, False])
def test_tracker_kernels_equal_the_model_and_update_functions(polar):
    rng = np.random.default_rng(RNG_SEED + 9)
    o = np.array([10.0, -20.0, 5.0])
    x = np.array([3000.0, 4000.0, 500.0, 10.0, -20.0, 1.0])
    P = random_spd(rng, scale=30.0)
    if polar:
        z_hat, H = ekf.polar_measurement(x, o)
        z, r, rows = z_hat + np.array([5.0, 1e-3, -1e-3]), np.array([25.0, 1e-6, 1e-6]), (1,)
    else:
        z_hat, H = ekf.cartesian_measurement(x, with_velocity=True)
        z, r, rows = z_hat + rng.normal(size=6), np.full(6, 4.0), ()
    x1, P1, nis = ekf.update(x, P, z, z_hat, H, np.diag(r), rows)
    x2, P2 = np.empty(6), np.empty((6, 6))
    assert ekf.measurement_update(x, P, z, r, o, polar, x2, P2)
    assert np.array_equal(x1, x2) and np.array_equal(P1, P2)
    assert ekf.measurement_distance2(x, P, z, r, o, polar) == nis
    # a singular S is refused, not raised
    z0 = np.zeros(3)
    assert not ekf.measurement_update(x, np.zeros((6, 6)), z0, z0, o, False, x2, P2)
    assert ekf.measurement_distance2(x, np.zeros((6, 6)), z0, z0, o, False) == math.inf
    with pytest.raises(np.linalg.LinAlgError):
        ekf.update(x, np.zeros((6, 6)), z0, z0, np.eye(3, 6), np.zeros((3, 3)), ())


def test_scratch_update_equals_update_whatever_the_workspace_held():
    """The tracker's update in a reused workspace (left dirty by other kinds of measurement) is the
    allocating update's and ``update``'s, bit for bit, refusals included (singular S, non-finite P)."""
    rng = np.random.default_rng(RNG_SEED + 11)
    ws = ekf.workspace()
    for array in ws:
        array[...] = rng.normal(size=array.shape) * 1e6
    x1, P1, x2, P2 = np.empty(6), np.empty((6, 6)), np.empty(6), np.empty((6, 6))
    outcomes = set()
    for t in range(600):
        o = rng.normal(size=3) * 100
        x = np.concatenate([o + rng.normal(size=3) * 3000, rng.normal(size=3) * 30])
        P = random_spd(rng, scale=rng.choice([1e-3, 30.0, 1e4]))
        if t % 10 == 0:
            P[rng.integers(6), rng.integers(6)] = rng.choice([np.inf, np.nan])
        polar, m = [(True, 3), (False, 3), (False, 6)][t % 3]
        if polar:
            z_hat, H = ekf.polar_measurement(x, o)
            z, r, rows = z_hat + rng.normal(size=3) * [5.0, 1e-3, 1e-3], np.array([25.0, 1e-6, 1e-6]), (1,)
        else:
            z_hat, H = ekf.cartesian_measurement(x, m == 6)
            z, r, rows = z_hat + rng.normal(size=m), np.full(m, 4.0), ()
        if t % 7 == 0:
            P, r = np.zeros((6, 6)), np.zeros(m)  # S singular
        ok = ekf.measurement_update_ws(x, P, z, r, o, polar, ws, x1, P1)
        assert ok == ekf.measurement_update(x, P, z, r, o, polar, x2, P2)
        outcomes.add(ok)
        if ok:
            assert np.array_equal(x1, x2) and np.array_equal(P1, P2)
            x3, P3, nis = ekf.update(x, P, z, z_hat, H, np.diag(r), rows)
            assert np.array_equal(x1, x3) and np.array_equal(P1, P3)
            assert ekf.measurement_distance2(x, P, z, r, o, polar) == nis
    assert outcomes == {False, True}


def test_gnn_solve_gives_each_row_its_column_or_minus_one():
    assert ekf.gnn_solve(np.array([[1.0, 5.0], [3.0, np.inf]]), np.full(2, 11.345)).tolist() == [1, 0]
    assert ekf.gnn_solve(np.array([[12.0], [1.0], [np.nan]]), np.array([11.345])).tolist() == [-1, 0, -1]
    assert ekf.gnn_solve(np.zeros((2, 0)), np.zeros(0)).tolist() == [-1, -1]


def _fused_dot(a, b):
    """``Σ a_k b_k`` accumulated from +0, each ``a_k b_k + s`` rounded once (exact rationals; IEEE zero signs)."""
    s = 0.0
    for x, y in zip(a, b):
        exact = Fraction(x) * Fraction(y) + Fraction(s)
        negative_zeros = math.copysign(1.0, x) * math.copysign(1.0, y) < 0 and math.copysign(1.0, s) < 0
        s = float(exact) if exact else (-0.0 if negative_zeros else 0.0)
    return s


def test_polar_init_covariance_is_the_fused_product_numpy_computed():
    """``J R Jᵀ`` by fused multiply-adds from +0, the second product added to a zeroed output, as the
    numpy ``@`` (OpenBLAS) that the service used before the tracker was compiled: tracks started by the
    compiled tracker are the recorded ones, bit for bit."""
    rng = np.random.default_rng(RNG_SEED + 10)
    for _ in range(100):
        z = np.array([rng.uniform(100, 9000), rng.choice([0.0, -0.0, rng.uniform(-3.1, 3.1)]),
                      rng.choice([0.0, -0.0, rng.uniform(-1.5, 1.5)])])
        o = rng.normal(size=3) * 100
        R = random_spd(rng, n=3, scale=rng.choice([1e-3, 10.0]))
        x, P = ekf.init_from_polar(z, R, o, velocity_std=70.0)
        p, J = ekf.polar_to_cartesian(z, o)
        JR = [[_fused_dot(J[i], R[:, j]) for j in range(3)] for i in range(3)]
        JRJ = [[0.0 + _fused_dot(JR[i], J[j]) for j in range(3)] for i in range(3)]
        expected = np.array([[0.5 * (JRJ[i][j] + JRJ[j][i]) for j in range(3)] for i in range(3)])
        assert np.array_equal(P[:3, :3], expected) and np.array_equal(np.signbit(P[:3, :3]), np.signbit(expected))
        np.testing.assert_allclose(P[:3, :3], J @ R @ J.T, rtol=1e-12, atol=1e-12 * np.abs(P[:3, :3]).max())
        assert np.array_equal(x, np.concatenate([p, np.zeros(3)])) and not P[:3, 3:].any()


def test_polar_measurement_with_range_rate_values_and_jacobian_match_finite_differences():
    rng = np.random.default_rng(RNG_SEED + 40)
    for _ in range(50):
        o, ov = rng.uniform(-1000, 1000, 3), rng.uniform(-50, 50, 3)
        x = np.concatenate([o + rng.uniform(-5000, 5000, 3), rng.uniform(-60, 60, 3)])
        z_hat, H = ekf.polar_measurement(x, o, ov)
        rel = x[:3] - o
        assert z_hat.shape == (4,) and H.shape == (4, 6)
        assert z_hat[3] == pytest.approx(rel @ (x[3:] - ov) / np.linalg.norm(rel), rel=1e-12)
        np.testing.assert_array_equal(z_hat[:3], ekf.polar_measurement(x, o)[0])
        fd = np.zeros((4, 6))
        h = 1e-3
        for j in range(6):
            dx = np.zeros(6)
            dx[j] = h
            d = ekf.polar_measurement(x + dx, o, ov)[0] - ekf.polar_measurement(x - dx, o, ov)[0]
            d[1] = (d[1] + math.pi) % (2 * math.pi) - math.pi
            fd[:, j] = d / (2 * h)
        np.testing.assert_allclose(H, fd, rtol=1e-6, atol=1e-10)


def test_init_from_a_range_rate_knows_the_radial_velocity_only():
    """The prior N(0, s I) conditioned on one range rate: v = c y r̂, P_vv = s (I - c r̂ r̂ᵀ), c = s / (s + q)."""
    o = np.array([10.0, -20.0, 30.0, 35.0, 5.0, -1.0])
    z = np.array([2000.0, 0.8, 0.2, -70.0])
    R = np.diag([15.0**2, 1e-5, 1e-5, 0.5**2])
    s = 100.0**2
    x, P = ekf.init_from_polar(z, R, o, 100.0)
    x3, P3 = ekf.init_from_polar(z[:3], R[:3, :3], o[:3], 100.0)
    np.testing.assert_array_equal(x[:3], x3[:3])
    np.testing.assert_array_equal(P[:3, :3], P3[:3, :3])
    los = (x[:3] - o[:3]) / np.linalg.norm(x[:3] - o[:3])
    c = s / (s + 0.25)
    np.testing.assert_allclose(x[3:], c * (-70.0 + los @ o[3:]) * los, rtol=1e-12)
    np.testing.assert_allclose(P[3:, 3:], s * (np.eye(3) - c * np.outer(los, los)), rtol=1e-12, atol=1e-9)
    assert math.sqrt(los @ P[3:, 3:] @ los) == pytest.approx(0.5, rel=1e-3)  # the radial sigma: the Doppler's
    assert (los @ x[3:]) - los @ o[3:] == pytest.approx(-70.0, abs=0.01)  # the measured range rate, recovered
    with pytest.raises(ValueError, match="observer_pos"):
        ekf.init_from_polar(z, R, o[:3], 100.0)


def test_a_doppler_track_updates_with_its_range_rate():
    """A 4-component polar update moves the radial velocity toward the measured range rate (and is refused by
    nothing finite)."""
    o = np.array([0.0, 0.0, 1000.0, 40.0, 0.0, 0.0])
    x = np.array([3000.0, 0.0, 1000.0, 0.0, 0.0, 0.0])
    P = np.diag([100.0, 100.0, 100.0, 2500.0, 2500.0, 2500.0])
    z_hat, H = ekf.polar_measurement(x, o[:3], o[3:])
    assert z_hat[3] == pytest.approx(-40.0)  # a still target dead ahead closes at the own speed
    z = np.array([3000.0, math.pi / 2, 0.0, -100.0])  # it closes at 100 m/s: it flies at 60 m/s toward the UAV
    x_new, P_new, _ = ekf.update(x, P, z, z_hat, H, np.diag([225.0, 1e-6, 1e-6, 1.0]))
    assert x_new[3] == pytest.approx(-60.0, abs=0.1) and P_new[3, 3] < 1.01
    assert abs(x_new[4]) < 1e-6 and abs(x_new[5]) < 1e-6
