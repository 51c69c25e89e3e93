"""Extended Kalman filter for a constant-velocity target: pure functions.

filterpy-style: every function takes the state ``x`` (6,) and covariance
``P`` (6, 6) and returns new ones; ``dt`` is explicit; nothing holds state
and no input array is modified. numpy only (a tracker holds a few tracks
per vehicle; per-call cost is dominated by numpy dispatch, not arithmetic).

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

__all__ = [
    "STATE_DIM",
    "cartesian_measurement",
    "cv_process_noise",
    "cv_transition",
    "gnn_assign",
    "init_from_cartesian",
    "init_from_polar",
    "innovation",
    "polar_measurement",
    "polar_to_cartesian",
    "predict",
    "predict_many",
    "update",
    "wrap_angles",
]

STATE_DIM = 6
TWO_PI = 2.0 * math.pi
_MIN_HORIZONTAL_M = 1e-9
"""Horizontal range below which the azimuth Jacobian is evaluated at this
distance instead (target straight above/below the observer: the azimuth is
undefined there and its derivative unbounded; the clamp keeps H finite)."""


def _check_dt(dt: float, accel_psd: float) -> tuple[float, float]:
    dt, q = float(dt), float(accel_psd)
    if not (math.isfinite(dt) and dt >= 0.0):
        raise ValueError(f"dt must be finite and >= 0, got {dt!r}")
    if not (math.isfinite(q) and q >= 0.0):
        raise ValueError(f"accel_psd must be finite and >= 0, got {q!r}")
    return dt, q


def _state(x, name: str = "x") -> np.ndarray:
    arr = np.asarray(x, dtype=np.float64)
    if arr.shape != (STATE_DIM,):
        raise ValueError(f"{name}: expected shape (6,), got {arr.shape}")
    return arr


def _cov(P, name: str = "P") -> np.ndarray:
    arr = np.asarray(P, dtype=np.float64)
    if arr.shape != (STATE_DIM, STATE_DIM):
        raise ValueError(f"{name}: expected shape (6, 6), got {arr.shape}")
    return arr


def _symmetric(P: np.ndarray) -> np.ndarray:
    """``(P + Pᵀ)/2`` over the last two axes: exactly symmetric, bit for bit."""
    return 0.5 * (P + np.swapaxes(P, -1, -2))


def wrap_angles(v: np.ndarray, rows) -> np.ndarray:
    """A copy of ``v`` with the components ``rows`` wrapped to (−π, π]."""
    out = np.array(v, dtype=np.float64)
    for i in rows:
        a = out[i] - TWO_PI * math.ceil((out[i] - math.pi) / TWO_PI)
        if a <= -math.pi:  # rounding can land exactly on −π or just past +π
            a += TWO_PI
        elif a > math.pi:
            a -= TWO_PI
        out[i] = a
    return out


# --------------------------------------------------------------------------
# Motion model: constant velocity driven by white acceleration
# --------------------------------------------------------------------------
def cv_transition(dt: float) -> np.ndarray:
    """F (6, 6) of the constant-velocity model: ``p' = p + dt v``, ``v' = v``."""
    dt, _ = _check_dt(dt, 0.0)
    F = np.eye(STATE_DIM)
    F[0, 3] = F[1, 4] = F[2, 5] = dt
    return F


def cv_process_noise(dt: float, accel_psd: float) -> np.ndarray:
    """Q (6, 6) of continuous white acceleration of spectral density ``accel_psd`` (m²/s³).

    The exact discretisation of the CV model, per axis independently:
    ``q [[dt³/3, dt²/2], [dt²/2, dt]]`` on (position, velocity); the axes are
    uncorrelated. The velocity variance grows by ``q dt`` per step, so
    ``q = σ_a² τ`` for manoeuvres of acceleration σ_a lasting about τ.
    """
    dt, q = _check_dt(dt, accel_psd)
    Q = np.zeros((STATE_DIM, STATE_DIM))
    pp, pv, vv = q * dt**3 / 3.0, q * dt**2 / 2.0, q * dt
    for i in range(3):
        Q[i, i] = pp
        Q[i, i + 3] = Q[i + 3, i] = pv
        Q[i + 3, i + 3] = vv
    return Q


def predict_many(X, P, dt: float, accel_psd: float) -> tuple[np.ndarray, np.ndarray]:
    """Predict N tracks over the same ``dt``: ``X (N, 6)``, ``P (N, 6, 6)`` → new arrays.

    ``x' = F x``, ``P' = F P Fᵀ + Q`` with :func:`cv_transition` and
    :func:`cv_process_noise`, as two ``einsum`` contractions over the batch;
    ``P'`` is symmetrised exactly. Each row's result depends only on that
    row (the einsum loops reduce in the same order whatever N is), so a batch
    equals its rows predicted one by one, bit for bit; :func:`predict` is
    this function on a batch of one.
    """
    X = np.asarray(X, dtype=np.float64)
    P = np.asarray(P, dtype=np.float64)
    if X.ndim != 2 or X.shape[1] != STATE_DIM:
        raise ValueError(f"X: expected shape (N, 6), got {X.shape}")
    if P.shape != (X.shape[0], STATE_DIM, STATE_DIM):
        raise ValueError(f"P: expected shape ({X.shape[0]}, 6, 6), got {P.shape}")
    F = cv_transition(dt)
    Q = cv_process_noise(dt, accel_psd)
    X_new = np.einsum("ij,nj->ni", F, X)
    FP = np.einsum("ij,njk->nik", F, P)
    P_new = np.einsum("nik,lk->nil", FP, F) + Q
    return X_new, _symmetric(P_new)


def predict(x, P, dt: float, accel_psd: float) -> tuple[np.ndarray, np.ndarray]:
    """Predict one track over ``dt`` seconds (see :func:`predict_many`)."""
    X, PP = predict_many(_state(x)[None, :], _cov(P)[None, :, :], dt, accel_psd)
    return X[0], PP[0]


# --------------------------------------------------------------------------
# Measurement models
# --------------------------------------------------------------------------
def polar_measurement(x, observer_pos) -> tuple[np.ndarray, np.ndarray]:
    """``z_hat = (range, azimuth, elevation)`` of ``x``'s position from ``observer_pos``, and H (3, 6).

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
    o = np.asarray(observer_pos, dtype=np.float64)
    if o.shape != (3,):
        raise ValueError(f"observer_pos: expected shape (3,), got {o.shape}")
    e, n, u = float(x[0] - o[0]), float(x[1] - o[1]), float(x[2] - o[2])
    rho = math.hypot(e, n)
    r = math.sqrt(rho * rho + u * u)
    az = math.atan2(e, n)
    if az <= -math.pi:  # atan2(−0.0, n < 0) = −π: the convention is (−π, π]
        az += TWO_PI
    el = math.atan2(u, rho)
    rho_c = max(rho, _MIN_HORIZONTAL_M)
    r_c = max(r, _MIN_HORIZONTAL_M)
    H = np.zeros((3, STATE_DIM))
    H[0, 0], H[0, 1], H[0, 2] = e / r_c, n / r_c, u / r_c
    H[1, 0], H[1, 1] = n / (rho_c * rho_c), -e / (rho_c * rho_c)
    k = 1.0 / (r_c * r_c * rho_c)
    H[2, 0], H[2, 1], H[2, 2] = -e * u * k, -n * u * k, rho * rho * k
    return np.array([r, az, el]), H


def cartesian_measurement(x, with_velocity: bool) -> tuple[np.ndarray, np.ndarray]:
    """Position (3,) — or position and velocity (6,) — of ``x``, and the selection matrix H."""
    x = _state(x)
    m = STATE_DIM if with_velocity else 3
    return x[:m].copy(), np.eye(m, STATE_DIM)


def polar_to_cartesian(z, observer_pos) -> tuple[np.ndarray, np.ndarray]:
    """Absolute position of a polar measurement ``z = (r, az, el)`` and the Jacobian ∂p/∂z (3, 3).

    ``p = o + r (cos el sin az, cos el cos az, sin el)``: the inverse of
    :func:`polar_measurement`.
    """
    z = np.asarray(z, dtype=np.float64)
    o = np.asarray(observer_pos, dtype=np.float64)
    if z.shape != (3,) or o.shape != (3,):
        raise ValueError(f"z and observer_pos: expected shape (3,), got {z.shape} and {o.shape}")
    r, az, el = float(z[0]), float(z[1]), float(z[2])
    ca, sa, ce, se = math.cos(az), math.sin(az), math.cos(el), math.sin(el)
    p = o + r * np.array([ce * sa, ce * ca, se])
    J = np.array([
        [ce * sa, r * ce * ca, -r * se * sa],
        [ce * ca, -r * ce * sa, -r * se * ca],
        [se, 0.0, r * ce],
    ])
    return p, J


# --------------------------------------------------------------------------
# Update
# --------------------------------------------------------------------------
def innovation(P, z, z_hat, H, R, angle_rows=(1,)) -> tuple[np.ndarray, np.ndarray]:
    """Innovation ``ν = z − z_hat`` (``angle_rows`` wrapped to (−π, π]) and its covariance ``S = H P Hᵀ + R``.

    ``S`` is symmetrised exactly. ``νᵀ S⁻¹ ν`` is the squared Mahalanobis
    distance a gate compares with a chi-square quantile.
    """
    P = _cov(P)
    z = np.asarray(z, dtype=np.float64)
    z_hat = np.asarray(z_hat, dtype=np.float64)
    H = np.asarray(H, dtype=np.float64)
    R = np.asarray(R, dtype=np.float64)
    m = z.shape[0] if z.ndim == 1 else -1
    if z.ndim != 1 or z_hat.shape != (m,) or H.shape != (m, STATE_DIM) or R.shape != (m, m):
        raise ValueError(
            f"expected z ({m},), z_hat ({m},), H ({m}, 6), R ({m}, {m}); "
            f"got {z.shape}, {z_hat.shape}, {H.shape}, {R.shape}"
        )
    nu = wrap_angles(z - z_hat, angle_rows)
    S = _symmetric(H @ P @ H.T + R)
    return nu, S


def update(x, P, z, z_hat, H, R, angle_rows=(1,)) -> tuple[np.ndarray, np.ndarray, float]:
    """Kalman update; returns ``(x, P, nis)``.

    ``K = P Hᵀ S⁻¹`` (by a linear solve, S is never inverted),
    ``x' = x + K ν``, and the Joseph form
    ``P' = (I − K H) P (I − K H)ᵀ + K R Kᵀ``, symmetrised exactly.
    ``nis = νᵀ S⁻¹ ν`` is the normalised innovation squared: chi-square with
    ``len(z)`` degrees of freedom when the filter is consistent.
    ``angle_rows`` are the components of ``z`` that are angles to wrap
    (azimuth, row 1, for :func:`polar_measurement`; ``()`` for cartesian).
    Raises ``numpy.linalg.LinAlgError`` if S is singular (R = 0 with a
    degenerate P): give measurements a non-zero noise floor.
    """
    x = _state(x)
    P = _cov(P)
    nu, S = innovation(P, z, z_hat, H, R, angle_rows)
    H = np.asarray(H, dtype=np.float64)
    R = np.asarray(R, dtype=np.float64)
    PHt = P @ H.T
    K = np.linalg.solve(S, PHt.T).T
    x_new = x + K @ nu
    A = np.eye(STATE_DIM) - K @ H
    P_new = _symmetric(A @ P @ A.T + K @ R @ K.T)
    nis = float(nu @ np.linalg.solve(S, nu))
    return x_new, P_new, nis


# --------------------------------------------------------------------------
# Track initialisation
# --------------------------------------------------------------------------
def init_from_polar(z, R, observer_pos, velocity_std: float) -> tuple[np.ndarray, np.ndarray]:
    """Initial ``(x, P)`` from one polar measurement ``z = (r, az, el)`` with covariance R (3, 3).

    Position from :func:`polar_to_cartesian`, its covariance ``J R Jᵀ`` (the
    first-order transform through the Jacobian J of the polar→cartesian map);
    velocity zero with ``velocity_std`` (m/s) on each axis, uncorrelated.
    """
    R = np.asarray(R, dtype=np.float64)
    if R.shape != (3, 3):
        raise ValueError(f"R: expected shape (3, 3), got {R.shape}")
    p, J = polar_to_cartesian(z, observer_pos)
    x = np.zeros(STATE_DIM)
    x[:3] = p
    P = np.zeros((STATE_DIM, STATE_DIM))
    P[:3, :3] = J @ R @ J.T
    P[3:, 3:] = np.eye(3) * float(velocity_std) ** 2
    return x, _symmetric(P)


def init_from_cartesian(z, R, velocity_std: float) -> tuple[np.ndarray, np.ndarray]:
    """Initial ``(x, P)`` from a position (3,) or position+velocity (6,) measurement with covariance R.

    A measured velocity is taken with its covariance; without one the
    velocity is zero with ``velocity_std`` (m/s) on each axis.
    """
    z = np.asarray(z, dtype=np.float64)
    R = np.asarray(R, dtype=np.float64)
    m = z.shape[0] if z.ndim == 1 else -1
    if m not in (3, STATE_DIM) or R.shape != (m, m):
        raise ValueError(f"expected z (3,) or (6,) and R of matching square shape; got {z.shape}, {R.shape}")
    x = np.zeros(STATE_DIM)
    x[:m] = z
    P = np.zeros((STATE_DIM, STATE_DIM))
    P[:m, :m] = R
    if m == 3:
        P[3:, 3:] = np.eye(3) * float(velocity_std) ** 2
    return x, _symmetric(P)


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
    nearest-first pass would. Solved exactly by the Hungarian algorithm
    (potentials, O(n³) with n = max(T, D); the cost ``min(d2 − gate, 0)`` is
    padded square with zeros, zero meaning "unassigned"). Deterministic:
    the scan order is the row/column order, so equal costs resolve to the
    lowest indices first. Returns ``(row, col)`` pairs sorted by row.
    """
    d2 = np.asarray(d2, dtype=np.float64)
    if d2.ndim != 2:
        raise ValueError(f"d2: expected shape (T, D), got {d2.shape}")
    t, d = d2.shape
    g = np.broadcast_to(np.asarray(gate, dtype=np.float64), (d,))
    if t == 0 or d == 0:
        return []
    admissible = d2 <= g[None, :]  # NaN and inf are never admissible
    n = max(t, d)
    cost = np.zeros((n, n))
    cost[:t, :d] = np.where(admissible, d2 - g[None, :], 0.0)
    col = _hungarian(cost)
    return [(i, int(col[i])) for i in range(t) if col[i] < d and admissible[i, col[i]]]


def _hungarian(cost: np.ndarray) -> np.ndarray:
    """Column of each row in a minimum-cost perfect matching of a square finite matrix."""
    n = cost.shape[0]
    a = cost.tolist()
    inf = math.inf
    u = [0.0] * (n + 1)
    v = [0.0] * (n + 1)
    p = [0] * (n + 1)  # p[j]: row (1-based) matched to column j; 0 = none
    way = [0] * (n + 1)
    for i in range(1, n + 1):
        p[0] = i
        j0 = 0
        minv = [inf] * (n + 1)
        used = [False] * (n + 1)
        while True:
            used[j0] = True
            i0, delta, j1 = p[j0], inf, 0
            row = a[i0 - 1]
            for j in range(1, n + 1):
                if not used[j]:
                    cur = row[j - 1] - u[i0] - v[j]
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
