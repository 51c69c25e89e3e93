"""Extended Kalman filter for a constant-velocity target: pure functions.

filterpy-style: every function takes the state ``x`` (6,) and covariance
``P`` (6, 6) and returns new ones; ``dt`` is explicit; nothing holds state
and no input array is modified.

The maths is in ``@njit(cache=True)`` kernels with explicit loops over the
6x6 matrices: a tracker holds a few tracks per vehicle, so numpy's per-call
dispatch (about 1 us per operation on a 6x6 array) would cost far more than
the arithmetic. The public functions are thin wrappers that validate shapes
and allocate the outputs; the tracker (:mod:`services.kernels.tracker`)
calls the kernels (:func:`predict_batch`, :func:`measurement_update_ws`,
the gating :func:`gate_model` / :func:`gate_factor` / :func:`gate_distance`,
:func:`polar_init`, :func:`cartesian_init`, :func:`gnn_solve`) directly,
from compiled code, with arrays it has already checked and one scratch
:func:`workspace` per scan.

State ``x = [x, y, z, vx, vy, vz]``: ENU position (m) and velocity (m/s) in
the absolute scenario frame.

Measurement models return ``(z_hat, H)``, the predicted measurement and its
Jacobian with respect to ``x``:

* :func:`polar_measurement` — radar: ``(range, azimuth, elevation)`` of the
  target position relative to the observer, azimuth clockwise from north in
  (−π, π] (``atan2(e, n)``), elevation above the local horizontal
  (``atan2(u, hypot(e, n))``), as in ``schemas.messages.Detection``;
* :func:`cartesian_measurement` — ADS-B / perfect sensor: position, or
  position and velocity.

:func:`update` is the Joseph-form update, which stays positive
semi-definite with a sub-optimal or rounded gain; angle components of the
innovation are wrapped to (−π, π] so an azimuth measured at +179.9° against
a prediction at −179.9° is a 0.2° innovation, not 359.8°.
"""

from __future__ import annotations

import math

import numpy as np
from numba import types
from numba.extending import intrinsic

from .angles import wrap_pi_row
from .jit import njit

__all__ = [
    "STATE_DIM",
    "cartesian_init",
    "cartesian_measurement",
    "cv_process_noise",
    "cv_transition",
    "gate_distance",
    "gate_factor",
    "gate_model",
    "gnn_assign",
    "gnn_solve",
    "init_from_cartesian",
    "init_from_polar",
    "innovation",
    "measurement_distance2",
    "measurement_update",
    "measurement_update_ws",
    "polar_init",
    "polar_measurement",
    "polar_to_cartesian",
    "predict",
    "predict_batch",
    "predict_many",
    "projected_update",
    "update",
    "workspace",
    "workspace_of",
    "workspaces",
    "wrap_angles",
]

STATE_DIM = 6
TWO_PI = 2.0 * math.pi
_MIN_HORIZONTAL_M = 1e-9
"""Horizontal range below which the azimuth Jacobian is evaluated at this
distance instead (target straight above/below the observer: the azimuth is
undefined there and its derivative unbounded; the clamp keeps H finite)."""

_POLAR_ANGLE_ROWS = np.array([1], dtype=np.int64)  # azimuth
_NO_ANGLE_ROWS = np.empty(0, dtype=np.int64)


def _check_dt(dt: float, accel_psd: float) -> tuple[float, float]:
    dt, q = float(dt), float(accel_psd)
    if not (math.isfinite(dt) and dt >= 0.0):
        raise ValueError(f"dt must be finite and >= 0, got {dt!r}")
    if not (math.isfinite(q) and q >= 0.0):
        raise ValueError(f"accel_psd must be finite and >= 0, got {q!r}")
    return dt, q


def _state(x, name: str = "x") -> np.ndarray:
    arr = np.ascontiguousarray(x, dtype=np.float64)
    if arr.shape != (STATE_DIM,):
        raise ValueError(f"{name}: expected shape (6,), got {arr.shape}")
    return arr


def _cov(P, name: str = "P") -> np.ndarray:
    arr = np.ascontiguousarray(P, dtype=np.float64)
    if arr.shape != (STATE_DIM, STATE_DIM):
        raise ValueError(f"{name}: expected shape (6, 6), got {arr.shape}")
    return arr


# --------------------------------------------------------------------------
# Small dense linear algebra (njit; the matrices are at most 6x6)
# --------------------------------------------------------------------------
# The kernels write into caller-owned scratch, so a tracker's scan allocates
# once, not at every product (numba's small-array allocations cost more than
# the arithmetic of a 6x6 product). Every sum starts from +0 and adds its
# terms in index order, the order the allocating products had.
_H, _HP, _S0, _S, _KT, _K, _A, _AP, _KR, _R, _COL = range(11)
_Z_HAT, _NU = range(2)


@njit(cache=True)
def workspaces(count):
    """``count`` scratch areas of the update and gating kernels, stacked (one each: :func:`workspace_of`)."""
    return (np.empty((count, 11, STATE_DIM, STATE_DIM)), np.empty((count, 2, STATE_DIM)),
            np.empty((count, STATE_DIM), np.int64))


@njit(cache=True)
def workspace_of(stack, a):
    """Scratch area ``a`` of :func:`workspaces`: ``(mats (11, 6, 6), vecs (2, 6), piv (6,))``."""
    return stack[0][a], stack[1][a], stack[2][a]


@njit(cache=True)
def workspace():
    """One scratch area of the update and gating kernels (:func:`workspace_of`)."""
    return workspace_of(workspaces(1), 0)


@njit(cache=True)
def _product(A, B, n, k, m, out):
    """``out[:n, :m] = A[:n, :k] B[:k, :m]``."""
    for i in range(n):
        for j in range(m):
            s = 0.0
            for q in range(k):
                s += A[i, q] * B[q, j]
            out[i, j] = s


@njit(cache=True)
def _product_t(A, B, n, k, m, out):
    """``out[:n, :m] = A[:n, :k] B[:m, :k]ᵀ``."""
    for i in range(n):
        for j in range(m):
            s = 0.0
            for q in range(k):
                s += A[i, q] * B[j, q]
            out[i, j] = s


@njit(cache=True)
def _symmetrise(M, n):
    """``M = (M + Mᵀ)/2`` on ``M[:n, :n]`` in place: exactly symmetric, bit for bit."""
    for i in range(n):
        for j in range(i, n):
            M[i, j] = M[j, i] = 0.5 * (M[i, j] + M[j, i])


@njit(cache=True)
def _lu_into(LU, n, piv):
    """LU factorisation with partial pivoting (as LAPACK ``getrf``) of ``LU[:n, :n]`` in place.

    False when a pivot is exactly zero (singular: where
    ``numpy.linalg.solve`` raises).
    """
    for c in range(n):
        p = c
        for i in range(c + 1, n):
            if abs(LU[i, c]) > abs(LU[p, c]):
                p = i
        piv[c] = p
        if LU[p, c] == 0.0:
            return False
        if p != c:
            for j in range(n):
                LU[c, j], LU[p, j] = LU[p, j], LU[c, j]
        for i in range(c + 1, n):
            LU[i, c] /= LU[c, c]
            f = LU[i, c]
            for j in range(c + 1, n):
                LU[i, j] -= f * LU[c, j]
    return True


@njit(cache=True)
def _lu_solve_into(LU, piv, n, X, k):
    """``X[:n, :k] = A⁻¹ X[:n, :k]`` in place, from :func:`_lu_into` of A."""
    for c in range(n):
        p = piv[c]
        if p != c:
            for j in range(k):
                X[c, j], X[p, j] = X[p, j], X[c, j]
    for j in range(k):
        for i in range(n):
            s = X[i, j]
            for q in range(i):
                s -= LU[i, q] * X[q, j]
            X[i, j] = s
        for i in range(n - 1, -1, -1):
            s = X[i, j]
            for q in range(i + 1, n):
                s -= LU[i, q] * X[q, j]
            X[i, j] = s / LU[i, i]


@njit(cache=True)
def _nis_into(m, ws):
    """``νᵀ S⁻¹ ν`` of the workspace's ν and factorised S (:func:`_lu_into` in ``mats[_S]``)."""
    mats, vecs, piv = ws
    nu, w = vecs[_NU], mats[_COL]
    for k in range(m):
        w[k, 0] = nu[k]
    _lu_solve_into(mats[_S], piv, m, w, 1)
    d2 = 0.0
    for k in range(m):
        d2 += nu[k] * w[k, 0]
    return d2


@njit(cache=True)
def _all_finite(a):
    for v in a.flat:
        if not math.isfinite(v):
            return False
    return True


def wrap_angles(v: np.ndarray, rows) -> np.ndarray:
    """A copy of ``v`` with the components ``rows`` wrapped to (−π, π]."""
    out = np.array(v, dtype=np.float64)
    for i in rows:
        out[i] = wrap_pi_row(out[i])
    return out


# --------------------------------------------------------------------------
# Motion model: constant velocity driven by white acceleration
# --------------------------------------------------------------------------
@njit(cache=True)
def _transition(dt):
    F = np.eye(STATE_DIM)
    for i in range(3):
        F[i, i + 3] = dt
    return F


@njit(cache=True)
def _process_noise(dt, q):
    Q = np.zeros((STATE_DIM, STATE_DIM))
    pp, pv, vv = q * dt**3 / 3.0, q * dt**2 / 2.0, q * dt
    for i in range(3):
        Q[i, i] = pp
        Q[i, i + 3] = Q[i + 3, i] = pv
        Q[i + 3, i + 3] = vv
    return Q


def cv_transition(dt: float) -> np.ndarray:
    """F (6, 6) of the constant-velocity model: ``p' = p + dt v``, ``v' = v``."""
    dt, _ = _check_dt(dt, 0.0)
    return _transition(dt)


def cv_process_noise(dt: float, accel_psd: float) -> np.ndarray:
    """Q (6, 6) of continuous white acceleration of spectral density ``accel_psd`` (m²/s³).

    The exact discretisation of the CV model, per axis independently:
    ``q [[dt³/3, dt²/2], [dt²/2, dt]]`` on (position, velocity); the axes are
    uncorrelated. The velocity variance grows by ``q dt`` per step, so
    ``q = σ_a² τ`` for manoeuvres of acceleration σ_a lasting about τ.
    """
    return _process_noise(*_check_dt(dt, accel_psd))


@njit(cache=True)
def predict_batch(X, P, dt, accel_psd, X_out, P_out):
    """Rows of the CV prediction into ``X_out`` (N, 6), ``P_out`` (N, 6, 6); no checks.

    The outputs may be the inputs (a prediction in place). ``dt >= 0`` and
    ``accel_psd >= 0`` are the caller's to guarantee (the public
    :func:`predict_many` checks them).
    """
    F = _transition(dt)
    Q = _process_noise(dt, accel_psd)
    x, FP = np.empty(STATE_DIM), np.empty((STATE_DIM, STATE_DIM))
    for n in range(X.shape[0]):
        for i in range(STATE_DIM):
            s = 0.0
            for j in range(STATE_DIM):
                s += F[i, j] * X[n, j]
            x[i] = s
        X_out[n] = x
        _product(F, P[n], STATE_DIM, STATE_DIM, STATE_DIM, FP)
        M = P_out[n]
        _product_t(FP, F, STATE_DIM, STATE_DIM, STATE_DIM, M)
        for i in range(STATE_DIM):
            for j in range(STATE_DIM):
                M[i, j] += Q[i, j]
        _symmetrise(M, STATE_DIM)


def predict_many(X, P, dt: float, accel_psd: float) -> tuple[np.ndarray, np.ndarray]:
    """Predict N tracks over the same ``dt``: ``X (N, 6)``, ``P (N, 6, 6)`` → new arrays.

    ``x' = F x``, ``P' = F P Fᵀ + Q`` with :func:`cv_transition` and
    :func:`cv_process_noise`; ``P'`` is symmetrised exactly. Each row's
    result depends only on that row, so a batch equals its rows predicted
    one by one, bit for bit; :func:`predict` is this function on a batch of
    one.
    """
    X = np.ascontiguousarray(X, dtype=np.float64)
    P = np.ascontiguousarray(P, dtype=np.float64)
    if X.ndim != 2 or X.shape[1] != STATE_DIM:
        raise ValueError(f"X: expected shape (N, 6), got {X.shape}")
    if P.shape != (X.shape[0], STATE_DIM, STATE_DIM):
        raise ValueError(f"P: expected shape ({X.shape[0]}, 6, 6), got {P.shape}")
    dt, q = _check_dt(dt, accel_psd)
    X_new, P_new = np.empty_like(X), np.empty_like(P)
    predict_batch(X, P, dt, q, X_new, P_new)
    return X_new, P_new


def predict(x, P, dt: float, accel_psd: float) -> tuple[np.ndarray, np.ndarray]:
    """Predict one track over ``dt`` seconds (see :func:`predict_many`)."""
    X, PP = predict_many(_state(x)[None, :], _cov(P)[None, :, :], dt, accel_psd)
    return X[0], PP[0]


# --------------------------------------------------------------------------
# Measurement models
# --------------------------------------------------------------------------
@njit(cache=True)
def _polar_model(x, o, m, z_hat, H):
    """``z_hat`` (m,) and ``H`` (rows 0..m-1) of :func:`polar_measurement` into the given arrays, unchecked.

    m = 3 (range, azimuth, elevation from ``o[:3]``) or 4 (and the range rate, relative to ``o[3:6]``).
    """
    e, n, u = x[0] - o[0], x[1] - o[1], x[2] - o[2]
    rho = math.hypot(e, n)
    r = math.sqrt(rho * rho + u * u)
    az = math.atan2(e, n)
    if az <= -math.pi:  # atan2(−0.0, n < 0) = −π: the convention is (−π, π]
        az += TWO_PI
    el = math.atan2(u, rho)
    rho_c = max(rho, _MIN_HORIZONTAL_M)
    r_c = max(r, _MIN_HORIZONTAL_M)
    for i in range(3):
        for j in range(STATE_DIM):
            H[i, j] = 0.0
    H[0, 0], H[0, 1], H[0, 2] = e / r_c, n / r_c, u / r_c
    H[1, 0], H[1, 1] = n / (rho_c * rho_c), -e / (rho_c * rho_c)
    k = 1.0 / (r_c * r_c * rho_c)
    H[2, 0], H[2, 1], H[2, 2] = -e * u * k, -n * u * k, rho * rho * k
    z_hat[0], z_hat[1], z_hat[2] = r, az, el
    if m == 4:
        de, dn, du = x[3] - o[3], x[4] - o[4], x[5] - o[5]
        rate = (e * de + n * dn + u * du) / r_c
        for j in range(STATE_DIM):
            H[3, j] = 0.0
        H[3, 0], H[3, 1], H[3, 2] = (de - rate * e / r_c) / r_c, (dn - rate * n / r_c) / r_c, (du - rate * u / r_c) / r_c
        H[3, 3], H[3, 4], H[3, 5] = e / r_c, n / r_c, u / r_c
        z_hat[3] = rate


@njit(cache=True)
def _cartesian_model(x, m, z_hat, H):
    """``z_hat`` (m,) and ``H`` (rows 0..m-1) of :func:`cartesian_measurement`, m = 3 or 6, unchecked."""
    for i in range(m):
        z_hat[i] = x[i]
        for j in range(STATE_DIM):
            H[i, j] = 1.0 if i == j else 0.0


def polar_measurement(x, observer_pos, observer_vel=None) -> tuple[np.ndarray, np.ndarray]:
    """``z_hat = (range, azimuth, elevation)`` of ``x``'s position from ``observer_pos``, and H (3, 6).

    With ``observer_vel`` also the range rate ``ṙ = (p − o) · (v − v_o) / r`` (a pulse-Doppler radar's
    radial velocity): ``z_hat`` (4,), H (4, 6) with ``∂ṙ/∂p = ((v − v_o) − ṙ r̂) / r`` and ``∂ṙ/∂v = r̂``.

    With ``(e, n, u) = p − o``, ``ρ = hypot(e, n)``, ``r = |p − o|``:
    ``az = atan2(e, n)`` in (−π, π], ``el = atan2(u, ρ)``, and the analytic
    Jacobian (zero on the velocity columns)::

        ∂r/∂p  = (e, n, u) / r
        ∂az/∂p = (n, −e, 0) / ρ²
        ∂el/∂p = (−e u, −n u, ρ²) / (r² ρ)

    Near the singular geometries the denominators are clamped: ``ρ`` to
    1e-9 m (target overhead: azimuth undefined) and ``r`` likewise (target at
    the observer), so H stays finite; the tracker never relies on H there.
    """
    x = _state(x)
    o = np.ascontiguousarray(observer_pos, dtype=np.float64)
    if o.shape != (3,):
        raise ValueError(f"observer_pos: expected shape (3,), got {o.shape}")
    m = 3
    if observer_vel is not None:
        ov = np.ascontiguousarray(observer_vel, dtype=np.float64)
        if ov.shape != (3,):
            raise ValueError(f"observer_vel: expected shape (3,), got {ov.shape}")
        o, m = np.concatenate((o, ov)), 4
    z_hat, H = np.empty(m), np.empty((m, STATE_DIM))
    _polar_model(x, o, m, z_hat, H)
    return z_hat, H


def cartesian_measurement(x, with_velocity: bool) -> tuple[np.ndarray, np.ndarray]:
    """Position (3,) — or position and velocity (6,) — of ``x``, and the selection matrix H."""
    m = STATE_DIM if with_velocity else 3
    z_hat, H = np.empty(m), np.empty((m, STATE_DIM))
    _cartesian_model(_state(x), m, z_hat, H)
    return z_hat, H


@njit(cache=True)
def _polar_to_cartesian(z, o):
    """``(p, J)`` of :func:`polar_to_cartesian`, unchecked."""
    r, az, el = z[0], z[1], z[2]
    ca, sa, ce, se = math.cos(az), math.sin(az), math.cos(el), math.sin(el)
    p = np.empty(3)
    p[0], p[1], p[2] = o[0] + r * (ce * sa), o[1] + r * (ce * ca), o[2] + r * se
    J = np.empty((3, 3))
    J[0, 0], J[0, 1], J[0, 2] = ce * sa, r * ce * ca, -r * se * sa
    J[1, 0], J[1, 1], J[1, 2] = ce * ca, -r * ce * sa, -r * se * ca
    J[2, 0], J[2, 1], J[2, 2] = se, 0.0, r * ce
    return p, J


def polar_to_cartesian(z, observer_pos) -> tuple[np.ndarray, np.ndarray]:
    """Absolute position of a polar measurement ``z = (r, az, el)`` and the Jacobian ∂p/∂z (3, 3).

    ``p = o + r (cos el sin az, cos el cos az, sin el)``: the inverse of
    :func:`polar_measurement`.
    """
    z = np.ascontiguousarray(z, dtype=np.float64)
    o = np.ascontiguousarray(observer_pos, dtype=np.float64)
    if z.shape != (3,) or o.shape != (3,):
        raise ValueError(f"z and observer_pos: expected shape (3,), got {z.shape} and {o.shape}")
    return _polar_to_cartesian(z, o)


# --------------------------------------------------------------------------
# Update
# --------------------------------------------------------------------------
@njit(cache=True)
def _residual(z, z_hat, m, angle_rows, nu):
    """``nu[:m] = z − z_hat`` with the components ``angle_rows`` wrapped to (−π, π]."""
    for i in range(m):
        nu[i] = z[i] - z_hat[i]
    for i in angle_rows:
        nu[i] = wrap_pi_row(nu[i])


@njit(cache=True)
def _project(P, H, m, ws):
    """``H P`` and ``H P Hᵀ`` into the workspace: the track's part of S, shared by its measurements of one model."""
    mats = ws[0]
    _product(H, P, m, STATE_DIM, STATE_DIM, mats[_HP])
    _product_t(mats[_HP], H, m, STATE_DIM, m, mats[_S0])


@njit(cache=True)
def _noise(R, m, ws):
    """``S = H P Hᵀ + R`` (after :func:`_project`), symmetrised exactly, into ``mats[_S]``."""
    mats = ws[0]
    S0, S = mats[_S0], mats[_S]
    for i in range(m):
        for j in range(m):
            S[i, j] = S0[i, j] + R[i, j]
    _symmetrise(S, m)


@njit(cache=True)
def _update_into(x, P, z, z_hat, H, R, m, angle_rows, ws, x_out, P_out):
    """The Joseph-form update of :func:`update` into ``x_out``, ``P_out``; False when S is singular.

    The outputs are then unspecified. The workspace keeps ν and the factorised
    S (for :func:`_nis_into`). ``x_out``, ``P_out`` may be ``x``, ``P``.
    """
    _project(P, H, m, ws)
    return _update_projected(x, P, z, z_hat, H, R, m, angle_rows, ws, x_out, P_out)


@njit(cache=True)
def _update_projected(x, P, z, z_hat, H, R, m, angle_rows, ws, x_out, P_out):
    """:func:`_update_into` with ``H P Hᵀ`` already in the workspace (:func:`_project` of ``P`` and ``H``)."""
    mats, vecs, piv = ws
    nu = vecs[_NU]
    _residual(z, z_hat, m, angle_rows, nu)
    _noise(R, m, ws)
    if not _lu_into(mats[_S], m, piv):
        return False
    KT, K, A, AP, KR = mats[_KT], mats[_K], mats[_A], mats[_AP], mats[_KR]
    _product_t(H, P, m, STATE_DIM, STATE_DIM, KT)
    _lu_solve_into(mats[_S], piv, m, KT, STATE_DIM)  # S⁻¹ H Pᵀ = Kᵀ: K = P Hᵀ S⁻¹
    for i in range(STATE_DIM):
        for k in range(m):
            K[i, k] = KT[k, i]
    _product(K, H, STATE_DIM, m, STATE_DIM, A)
    for i in range(STATE_DIM):
        for j in range(STATE_DIM):
            A[i, j] = -A[i, j]
        A[i, i] += 1.0
    _product(A, P, STATE_DIM, STATE_DIM, STATE_DIM, AP)
    _product(K, R, STATE_DIM, m, m, KR)
    for i in range(STATE_DIM):
        s = 0.0
        for k in range(m):
            s += K[i, k] * nu[k]
        x_out[i] = x[i] + s
    _product_t(AP, A, STATE_DIM, STATE_DIM, STATE_DIM, P_out)
    for i in range(STATE_DIM):
        for j in range(STATE_DIM):
            s = 0.0
            for k in range(m):
                s += KR[i, k] * K[j, k]
            P_out[i, j] += s
    _symmetrise(P_out, STATE_DIM)
    return True


@njit(cache=True)
def _innovation(P, z, z_hat, H, R, angle_rows):
    """``(ν, S)`` of :func:`innovation`, unchecked (m <= 6)."""
    m = z.shape[0]
    ws = workspace()
    _residual(z, z_hat, m, angle_rows, ws[1][_NU])
    _project(P, H, m, ws)
    _noise(R, m, ws)
    return ws[1][_NU, :m].copy(), ws[0][_S, :m, :m].copy()


@njit(cache=True)
def _update(x, P, z, z_hat, H, R, angle_rows, x_out, P_out):
    """:func:`_update_into` with its own workspace; ``(ok, nis)``."""
    m = z.shape[0]
    ws = workspace()
    if not _update_into(x, P, z, z_hat, H, R, m, angle_rows, ws, x_out, P_out):
        return False, math.nan
    return True, _nis_into(m, ws)


def _measurement_arrays(P, z, z_hat, H, R, angle_rows):
    """The inputs of :func:`innovation` / :func:`update` as checked contiguous float64 arrays."""
    P = _cov(P)
    z = np.ascontiguousarray(z, dtype=np.float64)
    z_hat = np.ascontiguousarray(z_hat, dtype=np.float64)
    H = np.ascontiguousarray(H, dtype=np.float64)
    R = np.ascontiguousarray(R, dtype=np.float64)
    m = z.shape[0] if z.ndim == 1 and z.shape[0] <= STATE_DIM else -1
    if m < 0 or z_hat.shape != (m,) or H.shape != (m, STATE_DIM) or R.shape != (m, m):
        raise ValueError(
            f"expected z (m,) with m <= 6, z_hat (m,), H (m, 6), R (m, m); "
            f"got {z.shape}, {z_hat.shape}, {H.shape}, {R.shape}"
        )
    return P, z, z_hat, H, R, np.asarray(angle_rows, dtype=np.int64).reshape(-1)


def innovation(P, z, z_hat, H, R, angle_rows=(1,)) -> tuple[np.ndarray, np.ndarray]:
    """Innovation ``ν = z − z_hat`` (``angle_rows`` wrapped to (−π, π]) and its covariance ``S = H P Hᵀ + R``.

    ``S`` is symmetrised exactly. ``νᵀ S⁻¹ ν`` is the squared Mahalanobis
    distance a gate compares with a chi-square quantile.
    """
    return _innovation(*_measurement_arrays(P, z, z_hat, H, R, angle_rows))


def update(x, P, z, z_hat, H, R, angle_rows=(1,)) -> tuple[np.ndarray, np.ndarray, float]:
    """Kalman update; returns ``(x, P, nis)``.

    ``K = P Hᵀ S⁻¹`` (by a linear solve: LU with partial pivoting, S is
    never inverted), ``x' = x + K ν``, and the Joseph form
    ``P' = (I − K H) P (I − K H)ᵀ + K R Kᵀ``, symmetrised exactly.
    ``nis = νᵀ S⁻¹ ν`` is the normalised innovation squared: chi-square with
    ``len(z)`` degrees of freedom when the filter is consistent.
    ``angle_rows`` are the components of ``z`` that are angles to wrap
    (azimuth, row 1, for :func:`polar_measurement`; ``()`` for cartesian).
    Raises ``numpy.linalg.LinAlgError`` if S is singular (R = 0 with a
    degenerate P): give measurements a non-zero noise floor.
    """
    x = _state(x)
    x_new, P_new = np.empty(STATE_DIM), np.empty((STATE_DIM, STATE_DIM))
    ok, nis = _update(x, *_measurement_arrays(P, z, z_hat, H, R, angle_rows), x_new, P_new)
    if not ok:
        raise np.linalg.LinAlgError("Singular matrix")
    return x_new, P_new, nis


@njit(cache=True)
def _angle_rows(polar):
    """The components of a polar (azimuth) or cartesian (none) measurement to wrap."""
    return _POLAR_ANGLE_ROWS if polar else _NO_ANGLE_ROWS


@njit(cache=True)
def _diagonal(r, m, ws):
    """``R = diag(r)`` (m x m) into the workspace; returns it."""
    R = ws[0][_R]
    for i in range(m):
        for j in range(m):
            R[i, j] = r[i] if i == j else 0.0
    return R


@njit(cache=True)
def gate_model(x, P, m, observer, polar, ws):
    """The model of track (x, P) for measurements of ``m`` components, and ``H P Hᵀ``, into ``ws``.

    The model is :func:`polar_measurement` from ``observer`` when ``polar``,
    else :func:`cartesian_measurement`. The track's distances to many
    detections share it (and :func:`gate_factor` while their variances are
    equal), and so does its update (:func:`projected_update`): each is
    :func:`measurement_distance2`'s or :func:`measurement_update`'s, bit for
    bit.
    """
    mats, vecs, _ = ws
    if polar:
        _polar_model(x, observer, m, vecs[_Z_HAT], mats[_H])
    else:
        _cartesian_model(x, m, vecs[_Z_HAT], mats[_H])
    _project(P, mats[_H], m, ws)


@njit(cache=True)
def projected_update(x, P, z, r, polar, ws, x_out, P_out):
    """:func:`measurement_update_ws` once :func:`gate_model` put (x, P)'s model for ``z`` in ``ws``.

    :func:`gate_factor` and :func:`gate_distance` leave that model in place:
    a track gated against a detection is updated with it as from scratch.
    """
    m = z.shape[0]
    ok = _update_projected(x, P, z, ws[1][_Z_HAT], ws[0][_H], _diagonal(r, m, ws), m, _angle_rows(polar), ws,
                           x_out, P_out)
    return ok and _all_finite(x_out) and _all_finite(P_out)


@njit(cache=True)
def measurement_update_ws(x, P, z, r, observer, polar, ws, x_out, P_out):
    """:func:`measurement_update` in the scratch ``ws`` of :func:`workspace` (nothing allocated)."""
    gate_model(x, P, z.shape[0], observer, polar, ws)
    return projected_update(x, P, z, r, polar, ws, x_out, P_out)


@njit(cache=True)
def measurement_update(x, P, z, r, observer, polar, x_out, P_out):
    """A tracker's update: model, Joseph update with ``R = diag(r)``, into ``x_out``, ``P_out``; no checks.

    The model is :func:`polar_measurement` from ``observer`` when ``polar``,
    else :func:`cartesian_measurement` of ``len(z)`` (3 or 6) components
    (``observer`` is then unused). Returns False when the update is refused:
    S singular, or a result that is not finite (overflow). The result is
    :func:`update`'s, bit for bit (the same products in the same order).
    """
    return measurement_update_ws(x, P, z, r, observer, polar, workspace(), x_out, P_out)


@njit(cache=True)
def gate_factor(r, m, ws):
    """``S = H P Hᵀ + diag(r)`` factorised in ``ws`` (after :func:`gate_model`); False when S is singular."""
    _noise(_diagonal(r, m, ws), m, ws)
    return _lu_into(ws[0][_S], m, ws[2])


@njit(cache=True)
def gate_distance(z, m, polar, ws):
    """``νᵀ S⁻¹ ν`` of measurement ``z`` with the factorised S of :func:`gate_factor`; ``inf`` if not finite."""
    _residual(z, ws[1][_Z_HAT], m, _angle_rows(polar), ws[1][_NU])
    d2 = _nis_into(m, ws)
    return d2 if math.isfinite(d2) else math.inf


@njit(cache=True)
def measurement_distance2(x, P, z, r, observer, polar):
    """Squared Mahalanobis distance ``νᵀ S⁻¹ ν`` of a measurement (as :func:`measurement_update`) from a track.

    ``inf`` when it is undefined (S singular) or not finite.
    """
    m = z.shape[0]
    ws = workspace()
    gate_model(x, P, m, observer, polar, ws)
    if not gate_factor(r, m, ws):
        return math.inf
    return gate_distance(z, m, polar, ws)


@njit(cache=True)
def finite_track(x, P):
    """Whether every component of ``x`` and ``P`` is finite."""
    return _all_finite(x) and _all_finite(P)


# --------------------------------------------------------------------------
# Track initialisation
# --------------------------------------------------------------------------
@intrinsic
def _fma(typingctx, a, b, c):
    """``a b + c`` rounded once (LLVM ``llvm.fma``, exact in software where the CPU has no FMA)."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):
        return builder.fma(*args)

    return sig, codegen


@njit(cache=True)
def _mul_fma(A, B, out):
    """``A B`` into ``out`` (3x3), each sum accumulated from +0 by fused multiply-adds.

    The arithmetic of numpy's ``@`` (OpenBLAS dgemm, FMA kernels) on 3x3
    matrices, which :func:`init_from_polar` used before it was compiled, so
    the tracks it starts are the same bit for bit (see :func:`polar_init`).
    """
    for i in range(3):
        for j in range(3):
            s = 0.0
            for k in range(3):
                s = _fma(A[i, k], B[k, j], s)
            out[i, j] = s


@njit(cache=True)
def _velocity_block(P, velocity_var):
    """``P[3:, 3:] = I₃ · velocity_var`` (off-diagonal ``0 · var``, as the product with ``eye`` gives)."""
    for i in range(3):
        for j in range(3):
            P[3 + i, 3 + j] = (1.0 if i == j else 0.0) * velocity_var


@njit(cache=True)
def polar_init(z, R, observer, velocity_var, x_out, P_out):
    """:func:`init_from_polar` into ``x_out`` (6,), ``P_out`` (6, 6), with the velocity *variance*; no checks."""
    p, J = _polar_to_cartesian(z, observer)
    JR, JRJ = np.empty((3, 3)), np.empty((3, 3))
    _mul_fma(J, R, JR)
    _mul_fma(JR, J.T, JRJ)
    x_out[:] = 0.0
    x_out[:3] = p
    P_out[:, :] = 0.0
    for i in range(3):
        for j in range(3):
            # numpy's ``JR @ J.T`` (a transposed operand) adds each sum to a
            # zeroed output: a -0.0 sum comes out +0.0.
            P_out[i, j] = 0.0 + JRJ[i, j]
    _velocity_block(P_out, velocity_var)
    if z.shape[0] == 4:
        _range_rate_velocity(z[3], R[3, 3], p, observer, velocity_var, x_out, P_out)
    _symmetrise(P_out, STATE_DIM)


@njit(cache=True)
def _range_rate_velocity(rate, rate_var, p, observer, velocity_var, x_out, P_out):
    """The velocity prior ``N(0, velocity_var I)`` conditioned on one range rate, into ``x_out[3:]``, ``P_out[3:, 3:]``.

    The measured line of sight ``r̂ = (p − o) / |p − o|`` taken as exact: ``y = ṙ + r̂ · v_o = r̂ · v + ε``,
    ``ε ~ N(0, rate_var)``, so with ``c = velocity_var / (velocity_var + rate_var)``: ``v = c y r̂`` and
    ``P_vv = velocity_var (I − c r̂ r̂ᵀ)`` (a scalar Kalman update of the prior; no position-velocity
    correlation is started). The radial velocity is known at once, the cross-range one not.
    """
    e, n, u = p[0] - observer[0], p[1] - observer[1], p[2] - observer[2]
    r = math.sqrt(e * e + n * n + u * u)
    total = velocity_var + rate_var
    if r <= 0.0 or total <= 0.0:
        return
    los = (e / r, n / r, u / r)
    c = velocity_var / total
    y = rate + los[0] * observer[3] + los[1] * observer[4] + los[2] * observer[5]
    for i in range(3):
        x_out[3 + i] = c * y * los[i]
        for j in range(3):
            P_out[3 + i, 3 + j] = velocity_var * ((1.0 if i == j else 0.0) - c * los[i] * los[j])


@njit(cache=True)
def cartesian_init(z, R, velocity_var, x_out, P_out):
    """:func:`init_from_cartesian` of ``len(z)`` (3 or 6) components into ``x_out``, ``P_out``; no checks."""
    m = z.shape[0]
    x_out[:] = 0.0
    x_out[:m] = z
    P_out[:, :] = 0.0
    P_out[:m, :m] = R
    if m == 3:
        _velocity_block(P_out, velocity_var)
    _symmetrise(P_out, STATE_DIM)


def init_from_polar(z, R, observer_pos, velocity_std: float) -> tuple[np.ndarray, np.ndarray]:
    """Initial ``(x, P)`` from one polar measurement ``z = (r, az, el)`` with covariance R (3, 3).

    Position from :func:`polar_to_cartesian`, its covariance ``J R Jᵀ`` (the
    first-order transform through the Jacobian J of the polar→cartesian map);
    velocity zero with ``velocity_std`` (m/s) on each axis, uncorrelated. With a range rate,
    ``z = (r, az, el, ṙ)``, R (4, 4) and ``observer_pos`` the observer's position and velocity (6,), that
    prior is conditioned on ``ṙ`` (:func:`_range_rate_velocity`).
    """
    z = np.ascontiguousarray(z, dtype=np.float64)
    o = np.ascontiguousarray(observer_pos, dtype=np.float64)
    R = np.ascontiguousarray(R, dtype=np.float64)
    m = z.shape[0] if z.ndim == 1 else 0
    if m not in (3, 4) or o.shape != (3 if m == 3 else 6,) or R.shape != (m, m):
        raise ValueError(f"expected z (3,), observer_pos (3,), R (3, 3) or z (4,), observer_pos (6,), R (4, 4); "
                         f"got {z.shape}, {o.shape}, {R.shape}")
    x, P = np.empty(STATE_DIM), np.empty((STATE_DIM, STATE_DIM))
    polar_init(z, R, o, float(velocity_std) ** 2, x, P)
    return x, P


def init_from_cartesian(z, R, velocity_std: float) -> tuple[np.ndarray, np.ndarray]:
    """Initial ``(x, P)`` from a position (3,) or position+velocity (6,) measurement with covariance R.

    A measured velocity is taken with its covariance; without one the
    velocity is zero with ``velocity_std`` (m/s) on each axis.
    """
    z = np.ascontiguousarray(z, dtype=np.float64)
    R = np.ascontiguousarray(R, dtype=np.float64)
    m = z.shape[0] if z.ndim == 1 else -1
    if m not in (3, STATE_DIM) or R.shape != (m, m):
        raise ValueError(f"expected z (3,) or (6,) and R of matching square shape; got {z.shape}, {R.shape}")
    x, P = np.empty(STATE_DIM), np.empty((STATE_DIM, STATE_DIM))
    cartesian_init(z, R, float(velocity_std) ** 2, x, P)
    return x, P


# --------------------------------------------------------------------------
# Data association
# --------------------------------------------------------------------------
def gnn_assign(d2, gate) -> list[tuple[int, int]]:
    """Global-nearest-neighbour assignment of T tracks (rows) to D detections (columns).

    ``d2`` (T, D) holds squared Mahalanobis distances (``inf`` for pairs that
    cannot be compared), ``gate`` the chi-square gate of each detection (a
    scalar or (D,)). A pair is admissible when ``d2 <= gate``; the result
    maximises ``Σ (gate − d2)`` over the assigned pairs, each track and each
    detection used at most once — so an admissible pair is only left out for
    a better overall assignment, never for a locally nearer one, as a greedy
    nearest-first pass would. Solved exactly by :func:`gnn_solve`.
    Returns ``(row, col)`` pairs sorted by row.
    """
    d2 = np.ascontiguousarray(d2, dtype=np.float64)
    if d2.ndim != 2:
        raise ValueError(f"d2: expected shape (T, D), got {d2.shape}")
    g = np.ascontiguousarray(np.broadcast_to(np.asarray(gate, dtype=np.float64), (d2.shape[1],)))
    col = gnn_solve(d2, g)
    return [(i, int(c)) for i, c in enumerate(col) if c >= 0]


@njit(cache=True)
def gnn_solve(d2, gate):
    """The column of each row in :func:`gnn_assign`'s assignment, -1 for an unassigned row; no checks.

    Hungarian algorithm (potentials, O(n³) with n = max(T, D)) on the cost
    ``min(d2 − gate, 0)`` over admissible pairs, padded square with zeros,
    zero meaning "unassigned". Deterministic: the scan order is the
    row/column order, so equal costs resolve to the lowest indices first.
    """
    t, d = d2.shape
    col = np.full(t, -1, dtype=np.int64)
    if t == 0 or d == 0:
        return col
    if t == 1 and d == 1:  # one track, one detection (the common scan): the pair, if admissible
        if d2[0, 0] <= gate[0]:
            col[0] = 0
        return col
    n = max(t, d)
    cost = np.zeros((n, n))
    for i in range(t):
        for j in range(d):
            if d2[i, j] <= gate[j]:  # NaN and inf are never admissible
                cost[i, j] = d2[i, j] - gate[j]
    match = _hungarian(cost)
    for i in range(t):
        j = match[i]
        if j < d and d2[i, j] <= gate[j]:
            col[i] = j
    return col


@njit(cache=True)
def _hungarian(a):
    """Column of each row in a minimum-cost perfect matching of a square finite matrix."""
    n = a.shape[0]
    inf = math.inf
    potentials = np.zeros((3, n + 1))  # u, v and minv, in one allocation (a scan solves a few tiny problems)
    u, v, minv = potentials[0], potentials[1], potentials[2]
    links = np.zeros((2, n + 1), dtype=np.int64)
    p, way = links[0], links[1]  # p[j]: row (1-based) matched to column j; 0 = none
    used = np.empty(n + 1, dtype=np.bool_)
    for i in range(1, n + 1):
        p[0] = i
        j0 = 0
        minv[:] = inf
        used[:] = False
        while True:
            used[j0] = True
            i0, delta, j1 = p[j0], inf, 0
            for j in range(1, n + 1):
                if not used[j]:
                    cur = a[i0 - 1, j - 1] - u[i0] - v[j]
                    if cur < minv[j]:
                        minv[j], way[j] = cur, j0
                    if minv[j] < delta:
                        delta, j1 = minv[j], j
            for j in range(n + 1):
                if used[j]:
                    u[p[j]] += delta
                    v[j] -= delta
                else:
                    minv[j] -= delta
            j0 = j1
            if p[j0] == 0:
                break
        while j0:
            j1 = way[j0]
            p[j0] = p[j1]
            j0 = j1
    col = np.empty(n, dtype=np.int64)
    for j in range(1, n + 1):
        col[p[j] - 1] = j - 1
    return col
