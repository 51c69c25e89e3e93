"""Intruder manoeuvres: piecewise-constant turn rate and accelerations, integrated exactly.

A manoeuvre table is an ``(M, 5)`` float64 array, one row per manoeuvre,
columns ``START_NS``, ``END_NS`` (scenario time in integer nanoseconds, the
unit of the stamps, held exactly in float64 up to 104 days),
``TURN_RATE_RADPS``, ``VERTICAL_ACCEL_MPS2``, ``ALONG_TRACK_ACCEL_MPS2``. A
manoeuvre is active on ``[start, end)``; the rates of simultaneously active
manoeuvres add. While active:

* the horizontal velocity rotates at the turn rate ω (heading
  ψ = atan2(v_e, v_n), clockwise from north, so ω > 0 turns right);
* the horizontal (ground) speed s = |v_h| changes at the along-track
  acceleration a;
* the vertical speed changes at the vertical acceleration b.

Integration over a stretch of length h with constant (ω, a, b), starting
from s0 = |v_h|, ψ0, v_z0, with θ = ωh/2 and the mid-stretch heading
ψm = ψ0 + θ, u(ψ) = (sin ψ, cos ψ) and its right normal n(ψ) = (cos ψ, −sin ψ):

    v_h ← (s0 + a h) u(ψ0 + ω h)
    p_h ← p_h + (s0 + a h/2) h sinc(θ) u(ψm) + (a h²/2) g(θ) n(ψm)
    v_z ← v_z0 + b h,   z ← z + (v_z0 + b h/2) h

with sinc θ = sin θ/θ and g(θ) = (sin θ − θ cos θ)/θ² (a series below
|θ| = 0.5, where the quotient cancels). These are the integrals of
ṗ = v for the motion above, so the result does not depend on the step but
for rounding. With ω = a = 0 the horizontal part is ``p + v h`` and v_h is
untouched.

A tick runs from t0 = tick · dt_ns to t0 + dt_ns (time from the tick count,
in integers, never a clock) and is cut at every manoeuvre start or end
inside it, each stretch lasting (b − a) · 1e-9 s. Integer times put a
manoeuvre that starts on a tick exactly there (7.7 s is tick 77 at 0.1 s,
where 77 · 0.1 is not 7.7 in floats). A tick that no manoeuvre touches is
straight flight, ``p + v·dt`` with ``dt = dt_ns · 1e-9``, bit for bit what
:func:`services.kernels.dynamics.straight_step` gives.

``intruder_row`` is plain ``@njit`` row code for other njit code (a
campaign's loop); ``intruder_step`` is the checked batch wrapper the sim
calls; ``manoeuvre_tables`` packs the tables of several vehicles into one
array with row offsets.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

import numpy as np

from ._arrays import same_rows, vectors
from .jit import njit

__all__ = [
    "ALONG_TRACK_ACCEL_MPS2",
    "COLUMNS",
    "END_NS",
    "START_NS",
    "TURN_RATE_RADPS",
    "VERTICAL_ACCEL_MPS2",
    "intruder_row",
    "intruder_step",
    "manoeuvre_table",
    "manoeuvre_tables",
]

START_NS, END_NS, TURN_RATE_RADPS, VERTICAL_ACCEL_MPS2, ALONG_TRACK_ACCEL_MPS2 = range(5)
COLUMNS = 5

# g(θ) = Σ_k (−1)^(k+1) 2k θ^(2k−1) / (2k+1)!, k = 1..9: below |θ| = 0.5 the first
# omitted term is under 1e-19 of g, while the quotient would lose ~3ε/θ² to cancellation.
_G_SERIES = tuple((-1.0) ** (k + 1) * 2 * k / math.factorial(2 * k + 1) for k in range(1, 10))
_G_SERIES_BELOW = 0.5


@njit(cache=True)
def _sinc(theta):
    if theta == 0.0:
        return 1.0
    return math.sin(theta) / theta


@njit(cache=True)
def _g(theta):
    """(sin θ − θ cos θ)/θ²: the turn's sideways weight of the along-track acceleration."""
    if abs(theta) < _G_SERIES_BELOW:
        t2 = theta * theta
        acc = 0.0
        for k in range(len(_G_SERIES) - 1, -1, -1):
            acc = acc * t2 + _G_SERIES[k]
        return acc * theta
    return (math.sin(theta) - theta * math.cos(theta)) / (theta * theta)


@njit(cache=True)
def _stretch(px, py, pz, ve, vn, vu, h, turn, vertical, along):
    """Advance by ``h`` under constant rates (the module docstring's formulas)."""
    if turn == 0.0 and along == 0.0:
        px += ve * h
        py += vn * h
    else:
        s0 = math.hypot(ve, vn)
        psi0 = math.atan2(ve, vn)
        theta = 0.5 * turn * h
        psi_m = psi0 + theta
        c_u = (s0 + 0.5 * along * h) * h * _sinc(theta)
        c_n = 0.5 * along * h * h * _g(theta)
        sm, cm = math.sin(psi_m), math.cos(psi_m)
        px += c_u * sm + c_n * cm
        py += c_u * cm - c_n * sm
        s1 = s0 + along * h
        psi1 = psi0 + turn * h
        ve = s1 * math.sin(psi1)
        vn = s1 * math.cos(psi1)
    pz += (vu + 0.5 * vertical * h) * h
    vu += vertical * h
    return px, py, pz, ve, vn, vu


@njit(cache=True)
def intruder_row(px, py, pz, ve, vn, vu, tick, dt_ns, table):
    """One intruder over the tick ``[tick·dt_ns, (tick+1)·dt_ns]`` under its manoeuvre ``table`` ``(M, 5)``.

    ``tick`` and ``dt_ns`` are integers. Returns the new ``(px, py, pz, ve,
    vn, vu)`` (ENU, m and m/s). ``M = 0`` or no manoeuvre overlapping the
    tick: exactly ``p + v·dt``, ``v`` with ``dt = dt_ns · 1e-9``.
    """
    t0 = float(tick * dt_ns)
    span = float(dt_ns)
    touched = False
    for m in range(table.shape[0]):
        if table[m, START_NS] - t0 < span and table[m, END_NS] - t0 > 0.0:
            touched = True
            break
    if not touched:
        dt = dt_ns * 1e-9
        return px + ve * dt, py + vn * dt, pz + vu * dt, ve, vn, vu
    a = 0.0
    while a < span:
        b = span
        turn = vertical = along = 0.0
        for m in range(table.shape[0]):
            s = table[m, START_NS] - t0
            e = table[m, END_NS] - t0
            if a < s < b:
                b = s
            if a < e < b:
                b = e
            if s <= a < e:
                turn += table[m, TURN_RATE_RADPS]
                vertical += table[m, VERTICAL_ACCEL_MPS2]
                along += table[m, ALONG_TRACK_ACCEL_MPS2]
        px, py, pz, ve, vn, vu = _stretch(px, py, pz, ve, vn, vu, (b - a) * 1e-9, turn, vertical, along)
        a = b
    return px, py, pz, ve, vn, vu


@njit(cache=True)
def _intruder_loop(pos, vel, tick, dt_ns, table, offsets, pos_o, vel_o):
    for k in range(pos.shape[0]):
        (pos_o[k, 0], pos_o[k, 1], pos_o[k, 2], vel_o[k, 0], vel_o[k, 1], vel_o[k, 2]) = intruder_row(
            pos[k, 0], pos[k, 1], pos[k, 2], vel[k, 0], vel[k, 1], vel[k, 2], tick, dt_ns,
            table[offsets[k]:offsets[k + 1]])


def manoeuvre_table(rows: Iterable[Sequence[float]]) -> np.ndarray:
    """``(M, 5)`` table from rows ``(start_s, duration_s, turn_rate_radps, vertical_accel_mps2,
    along_track_accel_mps2)``.

    ``START_NS`` is ``start_s`` and ``END_NS`` ``start_s + duration_s``, in
    nanoseconds rounded to the nearest. Raises ``ValueError`` unless every
    value is finite, ``0 <= start_s``, ``0 < duration_s`` and the end is
    within 2^53 ns (104 days).
    """
    arr = np.array(list(rows), dtype=np.float64).reshape(-1, COLUMNS)
    if not np.isfinite(arr).all():
        raise ValueError("manoeuvre values must be finite")
    if (arr[:, 0] < 0.0).any() or (arr[:, 1] <= 0.0).any():
        raise ValueError("manoeuvres need start_s >= 0 and duration_s > 0")
    end_s = arr[:, 0] + arr[:, 1]
    if (end_s * 1e9 > 2.0**53).any():
        raise ValueError("manoeuvres must end within 2^53 ns (104 days)")
    arr[:, END_NS] = np.round(end_s * 1e9)
    arr[:, START_NS] = np.round(arr[:, 0] * 1e9)
    return arr


def manoeuvre_tables(per_vehicle: Iterable[Iterable[Sequence[float]]]) -> tuple[np.ndarray, np.ndarray]:
    """The tables of N vehicles as one ``(T, 5)`` array and ``(N + 1,)`` int64 offsets.

    Vehicle k's manoeuvres are ``table[offsets[k]:offsets[k + 1]]``; rows as
    :func:`manoeuvre_table` takes them.
    """
    tables = [manoeuvre_table(rows) for rows in per_vehicle]
    offsets = np.zeros(len(tables) + 1, dtype=np.int64)
    offsets[1:] = np.cumsum([t.shape[0] for t in tables])
    table = np.concatenate(tables) if tables else np.empty((0, COLUMNS))
    return np.ascontiguousarray(table), offsets


def intruder_step(position, velocity, tick: int, dt_ns: int, table: np.ndarray,
                  offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Advance N intruders one tick: new ``(position, velocity)``, each ``(N, 3)`` (inputs untouched).

    ``table``/``offsets`` as :func:`manoeuvre_tables` returns them for the N
    rows; the integers ``tick`` >= 0 and ``dt_ns`` > 0 give the tick's span.
    """
    pos = vectors(position, "position")
    vel = vectors(velocity, "velocity")
    n = same_rows((pos, "position"), (vel, "velocity"))
    tbl = np.ascontiguousarray(table, dtype=np.float64)
    off = np.ascontiguousarray(offsets, dtype=np.int64)
    if tbl.ndim != 2 or tbl.shape[1] != COLUMNS:
        raise ValueError(f"table: expected shape (T, {COLUMNS}), got {tbl.shape}")
    if off.shape != (n + 1,) or off[0] != 0 or off[-1] != tbl.shape[0] or (np.diff(off) < 0).any():
        raise ValueError(f"offsets: expected {n + 1} non-decreasing row offsets from 0 to {tbl.shape[0]}")
    if tick < 0 or dt_ns <= 0:
        raise ValueError(f"need tick >= 0 and dt_ns > 0, got tick={tick}, dt_ns={dt_ns}")
    pos_o, vel_o = np.empty((n, 3)), np.empty((n, 3))
    _intruder_loop(pos, vel, int(tick), int(dt_ns), tbl, off, pos_o, vel_o)
    return pos_o, vel_o
