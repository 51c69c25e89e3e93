"""Conflict prediction: closest approach, loss-of-separation interval, Theorem 1.

Relative geometry (MATH.md): ``r = p_i - p_o`` is where the intruder is seen
from the own UAV, ``u = v_o - v_i`` how the own UAV moves seen from the
intruder, so the separation is ``d(t) = |r - u t|`` and
``d(t)^2 = |u|^2 t^2 - 2 (r.u) t + |r|^2``.

Every kernel takes absolute positions and velocities and forms ``r, u`` row by
row, so callers never have to, and results are invariant under a translation
of all positions (up to the rounding of the subtraction).
"""

from __future__ import annotations

import numpy as np

from ._arrays import params, same_rows, stride, vectors
from .jit import njit

INF = np.inf


@njit(cache=True, inline="always")
def quadratic_interval(rr, ru, uu, radius2):
    """The open interval of t where ``uu t^2 - 2 ru t + rr < radius2``.

    Returns ``(lo, hi)``; empty when ``lo >= hi``. Roots use the stable
    (citardauq) form, so a pair grazing the sphere from far away keeps its
    digits. Zero relative speed: all of time when inside, none otherwise.
    """
    c = rr - radius2
    if uu == 0.0:
        if c < 0.0:
            return -INF, INF
        return 0.0, 0.0
    disc = ru * ru - uu * c
    if disc <= 0.0:
        return 0.0, 0.0
    sq = np.sqrt(disc)
    if ru >= 0.0:
        q = ru + sq
        return c / q, q / uu
    q = ru - sq
    return q / uu, c / q


@njit(cache=True, inline="always")
def detect_row(rx, ry, rz, ux, uy, uz, sep, horizon, half_height):
    """Closest approach within [0, horizon] and the loss-of-separation interval.

    ``half_height`` is +inf for the sphere of radius ``sep``; finite, the
    volume is the cylinder of horizontal radius ``sep`` and that half-height
    (the horizontal quadratic intersected with ``|r_z - u_z t| < H``).
    Returns ``(conflict, t_cpa, d_cpa, t_in, t_out)``, ``t_in``/``t_out``
    clipped to [0, horizon] and NaN when there is no conflict.
    """
    ru = rx * ux + ry * uy + rz * uz
    uu = ux * ux + uy * uy + uz * uz
    t_cpa = 0.0
    if uu > 0.0:
        t_cpa = min(max(ru / uu, 0.0), horizon)
    dx = rx - ux * t_cpa
    dy = ry - uy * t_cpa
    dz = rz - uz * t_cpa
    d_cpa = np.sqrt(dx * dx + dy * dy + dz * dz)
    if half_height == INF:
        lo, hi = quadratic_interval(rx * rx + ry * ry + rz * rz, ru, uu, sep * sep)
    else:
        lo, hi = quadratic_interval(
            rx * rx + ry * ry, rx * ux + ry * uy, ux * ux + uy * uy, sep * sep
        )
        if uz == 0.0:
            if abs(rz) >= half_height:
                hi = lo
        else:
            a = (rz - half_height) / uz
            b = (rz + half_height) / uz
            lo = max(lo, min(a, b))
            hi = min(hi, max(a, b))
    if lo < hi and lo < horizon and hi > 0.0:
        return True, t_cpa, d_cpa, max(lo, 0.0), min(hi, horizon)
    return False, t_cpa, d_cpa, np.nan, np.nan


DETECTION_COLUMNS = ("conflict", "t_cpa_s", "d_cpa_m", "t_in_s", "t_out_s")


@njit(cache=True, inline="always")
def detect_into(out, k, p_o, v_o, p_i, v_i, sep, horizon, half_height):
    """Row ``k`` of the detection, written to ``out[k, :5]`` (DETECTION_COLUMNS)."""
    c, tc, dc, ti, to = detect_row(
        p_i[k, 0] - p_o[k, 0], p_i[k, 1] - p_o[k, 1], p_i[k, 2] - p_o[k, 2],
        v_o[k, 0] - v_i[k, 0], v_o[k, 1] - v_i[k, 1], v_o[k, 2] - v_i[k, 2],
        sep, horizon, half_height,
    )
    out[k, 0], out[k, 1], out[k, 2], out[k, 3], out[k, 4] = c, tc, dc, ti, to


@njit(cache=True)
def _detect_loop(p_o, v_o, p_i, v_i, prm, out):
    ps = stride(prm)
    for k in range(p_o.shape[0]):
        j = k * ps
        detect_into(out, k, p_o, v_o, p_i, v_i, prm[j, 0], prm[j, 1], prm[j, 2])


class Detection:
    """Per-row prediction, a columnar view over one ``(N, 5)`` float block.

    One block instead of five arrays keeps the single-pair call cheap; the
    columns are read lazily. ``t_in_s``/``t_out_s`` are NaN without conflict.
    """

    __slots__ = ("block",)

    def __init__(self, block: np.ndarray):
        self.block = block

    @property
    def conflict(self) -> np.ndarray:
        return self.block[:, 0] != 0.0

    @property
    def t_cpa_s(self) -> np.ndarray:
        return self.block[:, 1]

    @property
    def d_cpa_m(self) -> np.ndarray:
        return self.block[:, 2]

    @property
    def t_in_s(self) -> np.ndarray:
        return self.block[:, 3]

    @property
    def t_out_s(self) -> np.ndarray:
        return self.block[:, 4]


def pair_arrays(p_own, v_own, p_intruder, v_intruder, own_velocity_name="v_own"):
    """The four ``(N, 3)`` inputs of a pair kernel, checked, and their row count."""
    p_o, v_o = vectors(p_own, "p_own"), vectors(v_own, own_velocity_name)
    p_i, v_i = vectors(p_intruder, "p_intruder"), vectors(v_intruder, "v_intruder")
    n = same_rows((p_o, "p_own"), (v_o, own_velocity_name), (p_i, "p_intruder"), (v_i, "v_intruder"))
    return p_o, v_o, p_i, v_i, n


def detect(p_own, v_own, p_intruder, v_intruder, separation_m, lookahead_s, half_height_m=np.inf) -> Detection:
    """Conflict prediction for N own/intruder pairs (Defs. 4-6, Prop. 3).

    A conflict is a time t in [0, T] with the intruder inside the protected
    volume; for the sphere that is ``d_cpa < S`` (Prop. 3). ``t_cpa`` is the
    3D closest approach clamped to [0, T] for both volumes.
    """
    p_o, v_o, p_i, v_i, n = pair_arrays(p_own, v_own, p_intruder, v_intruder)
    prm = params(n, separation_m=separation_m, lookahead_s=lookahead_s, half_height_m=half_height_m)
    out = np.empty((n, 5))
    _detect_loop(p_o, v_o, p_i, v_i, prm, out)
    return Detection(out)


@njit(cache=True, inline="always")
def in_cone_row(rx, ry, rz, ux, uy, uz, radius):
    """Theorem 1: with unbounded horizon, ``u`` lies inside the collision cone.

    Closing (``r.u > 0``) and ``(r.u)^2 > |u|^2 (|r|^2 - S^2)``: the cone of
    axis ``r`` and half-angle ``asin(S/|r|)``. Already inside the sphere
    counts as a collision.
    """
    rr = rx * rx + ry * ry + rz * rz
    c = rr - radius * radius
    if c < 0.0:
        return True
    ru = rx * ux + ry * uy + rz * uz
    uu = ux * ux + uy * uy + uz * uz
    return ru > 0.0 and ru * ru > uu * c


@njit(cache=True)
def _cone_loop(p_o, v_o, p_i, v_i, prm, out):
    ps = stride(prm)
    for k in range(p_o.shape[0]):
        out[k] = in_cone_row(
            p_i[k, 0] - p_o[k, 0], p_i[k, 1] - p_o[k, 1], p_i[k, 2] - p_o[k, 2],
            v_o[k, 0] - v_i[k, 0], v_o[k, 1] - v_i[k, 1], v_o[k, 2] - v_i[k, 2],
            prm[k * ps, 0],
        )


def in_collision_cone(p_own, v_own, p_intruder, v_intruder, radius_m) -> np.ndarray:
    """Theorem 1 for N pairs: True where the pair collides if both keep their velocities."""
    p_o, v_o, p_i, v_i, n = pair_arrays(p_own, v_own, p_intruder, v_intruder)
    out = np.empty(n, np.bool_)
    _cone_loop(p_o, v_o, p_i, v_i, params(n, radius_m=radius_m), out)
    return out
