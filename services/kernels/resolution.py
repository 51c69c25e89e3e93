"""Minimum-deviation avoidance velocity, tangent to the intruder's reserve sphere.

The paper's problem (21)-(24) without dynamics: choose the velocity ``v``
nearest the desired ``v_d`` with ``v - v_i`` on or outside the collision cone
of the reserve sphere (radius ``S'``). Its analytical solution (eq. 25,
MATH.md "Avoidance as optimisation"): project ``u_d = v_d - v_i`` on the
cone generator lying in the plane of ``u_d`` and ``r``; the change is
``|u_d| sin(alpha - beta)``.

Choices this module makes (MATH.md asks for them to be documented):

- Trigger: a resolution is computed only when ``u_d`` enters the reserve
  sphere within the look-ahead ``T`` (``t_in <= T``); otherwise ``v = v_d``.
  The tangent itself is that of the unbounded-horizon cone, so the result is
  conflict-free for every horizon.
- Special case (``beta < special_tol_rad``: ``u_d`` points at the centre):
  the plane is taken through ``side_hint`` when one is given (its part
  normal to the line of sight: a service passes the side it flew last tick,
  so neither noise nor its own route guidance flips the side of passage),
  else through the horizontal right-hand side of the line of sight,
  ``e_p = normalise(e_r x z)`` (both aircraft turn right, rules of the
  air); when the line of sight is vertical, the right-hand side of the
  desired horizontal velocity, and east when that is zero too.
- Speed limits (exact): along the tangent ray ``v(s) = v_i + s t, s >= 0``,
  the ``s`` nearest ``s* = u_d . t`` with ``V_min <= |v(s)| <= V_max`` (two
  quadratics in ``s``). If the ray has no admissible speed, the other
  tangent of the same plane is tried; if neither has one, the emergency
  escape is flown. ``V_min = V_max = |v_d|`` gives Bilimoria's
  constant-speed variant (``constant_speed=True``).
- Emergency (already inside the reserve, ``|r| < S'``): no tangent exists;
  ``v = V_max (-e_r)``, straight away from the intruder (``|v_d|`` when no
  ``V_max`` is given), which maximises the opening rate ``-e_r . (v - v_i)``
  over ``|v| <= V_max``. Coincident positions escape to the right of ``v_d``.
"""

from __future__ import annotations

import numpy as np

from ._arrays import params, stride, vectors
from .geometry import INF, Detection, detect_into, pair_arrays, quadratic_interval
from .jit import njit

MODE_NONE = 0
MODE_TANGENT = 1
MODE_EMERGENCY = 2
MODE_NAMES = ("none", "tangent", "emergency")

DEFAULT_SPECIAL_TOL_RAD = 1e-3


@njit(cache=True, inline="always")
def _right_of(x, y, z, fx, fy):
    """Unit horizontal right-hand side of (x, y, z) (``(x, y, z) x z_hat``); of (fx, fy) if vertical."""
    hx, hy = y, -x
    h = np.sqrt(hx * hx + hy * hy)
    if h <= 1e-12 * np.sqrt(x * x + y * y + z * z):
        hx, hy = fy, -fx
        h = np.sqrt(hx * hx + hy * hy)
        if h == 0.0:
            return 1.0, 0.0, 0.0
    return hx / h, hy / h, 0.0


@njit(cache=True, inline="always")
def _unit_normal(px, py, pz, ex, ey, ez):
    """The unit part of p normal to the unit e (Gram-Schmidt twice), or 0 when p is along e.

    Twice, because when u_d nearly points at the intruder one pass leaves a
    rounding error along e_r as large as the normal part itself.
    """
    n0 = np.sqrt(px * px + py * py + pz * pz)
    for _ in range(2):
        d = px * ex + py * ey + pz * ez
        px, py, pz = px - d * ex, py - d * ey, pz - d * ez
    w = np.sqrt(px * px + py * py + pz * pz)
    if w <= 1e-9 * n0 or w == 0.0:
        return 0.0, 0.0, 0.0
    return px / w, py / w, pz / w


@njit(cache=True, inline="always")
def _ray_speed_window(vix, viy, viz, tx, ty, tz, s_star, v_min, v_max):
    """The admissible ``s >= 0`` nearest ``s_star`` on ``v_i + s t``, or -1 if none.

    ``|v(s)|^2 = s^2 + 2 b s + c0`` with ``b = v_i . t``: the upper limit keeps
    ``s`` in ``[-b - wU, -b + wU]``, the lower one removes ``(-b - wL, -b + wL)``,
    leaving at most two intervals; the nearest point of either is the answer
    because ``|v(s) - v_d|`` is convex in ``s``.
    """
    b = vix * tx + viy * ty + viz * tz
    m2 = (vix * vix + viy * viy + viz * viz) - b * b
    if m2 < 0.0:
        m2 = 0.0
    lo, hi = 0.0, INF
    if v_max < INF:
        w2 = v_max * v_max - m2
        if w2 < 0.0:
            return -1.0
        w = np.sqrt(w2)
        lo, hi = max(lo, -b - w), -b + w
    gap_lo, gap_hi = INF, INF
    if v_min > 0.0:
        w2 = v_min * v_min - m2
        if w2 > 0.0:
            w = np.sqrt(w2)
            gap_lo, gap_hi = -b - w, -b + w
    best = -1.0
    best_err = INF
    # Interval A: [lo, min(hi, gap_lo)]; interval B: [max(lo, gap_hi), hi].
    a_hi = min(hi, gap_lo)
    if lo <= a_hi:
        s = min(max(s_star, lo), a_hi)
        best, best_err = s, abs(s - s_star)
    if gap_hi < INF:
        b_lo = max(lo, gap_hi)
        if b_lo <= hi:
            s = min(max(s_star, b_lo), hi)
            if abs(s - s_star) < best_err:
                best = s
    return best


@njit(cache=True, inline="always")
def manoeuvre_plane(ux, uy, uz, ex, ey, ez, vdx, vdy, special_tol, hx, hy, hz):
    """Unit ``e_p`` spanning, with the line of sight ``e_r``, the plane of the manoeuvre.

    The part of ``u_d`` normal to ``e_r``; in the special case (``u_d``
    within ``special_tol`` of ``e_r``, or too close for its normal part to
    carry a direction) the side hint's normal part, and without a hint the
    right-hand rule of the module docstring.
    """
    a = ux * ex + uy * ey + uz * ez
    px, py, pz = ux - a * ex, uy - a * ey, uz - a * ez
    w = np.sqrt(px * px + py * py + pz * pz)
    if w <= np.tan(special_tol) * a or w <= 1e-12 * np.sqrt(ux * ux + uy * uy + uz * uz):
        px, py, pz = _unit_normal(hx, hy, hz, ex, ey, ez)
        if px == 0.0 and py == 0.0 and pz == 0.0:
            return _right_of(ex, ey, ez, vdx, vdy)
        return px, py, pz
    return _unit_normal(px, py, pz, ex, ey, ez)


@njit(cache=True, inline="always")
def resolve_row(pox, poy, poz, vdx, vdy, vdz, pix, piy, piz, vix, viy, viz,
                reserve, horizon, v_min, v_max, special_tol, hx, hy, hz):
    """One pair: ``(mode, vx, vy, vz)`` of the minimum-deviation velocity."""
    rx, ry, rz = pix - pox, piy - poy, piz - poz
    ux, uy, uz = vdx - vix, vdy - viy, vdz - viz
    rr = rx * rx + ry * ry + rz * rz
    dist = np.sqrt(rr)
    if dist >= reserve:
        lo, hi = quadratic_interval(rr, rx * ux + ry * uy + rz * uz, ux * ux + uy * uy + uz * uz,
                                    reserve * reserve)
        if not (lo < hi and lo < horizon and hi > 0.0):
            return MODE_NONE, vdx, vdy, vdz
        ex, ey, ez = rx / dist, ry / dist, rz / dist
        sin_a = reserve / dist
        cos_a = np.sqrt(max(1.0 - sin_a * sin_a, 0.0))
        px, py, pz = manoeuvre_plane(ux, uy, uz, ex, ey, ez, vdx, vdy, special_tol, hx, hy, hz)
        for side in (1.0, -1.0):
            tx = cos_a * ex + side * sin_a * px
            ty = cos_a * ey + side * sin_a * py
            tz = cos_a * ez + side * sin_a * pz
            s_star = ux * tx + uy * ty + uz * tz
            s = _ray_speed_window(vix, viy, viz, tx, ty, tz, s_star, v_min, v_max)
            if s >= 0.0:
                return MODE_TANGENT, vix + s * tx, viy + s * ty, viz + s * tz
    # Emergency: inside the reserve, or no admissible speed on either tangent.
    speed = v_max if v_max < INF else np.sqrt(vdx * vdx + vdy * vdy + vdz * vdz)
    if dist > 0.0:
        return MODE_EMERGENCY, -speed * rx / dist, -speed * ry / dist, -speed * rz / dist
    ex, ey, ez = _right_of(vdx, vdy, vdz, 0.0, 1.0)
    return MODE_EMERGENCY, speed * ex, speed * ey, speed * ez


@njit(cache=True, inline="always")
def resolve_into(out, k, col, p_o, v_d, p_i, v_i, reserve, horizon, v_min, v_max, special_tol, side, ks):
    """Row ``k`` of the resolution, written to ``out[k, col:col + 5]`` (RESOLUTION_COLUMNS)."""
    m, x, y, z = resolve_row(
        p_o[k, 0], p_o[k, 1], p_o[k, 2], v_d[k, 0], v_d[k, 1], v_d[k, 2],
        p_i[k, 0], p_i[k, 1], p_i[k, 2], v_i[k, 0], v_i[k, 1], v_i[k, 2],
        reserve, horizon, v_min, v_max, special_tol, side[ks, 0], side[ks, 1], side[ks, 2],
    )
    ex, ey, ez = x - v_d[k, 0], y - v_d[k, 1], z - v_d[k, 2]
    out[k, col], out[k, col + 1], out[k, col + 2], out[k, col + 3] = m, x, y, z
    out[k, col + 4] = np.sqrt(ex * ex + ey * ey + ez * ez)


@njit(cache=True, inline="always")
def _speeds(prm, j, col, v_d, k, constant_speed):
    """(V_min, V_max) of row k: the parameters, or ``|v_d|`` twice for constant speed."""
    if constant_speed:
        speed = np.sqrt(v_d[k, 0] ** 2 + v_d[k, 1] ** 2 + v_d[k, 2] ** 2)
        return speed, speed
    return prm[j, col], prm[j, col + 1]


@njit(cache=True)
def _resolve_loop(p_o, v_d, p_i, v_i, prm, special_tol, constant_speed, side, out):
    ps, ss = stride(prm), stride(side)
    for k in range(p_o.shape[0]):
        j = k * ps
        v_min, v_max = _speeds(prm, j, 2, v_d, k, constant_speed)
        resolve_into(out, k, 0, p_o, v_d, p_i, v_i, prm[j, 0], prm[j, 1], v_min, v_max, special_tol, side, k * ss)


@njit(cache=True)
def _detect_resolve_loop(p_o, v_d, p_i, v_i, prm, special_tol, constant_speed, side, out):
    ps, ss = stride(prm), stride(side)
    for k in range(p_o.shape[0]):
        j = k * ps
        detect_into(out, k, p_o, v_d, p_i, v_i, prm[j, 0], prm[j, 1], prm[j, 2])
        v_min, v_max = _speeds(prm, j, 4, v_d, k, constant_speed)
        resolve_into(out, k, 5, p_o, v_d, p_i, v_i, prm[j, 3], prm[j, 1], v_min, v_max, special_tol, side, k * ss)


RESOLUTION_COLUMNS = ("mode", "vx_mps", "vy_mps", "vz_mps", "deviation_mps")


class Resolution:
    """Per-row avoidance, a columnar view over one ``(N, 5)`` float block.

    ``mode`` is one of MODE_NONE, MODE_TANGENT, MODE_EMERGENCY; ``velocity``
    the commanded velocity (N, 3); ``deviation_mps`` is ``|v - v_d|``.
    """

    __slots__ = ("block",)

    def __init__(self, block: np.ndarray):
        self.block = block

    @property
    def mode(self) -> np.ndarray:
        return self.block[:, 0].astype(np.int8)

    @property
    def velocity(self) -> np.ndarray:
        return self.block[:, 1:4]

    @property
    def deviation_mps(self) -> np.ndarray:
        return self.block[:, 4]


NO_SIDE_HINT = np.zeros((1, 3))


def _side(side_hint, n):
    """The side-hint rows (1 shared or n), zeros meaning no hint."""
    if side_hint is None:
        return NO_SIDE_HINT
    side = vectors(side_hint, "side_hint")
    if side.shape[0] not in (1, n):
        raise ValueError(f"side_hint: expected 1 or {n} rows, got {side.shape[0]}")
    return side


def resolve(p_own, v_desired, p_intruder, v_intruder, reserve_m, lookahead_s=np.inf,
            v_min_mps=0.0, v_max_mps=np.inf, *, constant_speed=False,
            special_tol_rad=DEFAULT_SPECIAL_TOL_RAD, side_hint=None) -> Resolution:
    """Minimum-deviation velocity for N pairs against the reserve sphere (eq. 25).

    ``side_hint`` (1 or N rows, optional): in the special case the plane of
    the manoeuvre goes through it instead of the right-hand rule.
    """
    p_o, v_d, p_i, v_i, n = pair_arrays(p_own, v_desired, p_intruder, v_intruder, "v_desired")
    prm = params(n, reserve_m=reserve_m, lookahead_s=lookahead_s, v_min_mps=v_min_mps, v_max_mps=v_max_mps)
    out = np.empty((n, 5))
    _resolve_loop(p_o, v_d, p_i, v_i, prm, float(special_tol_rad), bool(constant_speed), _side(side_hint, n), out)
    return Resolution(out)


def detect_and_resolve(p_own, v_desired, p_intruder, v_intruder, separation_m, lookahead_s,
                       reserve_m, half_height_m=np.inf, v_min_mps=0.0, v_max_mps=np.inf, *,
                       constant_speed=False, special_tol_rad=DEFAULT_SPECIAL_TOL_RAD, side_hint=None):
    """Prediction on the desired velocity and its resolution, fused in one pass over the rows.

    Returns ``(Detection, Resolution)``, the same results as :func:`detect`
    then :func:`resolve`, with one read of the inputs.
    """
    p_o, v_d, p_i, v_i, n = pair_arrays(p_own, v_desired, p_intruder, v_intruder, "v_desired")
    prm = params(n, separation_m=separation_m, lookahead_s=lookahead_s, half_height_m=half_height_m,
                 reserve_m=reserve_m, v_min_mps=v_min_mps, v_max_mps=v_max_mps)
    out = np.empty((n, 10))
    _detect_resolve_loop(p_o, v_d, p_i, v_i, prm, float(special_tol_rad), bool(constant_speed),
                         _side(side_hint, n), out)
    return Detection(out[:, :5]), Resolution(out[:, 5:])


@njit(cache=True, inline="always")
def reserve_radius_row(separation_m, intruder_accel_mps2, response_s, sigma_m, k_sigma, extra_m):
    """Reserve design (4.1) of one track, for njit code: ``S' = S + a_max t_r^2 / 2 + k sigma + extra``.

    ``a_max t_r^2 / 2`` bounds how far the intruder can stray from its
    predicted straight line within the response time; ``k sigma`` covers
    track uncertainty when the estimate is noisy.
    """
    return separation_m + 0.5 * intruder_accel_mps2 * response_s ** 2 + k_sigma * sigma_m + extra_m


@njit(cache=True)
def _reserve_loop(prm, out):
    ps = stride(prm)
    for k in range(out.shape[0]):
        j = k * ps
        out[k] = reserve_radius_row(prm[j, 0], prm[j, 1], prm[j, 2], prm[j, 3], prm[j, 4], prm[j, 5])


def reserve_radius(separation_m, intruder_accel_mps2=2.0, response_s=5.0, sigma_m=0.0,
                   k_sigma=2.0, extra_m=0.0):
    """:func:`reserve_radius_row` on scalars or ``(N,)`` arrays (an array of their common length).

    All scalars give a numpy scalar.
    """
    named = {"separation_m": separation_m, "intruder_accel_mps2": intruder_accel_mps2, "response_s": response_s,
             "sigma_m": sigma_m, "k_sigma": k_sigma, "extra_m": extra_m}
    n = max(np.size(v) for v in named.values())
    out = np.empty(n)
    _reserve_loop(params(n, **named), out)
    return out[0] if all(np.ndim(v) == 0 for v in named.values()) else out
