"""Route following and return to route (MATH.md, "After the conflict":
anticollision guidance → back to the preset route).

Routes of N vehicles are padded arrays: ``waypoints`` (N, W, 3) and
``n_waypoints`` (N,) int64 (rows ``waypoints[i, :n_waypoints[i]]`` are used,
the padding is ignored). Leg state per vehicle: ``wp_index`` (N,) int64, the
waypoint being flown to, and ``leg_start`` (N, 3), where the current leg
began (the initial position, then each reached waypoint).

Choices (documented here, parameters where a user may want another one):

* Waypoint switching: the index advances when the vehicle is within
  ``acceptance_m`` of the waypoint OR has passed the plane through the
  waypoint perpendicular to the leg (along-track distance ≥ leg length).
  The second test keeps a vehicle pushed off route by an avoidance from
  circling back to a waypoint it missed. The reached waypoint (not the
  vehicle position) becomes ``leg_start``. Several waypoints can be passed
  in one call; zero-length legs (|wp − leg_start| ≤ ``min_leg_m``, default
  1e-9 m) are skipped.
* Return to route = carrot chasing (pure pursuit) on the current leg:
  project the position on the leg segment (along-track s clamped to
  [0, L]), put the carrot ``lookahead_m`` further along the leg, clamped at
  the waypoint, and fly at ``cruise_speed_mps`` toward it. A vehicle d
  metres off the leg (carrot not clamped) thus heads back at
  atan(d / lookahead) to the leg, and converges on the leg rather than
  flying direct to the waypoint. If the vehicle sits exactly on the carrot
  (only when the carrot is the waypoint with acceptance 0), it flies along
  the leg.
* ``cross_track_m`` = distance (3D, ≥ 0) from the position to the infinite
  leg line, for the avoid/return hysteresis of the avoidance step.
* A route does not end at its last waypoint: :func:`planned_path` extends
  the last leg (or, with no waypoints, the initial velocity) far ahead, so
  the vehicle rejoins and keeps the final track after an avoidance instead
  of holding whatever heading it had when it passed the last waypoint.
* No waypoints or past the last one: hold the current velocity direction at
  cruise speed, v_d = cruise · unit(velocity), cross-track 0. A zero
  velocity then gives v_d = 0 (no direction to hold; the guidance law holds
  heading and path angle for a zero command).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ._arrays import check_limits, first_outside, limits, params, same_rows, stride, vectors
from .jit import njit

__all__ = ["RouteGuidance", "planned_path", "route_desired_velocity", "route_row"]

EXTENSION_M = 1.0e7


class RouteGuidance(NamedTuple):
    v_desired: np.ndarray      # (N, 3) m/s
    wp_index: np.ndarray       # (N,) int64, updated
    leg_start: np.ndarray      # (N, 3), updated
    cross_track_m: np.ndarray  # (N,)


@njit(cache=True, inline="always")
def _along(dx, dy, dz, speed, fx, fy, fz):
    """``speed`` along (dx, dy, dz), or (fx, fy, fz) when that is zero."""
    d = math.sqrt(dx * dx + dy * dy + dz * dz)
    if d > 0.0:
        k = speed / d
        return k * dx, k * dy, k * dz
    return fx, fy, fz


@njit(cache=True)
def route_row(px, py, pz, vx, vy, vz, waypoints, n_wp, wp_index, sx, sy, sz,
              cruise, lookahead, acceptance, min_leg):
    """One vehicle, for other njit code: position, velocity, its ``(W, 3)`` waypoints
    (the first ``n_wp`` used), the waypoint flown to and the leg start.

    Returns ``(vdx, vdy, vdz, wp_index, sx, sy, sz, cross_track_m)``: the desired
    velocity, the updated waypoint index and leg start, the cross-track error.
    """
    idx = wp_index
    n = n_wp

    # --- waypoint switching ---
    lx = 0.0
    ly = 0.0
    lz = 0.0
    length = 0.0
    along = 0.0
    while idx < n:
        wx = waypoints[idx, 0]
        wy = waypoints[idx, 1]
        wz = waypoints[idx, 2]
        lx = wx - sx
        ly = wy - sy
        lz = wz - sz
        length = math.sqrt(lx * lx + ly * ly + lz * lz)
        dx = wx - px
        dy = wy - py
        dz = wz - pz
        dist = math.sqrt(dx * dx + dy * dy + dz * dz)
        if length > min_leg:
            along = ((px - sx) * lx + (py - sy) * ly + (pz - sz) * lz) / length
        if length <= min_leg or dist <= acceptance or along >= length:
            sx = wx
            sy = wy
            sz = wz
            idx += 1
            continue
        break

    if idx >= n:
        # --- no route left: hold the velocity direction at cruise speed ---
        vdx, vdy, vdz = _along(vx, vy, vz, cruise, 0.0, 0.0, 0.0)
        return vdx, vdy, vdz, idx, sx, sy, sz, 0.0

    # --- carrot chasing on the leg ---
    ux = lx / length
    uy = ly / length
    uz = lz / length
    # cross-track: distance to the infinite leg line
    ox = px - sx - along * ux
    oy = py - sy - along * uy
    oz = pz - sz - along * uz
    cross_track = math.sqrt(ox * ox + oy * oy + oz * oz)

    s = along
    if s < 0.0:
        s = 0.0
    elif s > length:
        s = length
    c = s + lookahead
    if c > length:
        c = length
    vdx, vdy, vdz = _along(sx + c * ux - px, sy + c * uy - py, sz + c * uz - pz, cruise,
                           cruise * ux, cruise * uy, cruise * uz)
    return vdx, vdy, vdz, idx, sx, sy, sz, cross_track


@njit(cache=True)
def _route_loop(position, velocity, waypoints, ints, leg_start, prm, v_ls,
                idx_out, xt_out):
    """Rows of ``route_row``. ``ints`` (N, 2) int64: n_waypoints, wp_index;
    ``prm`` columns as ``_LIMITS``; ``v_ls`` (2, N, 3): v_desired, leg_start."""
    ps = stride(prm)
    v_out = v_ls[0]
    ls_out = v_ls[1]
    for i in range(position.shape[0]):
        j = i * ps
        (v_out[i, 0], v_out[i, 1], v_out[i, 2], idx_out[i], ls_out[i, 0], ls_out[i, 1], ls_out[i, 2],
         xt_out[i]) = route_row(
            position[i, 0], position[i, 1], position[i, 2], velocity[i, 0], velocity[i, 1], velocity[i, 2],
            waypoints[i], ints[i, 0], ints[i, 1], leg_start[i, 0], leg_start[i, 1], leg_start[i, 2],
            prm[j, 0], prm[j, 1], prm[j, 2], prm[j, 3])


# Columns of the parameter block, in order, with their admissible ranges.
_LIMITS = limits(
    cruise_speed_mps=(0.0, math.inf, "cruise_speed_mps must be >= 0"),
    lookahead_m=(math.nextafter(0.0, 1.0), math.inf, "lookahead_m must be > 0"),
    acceptance_m=(0.0, math.inf, "acceptance_m must be >= 0"),
    min_leg_m=(0.0, math.inf, "min_leg_m must be >= 0"),
)
_INT_MAX = np.iinfo(np.int64).max


def route_desired_velocity(position, velocity, waypoints, n_waypoints,
                           wp_index, leg_start, cruise_speed_mps, lookahead_m,
                           acceptance_m, *, min_leg_m=1e-9) -> RouteGuidance:
    """Desired velocity of N route-following vehicles (carrot chasing on the
    current leg), with waypoint switching (see the module docstring).

    Parameters
    ----------
    position, velocity : (N, 3) ENU, m and m/s.
    waypoints : (N, W, 3) padded routes; n_waypoints : (N,) int, 0 ≤ n ≤ W.
    wp_index : (N,) int ≥ 0, waypoint being flown to (≥ n_waypoints: route
        finished). leg_start : (N, 3) start of the current leg.
    cruise_speed_mps (≥ 0), lookahead_m (> 0), acceptance_m (≥ 0): scalars or
        (N,). min_leg_m : legs not longer than this are skipped.

    Returns ``RouteGuidance(v_desired (N,3), wp_index (N,) int64, leg_start
    (N,3), cross_track_m (N,))``, new arrays (inputs are not modified).
    """
    pos = vectors(position, "position")
    vel = vectors(velocity, "velocity")
    ls = vectors(leg_start, "leg_start")
    n = same_rows((pos, "position"), (vel, "velocity"), (ls, "leg_start"))
    wps = np.ascontiguousarray(waypoints, dtype=np.float64)
    if wps.ndim == 2 and wps.shape[1] == 3 and n == 1:
        wps = wps.reshape(1, wps.shape[0], 3)
    if wps.ndim != 3 or wps.shape[0] != n or wps.shape[2] != 3:
        raise ValueError(f"waypoints must have shape ({n}, W, 3), got {wps.shape}")
    w = wps.shape[1]
    ints = np.empty((n, 2), dtype=np.int64)  # n_waypoints, wp_index
    for col, name, x in ((0, "n_waypoints", n_waypoints), (1, "wp_index", wp_index)):
        try:
            ints[:, col] = x
        except ValueError:
            raise ValueError(f"{name}: expected an integer or shape ({n},), got {np.shape(x)}") from None
    bad = first_outside(ints, np.array((0, 0)), np.array((w, _INT_MAX)))
    if bad == 0:
        raise ValueError(f"n_waypoints must be in [0, {w}]")
    if bad == 1:
        raise ValueError("wp_index must be >= 0")
    prm = params(n, cruise_speed_mps=cruise_speed_mps, lookahead_m=lookahead_m,
                 acceptance_m=acceptance_m, min_leg_m=min_leg_m)
    check_limits(prm, _LIMITS)

    v_ls = np.empty((2, n, 3))  # v_desired, leg_start: one block, contiguous (N, 3) each
    idx_out = np.empty(n, dtype=np.int64)
    xt_out = np.empty(n)
    _route_loop(pos, vel, wps, ints, ls, prm, v_ls, idx_out, xt_out)
    return RouteGuidance(v_ls[0], idx_out, v_ls[1], xt_out)


def planned_path(start, velocity, waypoints, extension_m=EXTENSION_M) -> np.ndarray:
    """The waypoints to fly, ``(W + 1, 3)``: ``waypoints`` then a point ``extension_m`` beyond.

    The extra point continues the last leg (from ``start`` when there is
    one waypoint), or the initial ``velocity`` when there are none; a zero
    velocity and no waypoints gives just the start (hold position ahead).
    """
    start = np.asarray(start, dtype=np.float64).reshape(3)
    wps = np.asarray(waypoints, dtype=np.float64).reshape(-1, 3)
    points = np.vstack([start, wps])
    direction = points[-1] - points[-2] if len(points) > 1 else np.asarray(velocity, dtype=np.float64)
    norm = float(np.linalg.norm(direction))
    if norm == 0.0:
        return wps
    return np.vstack([wps, points[-1] + direction * (extension_m / norm)])

