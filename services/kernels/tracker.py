"""Multi-target tracker on a fixed-capacity track table: compiled kernels.

The estimation service's per-scan logic (:mod:`services.estimation.step`
documents the method: association, M-of-N confirmation, coasting,
deletion) as ``@njit`` functions that work in place on arrays, so compiled
code (the Monte Carlo engine) runs the same tracker as the service, bit for
bit, with no Python objects.

The table, capacity M (rows ``0 .. n-1`` hold the tracks in creation order):

=================  ==========  ==================================================
``X``              (M, 6) f8   state ``[x, y, z, vx, vy, vz]`` (ENU m, m/s)
``P``              (M, 6, 6)   covariance
``key``            (M,) i8     track id (below)
``identified``     (M,) bool   the key is a target's, not an anonymous track's
``status``         (M,) i8     :data:`TENTATIVE`, :data:`CONFIRMED`, :data:`COASTING`
``history``        (M,) i8     bit k: updated k scans ago (last ``confirm_n`` scans)
``age``            (M,) i8     scans since creation (1 at creation)
``hits``           (M,) i8     updates in total
``misses``         (M,) i8     consecutive missed scans
=================  ==========  ==================================================

plus the count ``n`` and ``next_id``, the next anonymous key to try
(1 in a new tracker).

Keys are one namespace, as the service's string ids are: an anonymous
track's key is N for the id ``"TN"`` (N >= 1, counted from ``next_id``,
skipping keys in use); an identified target's key must equal N exactly when
its id is ``"TN"`` (then it collides as the strings do) and otherwise be
<= -2, distinct per target (-1 marks an anonymous detection). An observer
that sees only identified or only anonymous detections (each sensor kind is
one or the other) has no collisions to reproduce: its targets may take any
distinct keys >= 0, e.g. the intruder index.

The Monte Carlo engine's tick, from compiled code, equal to the service's
step on the same messages (the order is the step's)::

    prm = estimation_params(config)   # once, in Python (services.estimation.step)
    n, next_id = 0, 1                 # a new tracker
    each tick but the first:  tracker_predict(X, P, n, dt_s, prm[0, ACCEL_PSD])
    then, a scan:             n, next_id, refused = tracker_scan(X, P, key, identified, status, history,
                                  age, hits, misses, n, next_id, Z, R, dim, polar, target, observer, prm)
    or, not a scan:           n = tracker_prune(X, P, key, identified, status, history, age, hits,
                                  misses, n, prm)
    published:                rows = tracker_published(status, n)

* ``dt_s = (stamp_ns - last_stamp_ns) * 1e-9`` from the integer stamps, as
  the service computes it (not a decimal tick literal: ``10**8 * 1e-9`` is
  the service's 0.1 s).
* ``Z (D, 6)``, ``R (D, 6)``, ``dim (D,)``, ``polar (D,)``, ``target (D,)``:
  the scan's *valid* detections in the order perception lists them (the
  service drops invalid ones first). ``Z[i, :dim[i]]`` is the measurement:
  ``dim`` 3 for a radar's ``(range, azimuth, elevation)`` (``polar`` true)
  or a position, 4 for a pulse-Doppler radar's ``(range, azimuth, elevation,
  range rate)`` (``polar`` true), 6 for position and velocity; ``R[i, :dim[i]]`` its
  variances, each the reported std raised to the config's floor, squared
  (``std * std``). ``target`` is the key of an identified detection,
  :data:`NO_TARGET` (-1) for an anonymous one. ``observer (6,)`` is the
  radar's position and velocity at the scan (unused by cartesian detections; the velocity only by range
  rates; a ``(3,)`` position will do for a scan without range rates).
* Capacity: a scan may need a new row per detection, so it needs
  ``n + D <= M``; otherwise :func:`tracker_scan` writes nothing and returns
  ``n = -1`` (``next_id`` as given, no refusals). Size M for the most
  tracks held plus the most detections of one scan.
* A published row is a ``Track`` with ``position = X[j, :3]``,
  ``velocity = X[j, 3:]``, ``covariance = P[j]`` row-major, ``hits``,
  ``misses`` and ``status``.
"""

from __future__ import annotations

import math

import numpy as np

from ._arrays import check_limits, limits, params
from .ekf import (
    STATE_DIM, cartesian_init, finite_track, gate_distance, gate_factor, gate_model, gnn_solve,
    measurement_update_ws, polar_init, predict_batch, projected_update, workspace, workspace_of, workspaces,
)
from .jit import njit

__all__ = [
    "COASTING", "CONFIRMED", "NO_TARGET", "TENTATIVE", "tracker_params", "tracker_predict", "tracker_prune",
    "tracker_published", "tracker_scan",
]

TENTATIVE, CONFIRMED, COASTING = 0, 1, 2
NO_TARGET = -1
"""``target`` of an anonymous detection."""

# Columns of the parameter block (:func:`tracker_params`).
(ACCEL_PSD, GATE_3DOF, GATE_6DOF, CONFIRM_M, CONFIRM_N, DELETE_TENTATIVE, DELETE_COASTING,
 MAX_POSITION_STD, INIT_VELOCITY_VAR, GATE_4DOF) = range(10)

_LIMITS = limits(
    accel_psd=(0.0, math.inf, "accel_psd must be finite and >= 0"),
    gate_3dof=(5e-324, math.inf, "gate_3dof must be > 0"),
    gate_6dof=(5e-324, math.inf, "gate_6dof must be > 0"),
    confirm_m=(1.0, 62.0, "confirm_m must be in [1, 62]"),
    confirm_n=(1.0, 62.0, "confirm_n must be in [1, 62]"),
    delete_tentative=(1.0, 2.0**62, "delete_tentative_misses must be >= 1"),
    delete_coasting=(1.0, 2.0**62, "delete_coasting_misses must be >= 1"),
    max_position_std=(5e-324, math.inf, "max_position_std must be > 0"),
    init_velocity_var=(0.0, math.inf, "init_velocity_std must be finite"),
    gate_4dof=(5e-324, math.inf, "gate_4dof must be > 0"),
)


def tracker_params(*, accel_psd: float, gate_3dof: float, gate_6dof: float, confirm_m: int, confirm_n: int,
                   delete_tentative_misses: int, delete_coasting_misses: int, max_position_std: float,
                   init_velocity_std: float, gate_4dof: float) -> np.ndarray:
    """The packed ``(1, 10)`` parameter block of the kernels (columns :data:`ACCEL_PSD` ...).

    Build it once per tracker configuration. The velocity std is stored as
    its square (``init_velocity_std ** 2`` in Python, as the service has
    always computed it). Raises ValueError on a value out of range or
    ``confirm_m > confirm_n``.
    """
    counts = (confirm_m, confirm_n, delete_tentative_misses, delete_coasting_misses)
    if not all(isinstance(c, int) and not isinstance(c, bool) for c in counts):
        raise ValueError(f"confirm_m, confirm_n and the miss counts must be ints, got {counts!r}")
    prm = params(1, accel_psd=float(accel_psd), gate_3dof=float(gate_3dof), gate_6dof=float(gate_6dof),
                 confirm_m=float(confirm_m), confirm_n=float(confirm_n),
                 delete_tentative=float(delete_tentative_misses), delete_coasting=float(delete_coasting_misses),
                 max_position_std=float(max_position_std), init_velocity_var=float(init_velocity_std) ** 2,
                 gate_4dof=float(gate_4dof))
    check_limits(prm, _LIMITS)
    if confirm_m > confirm_n:
        raise ValueError(f"need confirm_m <= confirm_n, got {confirm_m} of {confirm_n}")
    return prm


@njit(cache=True)
def tracker_predict(X, P, n, dt_s, accel_psd):
    """Predict rows ``0 .. n-1`` over ``dt_s`` > 0 in place (:func:`~services.kernels.ekf.predict_batch`)."""
    predict_batch(X[:n], P[:n], dt_s, accel_psd, X[:n], P[:n])


@njit(cache=True)
def _row_of(key, n, k):
    """The row holding key ``k`` among the first ``n``, or -1."""
    for j in range(n):
        if key[j] == k:
            return j
    return -1


@njit(cache=True)
def _kept(X, P, j, max_position_std):
    """Row ``j`` finite and not diverged: ``sqrt(trace P_pos)`` within the limit."""
    if not finite_track(X[j], P[j]):
        return False
    return math.sqrt(max(P[j, 0, 0] + P[j, 1, 1] + P[j, 2, 2], 0.0)) <= max_position_std


@njit(cache=True)
def _move(X, P, key, identified, status, history, age, hits, misses, src, dst):
    """Copy row ``src`` to row ``dst`` (``dst <= src``: compaction keeps creation order)."""
    if src != dst:
        X[dst] = X[src]
        P[dst] = P[src]
        key[dst], identified[dst], status[dst] = key[src], identified[src], status[src]
        history[dst], age[dst], hits[dst], misses[dst] = history[src], age[src], hits[src], misses[src]


@njit(cache=True)
def tracker_prune(X, P, key, identified, status, history, age, hits, misses, n, prm):
    """Drop the diverged or non-finite rows (the whole bookkeeping of a message that is not a scan); the new n."""
    w = 0
    for j in range(n):
        if _kept(X, P, j, prm[0, MAX_POSITION_STD]):
            _move(X, P, key, identified, status, history, age, hits, misses, j, w)
            w += 1
    return w


@njit(cache=True)
def _init(X, P, j, z, r, polar, observer, velocity_var):
    """Start row ``j``'s state from measurement ``z`` with variances ``r``."""
    if polar:
        polar_init(z, np.diag(r), observer, velocity_var, X[j], P[j])
    else:
        cartesian_init(z, np.diag(r), velocity_var, X[j], P[j])


@njit(cache=True)
def _update(X, P, j, z, r, observer, polar, x_tmp, P_tmp, ws, modelled):
    """Update row ``j`` in place; False (row unchanged) when the update is refused.

    ``modelled``: ``ws`` holds the row's model for this measurement already (its gating).
    """
    if modelled:
        ok = projected_update(X[j], P[j], z, r, polar, ws, x_tmp, P_tmp)
    else:
        ok = measurement_update_ws(X[j], P[j], z, r, observer, polar, ws, x_tmp, P_tmp)
    if not ok:
        return False
    X[j] = x_tmp
    P[j] = P_tmp
    return True


@njit(cache=True)
def _same(a, b):
    """``a`` and ``b`` (1-d, same length) equal element by element."""
    for k in range(a.shape[0]):
        if a[k] != b[k]:
            return False
    return True


@njit(cache=True)
def _kind(m, polar):
    """A measurement model's code: minus the polar component count (3, or 4 with the range rate), else the
    cartesian component count."""
    return -m if polar else m


@njit(cache=True)
def _distances(X, P, rows, cols, Z, R, dim, polar, observer, stack, kind):
    """The gating distances (rows, cols) of tracks ``rows`` to detections ``cols`` (``measurement_distance2``).

    Per track (scratch area ``a`` of ``stack`` for row ``a``), the model and
    ``H P Hᵀ`` are built once per measurement kind and S factorised once per
    distinct variance vector (a radar's detections share one), not once per
    pair; each distance is the same bit for bit. ``kind[a]`` gets the
    :func:`_kind` of the model the area keeps, for the row's update.
    """
    d2 = np.empty((rows.shape[0], cols.shape[0]))
    for a in range(rows.shape[0]):
        j, ws = rows[a], workspace_of(stack, a)
        m, kind_polar, r_prev, ok = -1, False, -1, False
        for b in range(cols.shape[0]):
            i = cols[b]
            if dim[i] != m or polar[i] != kind_polar:
                m, kind_polar, r_prev = dim[i], polar[i], -1
                gate_model(X[j], P[j], m, observer, kind_polar, ws)
            if r_prev < 0 or not _same(R[i, :m], R[r_prev, :m]):
                ok = gate_factor(R[i, :m], m, ws)
                r_prev = i
            d2[a, b] = gate_distance(Z[i, :m], m, kind_polar, ws) if ok else math.inf
        kind[a] = _kind(m, kind_polar)
    return d2


@njit(cache=True)
def _associate(X, P, rows, cols, Z, R, dim, polar, observer, gate, hit, taken, x_tmp, P_tmp):
    """Optimal gated GNN of anonymous detections ``cols`` to tracks ``rows``; updates, marks hits and takes.

    A refused update leaves both the track (a miss) and the detection
    (free for the next group, else a new track) as they were. Each row's
    update starts from the model its gating built.
    """
    if rows.shape[0] == 0 or cols.shape[0] == 0:
        return
    stack, kind = workspaces(rows.shape[0]), np.empty(rows.shape[0], dtype=np.int64)
    col = gnn_solve(_distances(X, P, rows, cols, Z, R, dim, polar, observer, stack, kind), gate[cols])
    for a in range(rows.shape[0]):
        if col[a] < 0:
            continue
        j, i = rows[a], cols[col[a]]
        modelled = kind[a] == _kind(dim[i], polar[i])
        if _update(X, P, j, Z[i, :dim[i]], R[i, :dim[i]], observer, polar[i], x_tmp, P_tmp,
                   workspace_of(stack, a), modelled):
            hit[j] = True
            taken[i] = True


@njit(cache=True)
def _indices(flags, value, out):
    """The indices ``i`` with ``flags[i] == value``, in order, written into ``out``; the filled part of ``out``."""
    k = 0
    for i in range(flags.shape[0]):
        if flags[i] == value:
            out[k] = i
            k += 1
    return out[:k]


@njit(cache=True)
def _popcount(v):
    """The number of 1 bits of ``v`` >= 0 (the hits in a history)."""
    c = 0
    while v:
        v &= v - 1
        c += 1
    return c


@njit(cache=True)
def tracker_scan(X, P, key, identified, status, history, age, hits, misses, n, next_id,
                 Z, R, dim, polar, target, observer, prm):
    """Apply one scan of D detections to the table in place; returns ``(n, next_id, refused)``.

    In order, as :func:`services.estimation.step.step` documents it:
    identified detections update the row with their key, in order, ungated
    (a new row at the first one); anonymous ones go by optimal gated GNN to
    the confirmed and coasting rows, then to the tentative rows (and the
    rows started in this scan) with the detections left; each one left
    starts a tentative row with the next free anonymous key. Then every
    row's history, M-of-N confirmation, coasting and deletion, deleted rows
    compacted away in creation order. ``refused`` counts the identified
    detections whose update was refused or whose key an anonymous row
    holds (the service's rejects). ``n + D > M``: nothing is written,
    ``n = -1`` is returned.
    """
    d = Z.shape[0]
    if n < 0 or n + d > X.shape[0]:
        return -1, next_id, 0
    n0, refused = n, 0
    velocity_var = prm[0, INIT_VELOCITY_VAR]
    # Scratch, allocated once per scan: hit (M), tentative (<= n + D) and taken (D) flags; the rows and
    # columns of an association group; the update's outputs and workspace.
    flags = np.zeros(X.shape[0] + n + 2 * d, dtype=np.bool_)
    hit = flags[:X.shape[0]]
    order = np.empty(n + 2 * d, dtype=np.int64)
    tmp = np.empty((STATE_DIM + 1, STATE_DIM))
    x_tmp, P_tmp = tmp[0], tmp[1:]
    ws = workspace()

    for i in range(d):
        if target[i] == NO_TARGET:
            continue
        z, r = Z[i, :dim[i]], R[i, :dim[i]]
        j = _row_of(key, n, target[i])
        if j < 0:
            _init(X, P, n, z, r, polar[i], observer, velocity_var)
            key[n], identified[n], hit[n] = target[i], True, True
            n += 1
        elif not identified[j] or not _update(X, P, j, z, r, observer, polar[i], x_tmp, P_tmp, ws, False):
            refused += 1
        else:
            hit[j] = True

    # Established rows first: a new track's large P gives small distances,
    # it must not take the detection of a confirmed track that coasted.
    gate = np.empty(d)
    for i in range(d):
        gate[i] = prm[0, GATE_3DOF] if dim[i] == 3 else prm[0, GATE_4DOF] if dim[i] == 4 else prm[0, GATE_6DOF]
    tentative = flags[X.shape[0]:X.shape[0] + n]
    taken = flags[X.shape[0] + n:X.shape[0] + n + d]
    for j in range(n):
        tentative[j] = j >= n0 or status[j] == TENTATIVE
    for i in range(d):
        taken[i] = target[i] != NO_TARGET
    for group in (False, True):
        rows = _indices(tentative, group, order[:n])
        _associate(X, P, rows, _indices(taken, False, order[n:n + d]), Z, R, dim, polar, observer, gate, hit,
                   taken, x_tmp, P_tmp)
    for i in range(d):
        if taken[i]:
            continue
        while _row_of(key, n, next_id) >= 0:
            next_id += 1
        _init(X, P, n, Z[i, :dim[i]], R[i, :dim[i]], polar[i], observer, velocity_var)
        key[n], identified[n], hit[n] = next_id, False, True
        next_id += 1
        n += 1

    m, n_scans = int(prm[0, CONFIRM_M]), int(prm[0, CONFIRM_N])
    delete_tentative, delete_coasting = int(prm[0, DELETE_TENTATIVE]), int(prm[0, DELETE_COASTING])
    mask = (1 << n_scans) - 1
    w = 0
    for j in range(n):
        if not _kept(X, P, j, prm[0, MAX_POSITION_STD]):
            continue
        if j >= n0:  # started in this scan
            status[j] = CONFIRMED if m <= 1 else TENTATIVE
            history[j], age[j], hits[j], misses[j] = 1, 1, 1, 0
        else:
            h = 1 if hit[j] else 0
            history[j] = ((history[j] << 1) | h) & mask
            age[j] += 1
            hits[j] += h
            misses[j] = 0 if hit[j] else misses[j] + 1
            count = _popcount(history[j])
            if status[j] == TENTATIVE:
                if count >= m:
                    status[j] = CONFIRMED
                elif misses[j] >= delete_tentative or count + max(n_scans - age[j], 0) < m:
                    continue
            elif hit[j]:
                status[j] = CONFIRMED
            elif misses[j] >= delete_coasting:
                continue
            else:
                status[j] = COASTING
        _move(X, P, key, identified, status, history, age, hits, misses, j, w)
        w += 1
    return w, next_id, refused


@njit(cache=True)
def tracker_published(status, n):
    """The rows the service publishes (confirmed and coasting, creation order) as a small index array."""
    count = 0
    for j in range(n):
        count += status[j] != TENTATIVE
    rows = np.empty(count, dtype=np.int64)
    k = 0
    for j in range(n):
        if status[j] != TENTATIVE:
            rows[k] = j
            k += 1
    return rows
