"""One own UAV's per-tick decisions as njit kernels over arrays: conflict assessment and avoidance.

The conflict and avoidance services' steps are thin wrappers around these
two kernels (message checks, track id <-> row mapping, Struct building), so
any other njit code — a Monte Carlo engine flying many encounters in one
compiled loop — calls exactly what the services run, with the same
arithmetic, bit for bit. No Python object is touched; the avoidance tick
allocates one ``(n,)`` scratch array (the union-of-cones solve, on the rare
ticks that need it, its own work arrays). Only ``out`` and the state
(updated in place) are written.

Conventions: ENU, SI units; float arrays are float64 and C-contiguous, stamps
int64 nanoseconds of the scenario clock. ``p_tr``/``v_tr`` are ``(K, 3)``
track positions/velocities, of which the first ``n`` rows are used (the rest
may be padding). Column and slot indices are the module constants below
(numba freezes them into callers at compile time); parameter blocks are built
by :func:`assess_params` / :func:`avoid_params` from named values. The
kernels check nothing: take the blocks of the services' configs
(``ConflictConfig.kernel_params``, ``AvoidanceConfig.kernel_params``,
validated when the config is built), ``AvoidanceConfig.waypoints`` and
``len(AvoidanceConfig.route)``.

Assessment — ``assess_tracks(p_own (3,), v_own (3,), p_tr, v_tr, sigma (K,), n, prm (ASSESS_PARAMS,), out (K, 8))``
    Row ``k < n`` of ``out`` gets, in ``ASSESS_COLUMNS`` order (indices
    ``A_*``): ``conflict`` (1.0/0.0: the separation volume is entered, or with
    ``well_clear`` set well clear is lost, within the look-ahead), ``t_cpa_s``, ``d_cpa_m``, ``threat_level`` (``THREAT_*``:
    3 inside the reserve, else 2 conflict, else 1 the reserve sphere entered
    within the look-ahead, else 0), ``reserve_m`` (``S + a t_r^2 / 2 + k sigma
    + extra``, :func:`resolution.reserve_radius_row`), ``t_in_s``/``t_out_s``
    (NaN without conflict) and ``range_m`` (the current distance).
    ``assess_row(p_own, v_own, p_i (3,), v_i (3,), sigma, prm, out_row (8,))``
    is one row.

Avoidance — ``avoid_tick(stamp_ns, own_stamp_ns, data_stamp_ns, tracks_stamp_ns, p_own (3,), v_own (3,),
p_tr, v_tr, reserve (K,), n, hint_row, waypoints (W, 3), n_wp, prm (AVOID_PARAMS,), state_f (STATE_F,),
state_i (STATE_I,), out (OUT,), lean (K,) = None, sense (K, 3) = None, los_sigma (K,) = None)``
    One tick of the avoidance service: the command at ``stamp_ns``.
    ``own_stamp_ns`` is the own state's stamp (``stamp_ns`` on an ordinary
    tick, older on a shell's timer tick), ``data_stamp_ns`` the older of the
    tracks' and the assessment's stamps, ``tracks_stamp_ns`` the tracks' (their
    positions' time); ``reserve`` are the assessed reserve
    radii; ``hint_row`` the row of the track the state remembers as the
    threat (its side of passage is kept near head-on), -1 for none: the
    caller remembers the identity of the last ``O_CHOSEN`` row (the service
    by track id) and passes its row of this tick; ``waypoints`` the planned
    path (first ``n_wp`` rows, see :func:`route.planned_path`). A caller
    whose data are always fresh (every tick's tracks of that tick) passes
    ``stamp_ns`` for all four stamps; ``los_sigma`` the tracks' velocity sigmas along the line of sight
    (:func:`line_of_sight_sigmas`; None: inf, no reserve is passed); ``turn_sigma`` the sigmas of their
    velocities' directions (:func:`turn_sigmas`; None: 0, the velocities trusted as they are).
    ``state_f``/``state_i`` are read, then overwritten with the state after the tick (start from
    :func:`initial_state`):

    - ``state_f``: ``F_ROLL`` roll command (rad); ``F_LEG:F_LEG + 3`` leg
      start (NaN: unset, the own position is taken); ``F_CLEAR`` time clear
      of every inflated reserve (s); ``F_SIDE:F_SIDE + 3`` relative velocity
      last flown against the threat (zeros: none); ``F_SAFE:F_SAFE + 3`` the
      velocity commanded on the last tick with fresh data (NaN: none);
      ``F_GHOST:F_GHOST + 7`` the threat's last estimate (position at
      ``I_GHOST``, velocity, reserve); ``F_PURSUIT:F_PURSUIT + 3`` the
      threat's velocity at ``I_PURSUIT``, ``F_PURSUIT + 3`` its turn rate
      toward the UAV over the last full window less its noise (rad/s),
      ``F_PURSUIT + 4`` its ``turn_sigma`` at ``I_PURSUIT``.
    - ``state_i``: ``I_MODE`` avoidance mode (``NOMINAL``, ``AVOID``,
      ``EMERGENCY``, ``RETURN``; a contingency leaves it as it was);
      ``I_WP`` waypoint flown to; ``I_STAMP`` stamp of the last tick, own
      state or timer (-1 before the first: the guidance step is then
      ``dt_s``; a tick older than it steps by 0); ``I_SINCE`` start of the
      current contingency (-1: none); ``I_GHOST`` the stamp of the threat's
      last estimate (-1: none), ``I_GHOST_LIVE`` 1 while its track lives, 0
      once it is a ghost; ``I_PURSUIT`` the tracks' stamp the pursuit
      window started at (-1: none).

    ``out`` gets ``O_MODE`` (the command's mode code, ``CONTINGENCY``
    included), ``O_V:O_V + 3`` commanded velocity, ``O_ROLL``, ``O_Q``
    pitch rate, ``O_SPEED`` (clipped to the speed limits), ``O_DEV``
    ``|v_cmd - v_desired|``, ``O_WP:O_WP + 3`` a waypoint along ``v_cmd``
    one route look-ahead away, ``O_CHOSEN`` the row of the track that drove
    the manoeuvre (-1: none, always in a contingency).

The avoidance tick (the service's method, :mod:`services.avoidance.step`):

1. the route's desired velocity ``v_d`` (carrot chasing, waypoint switching);
2. fresh data (both ages at most ``stale_after_s``): the tracks flown on
   their velocities to the own state's stamp when theirs is older, then
   every track resolved on ``v_d`` with the single-cone law (``resolve_row``, side hint on
   ``hint_row``; a row of ``lean`` above 0 on the cooperative rule's side, or on its row of ``sense``,
   the side a coordination message settled, where the two differ: ``cooperative.heeded_side``),
   reserves inflated by ``exit_margin`` (never beyond the current distance)
   while avoiding; a *held* reserve, the UAV inside it but at least
   ``core_m`` from its track (inside by the track's uncertainty only), is
   shrunk to just inside the current distance, so no velocity closing on that
   track is flown and none is an emergency (the nearest held track names the
   threat while nothing else does, so the mode stays ``avoid``), and so is a
   *passed* one, ``v_d`` opening from its track by ``passed_sigmas`` of its
   ``los_sigma`` (closer than ``passed_floor_m`` the UAV leaves it by
   :func:`_vertical_break` when nothing else is resolved); a *ghost*:
   when the threat's track is gone while avoiding (``hint_row`` -1: the
   tracker deleted it), its last estimate flown straight on with its last
   reserve is resolved like a track for ``ghost_s`` (it names the threat as
   the mode ``avoid``, with ``O_CHOSEN`` -1), so the UAV does not turn back
   to its route toward an intruder it no longer sees; an emergency (inside a reserve below its held floor, no
   admissible speed, or the union's) flies the flyable escape against every track (:func:`.escape.escape_row`:
   the reachable turn, climb or descent of the largest predicted margin from the NMAC cylinder scaled to the
   reserves, the tracks flown toward the UAV at ``escape_pursuit_rate_radps``); the most urgent track flown (an
   emergency, nearest
   first, else the earliest reserve entry, ties to the lowest row); if its velocity would enter another track's reserve within
   the look-ahead, the union-of-cones velocity instead (``multi.many_row``,
   at most ``multi.MAX_CONES`` cones solved together, the most urgent, the
   answer checked against every track: a bounded tick whatever the number
   of tracks); a *pursuer*, the threat's track turning toward the UAV at
   ``pursuit_rate_radps`` or more over the last ``pursuit_window_s``
   beyond :data:`PURSUIT_SIGMAS` of the turn its ``turn_sigma`` allows
   (:func:`_pursuit`), is not given the tangent, which it follows: the
   velocity is the flyable escape's, still ``avoid`` (the emergency stays
   what it was: inside the held floor, or no admissible velocity);
   without a threat, avoidance is left for ``return`` after ``hold_s``
   clear, and ``return`` for ``nominal`` below ``rejoin_cross_track_m``;
3. stale data (the tracks/assessment, or the own state on a timer tick, older
   than ``stale_after_s``): the contingency — the velocity of the last fresh
   tick for ``contingency_hold_s``, then the fallback (``FALLBACK_ROUTE``:
   ``v_d``; ``FALLBACK_LEVEL``: the own velocity, i.e. wings level and the
   path angle held); no track is resolved and the mode machine waits;
4. the guidance law (roll, pitch rate, speed) toward the command.
"""

from __future__ import annotations

import math

import numpy as np

from .cooperative import ALWAYS_SPECIAL_RAD, cooperative_side, heeded_side
from .escape import escape_row
from .geometry import INF, detect_row
from .guidance import guidance_row
from .jit import njit
from .multi import MAX_CONES, many_row
from .resolution import MODE_EMERGENCY, MODE_NONE, MODE_TANGENT, reserve_radius_row, resolve_row
from .route import route_row
from .wellclear import interval_row as wcv_interval_row

THREAT_CLEAR, THREAT_PROXIMATE, THREAT_CONFLICT, THREAT_EMERGENCY = 0, 1, 2, 3
"""Threat levels (the values of ``schemas.THREAT_*``)."""

ASSESS_PARAMS = ("separation_m", "lookahead_s", "half_height_m", "intruder_accel_mps2", "response_s",
                 "k_sigma", "extra_m", "well_clear", "dthr_m", "zthr_m", "tthr_s", "tcoa_s")
"""The assessment parameter block, in order (``half_height_m`` inf: the sphere; ``well_clear`` 1.0: the
conflict is a loss of well clear with the four thresholds after it, 0.0: of separation, the four unused)."""
(AP_SEPARATION, AP_LOOKAHEAD, AP_HALF_HEIGHT, AP_ACCEL, AP_RESPONSE, AP_K_SIGMA, AP_EXTRA, AP_WELL_CLEAR,
 AP_DTHR, AP_ZTHR, AP_TTHR, AP_TCOA) = range(12)

ASSESS_COLUMNS = ("conflict", "t_cpa_s", "d_cpa_m", "threat_level", "reserve_m", "t_in_s", "t_out_s", "range_m")
A_CONFLICT, A_T_CPA, A_D_CPA, A_THREAT, A_RESERVE, A_T_IN, A_T_OUT, A_RANGE = range(8)

COMMAND_MODES = ("nominal", "avoid", "emergency", "return", "contingency")
"""Names of the mode codes below (the ``AvoidanceCommand.mode`` strings)."""
NOMINAL, AVOID, EMERGENCY, RETURN, CONTINGENCY = range(5)

FALLBACKS = ("route", "level")
"""Names of the contingency fallback codes below."""
FALLBACK_ROUTE, FALLBACK_LEVEL = range(2)

AVOID_PARAMS = (
    "cruise_speed_mps", "lookahead_s", "dt_s", "speed_min_mps", "speed_max_mps",
    "tau_s", "roll_max_rad", "roll_rate_max_radps", "pitch_rate_max_radps", "heading_deadband_rad",
    "path_deadband_rad", "heading_hold_speed_mps", "route_lookahead_m", "waypoint_acceptance_m", "min_leg_m",
    "exit_margin", "hold_s", "rejoin_cross_track_m", "side_hold_rad", "stale_after_s", "contingency_hold_s",
    "fallback", "core_m", "ghost_s", "passed_sigmas", "passed_floor_m", "flight_path_max_rad",
    "escape_pursuit_rate_radps", "pursuit_rate_radps", "pursuit_window_s",
)
"""The avoidance parameter block, in order (``fallback``: a ``FALLBACK_*`` code; ``core_m`` the held floor, the
reserve's core ``S + a t_r^2 / 2 + extra`` plus a margin, 0: no held reserve; ``ghost_s`` how long a deleted
threat's ghost is kept, 0: none; ``passed_sigmas`` k of the *passed* reserve, inf: none; ``passed_floor_m`` the
protected sphere's radius S: a track passed closer than it is left by the vertical break; ``flight_path_max_rad``
the path angle of the vertical break and of the escape's climbs and descents; ``escape_pursuit_rate_radps`` the
turn rate toward the UAV the escape flies the tracks at, 0: straight on; ``pursuit_rate_radps`` the turn rate
toward the UAV, measured on the threat's track over ``pursuit_window_s``, from which it is flown as a pursuer,
0: never)."""
(P_CRUISE, P_LOOKAHEAD, P_DT, P_V_MIN, P_V_MAX, P_TAU, P_ROLL_MAX, P_ROLL_RATE, P_Q_MAX, P_HEADING_DB,
 P_PATH_DB, P_HOLD_SPEED, P_ROUTE_LOOKAHEAD, P_ACCEPTANCE, P_MIN_LEG, P_EXIT_MARGIN, P_HOLD, P_REJOIN,
 P_SIDE_HOLD, P_STALE_AFTER, P_CONTINGENCY_HOLD, P_FALLBACK, P_CORE, P_GHOST, P_PASSED,
 P_PASSED_FLOOR, P_GAMMA_MAX, P_PURSUIT, P_PURSUIT_RATE, P_PURSUIT_WINDOW) = range(len(AVOID_PARAMS))

PURSUIT_SIGMAS = 1.0
"""A threat's measured turn counts toward a pursuit beyond this many sigmas of what its estimates' noise
could turn (:func:`_pursuit`). Measured on the default campaign (10,000 encounters, seed 1; README,
pursuers): 0, 1, 2, 3 sigmas gave 1,343, 1,378, 1,433, 1,494 NMACs equipped (1,542 without the law) and
7.9, 4.3, 4.5, 4.7 m of weighted extra path (4.9 m); 0 also takes a young track's wander for a turn on the
paper encounter (the golden recording diverged)."""

HELD = 1.0 - 1e-9
"""A held reserve's radius relative to the current distance (just inside it, whatever the rounding)."""

F_ROLL, F_LEG, F_CLEAR, F_SIDE, F_SAFE, F_GHOST, F_PURSUIT = 0, 1, 4, 5, 8, 11, 18
STATE_F = 23
I_MODE, I_WP, I_STAMP, I_SINCE, I_GHOST, I_GHOST_LIVE, I_PURSUIT = range(7)
STATE_I = 7
O_MODE, O_V, O_ROLL, O_Q, O_SPEED, O_DEV, O_WP, O_CHOSEN = 0, 1, 4, 5, 6, 7, 8, 11
OUT = 12


def _pack(names: tuple[str, ...], values: dict) -> np.ndarray:
    if set(values) != set(names):
        raise ValueError(f"parameters: missing {sorted(set(names) - set(values))}, "
                         f"unknown {sorted(set(values) - set(names))}")
    return np.array([float(values[name]) for name in names])


def assess_params(**values) -> np.ndarray:
    """The :data:`ASSESS_PARAMS` block from its named values (every one, no other)."""
    return _pack(ASSESS_PARAMS, values)


def avoid_params(**values) -> np.ndarray:
    """The :data:`AVOID_PARAMS` block from its named values (every one, no other)."""
    return _pack(AVOID_PARAMS, values)


@njit(cache=True)
def initial_state():
    """``(state_f, state_i)`` before the first tick: nominal, first waypoint, nothing remembered (njit too)."""
    state_f = np.zeros(STATE_F)
    state_f[F_LEG:F_LEG + 3] = np.nan
    state_f[F_SAFE:F_SAFE + 3] = np.nan
    state_i = np.zeros(STATE_I, np.int64)
    state_i[I_STAMP] = -1
    state_i[I_SINCE] = -1
    state_i[I_GHOST] = -1
    state_i[I_PURSUIT] = -1
    return state_f, state_i


# --- assessment ---------------------------------------------------------------


@njit(cache=True)
def assess_row(p_own, v_own, p_i, v_i, sigma, prm, out):
    """One track's assessment into ``out`` (8,), columns ``ASSESS_COLUMNS``."""
    rx, ry, rz = p_i[0] - p_own[0], p_i[1] - p_own[1], p_i[2] - p_own[2]
    ux, uy, uz = v_own[0] - v_i[0], v_own[1] - v_i[1], v_own[2] - v_i[2]
    horizon = prm[AP_LOOKAHEAD]
    conflict, t_cpa, d_cpa, t_in, t_out = detect_row(rx, ry, rz, ux, uy, uz, prm[AP_SEPARATION], horizon,
                                                     prm[AP_HALF_HEIGHT])
    if prm[AP_WELL_CLEAR] != 0.0:  # judged against well clear; the closest approach stays the 3D one
        conflict, t_in, t_out = wcv_interval_row(rx, ry, rz, ux, uy, uz, prm[AP_DTHR], prm[AP_ZTHR], prm[AP_TTHR],
                                                 prm[AP_TCOA], horizon)
    reserve = reserve_radius_row(prm[AP_SEPARATION], prm[AP_ACCEL], prm[AP_RESPONSE], sigma, prm[AP_K_SIGMA],
                                 prm[AP_EXTRA])
    proximate = detect_row(rx, ry, rz, ux, uy, uz, reserve, horizon, INF)[0]
    distance = math.sqrt(rx * rx + ry * ry + rz * rz)
    if distance < reserve:
        level = THREAT_EMERGENCY
    elif conflict:
        level = THREAT_CONFLICT
    elif proximate:
        level = THREAT_PROXIMATE
    else:
        level = THREAT_CLEAR
    out[A_CONFLICT] = 1.0 if conflict else 0.0
    out[A_T_CPA], out[A_D_CPA], out[A_THREAT], out[A_RESERVE] = t_cpa, d_cpa, level, reserve
    out[A_T_IN], out[A_T_OUT], out[A_RANGE] = t_in, t_out, distance


@njit(cache=True)
def assess_tracks(p_own, v_own, p_tr, v_tr, sigma, n, prm, out):
    """Rows ``0..n-1`` of ``out`` (K, 8): the assessment of each track (see the module docstring)."""
    for k in range(n):
        assess_row(p_own, v_own, p_tr[k], v_tr[k], sigma[k], prm, out[k])


# --- avoidance ----------------------------------------------------------------


@njit(cache=True)
def _conflict_free(px, py, pz, cx, cy, cz, p_tr, v_tr, reserve, n, horizon):
    """The velocity (cx, cy, cz) enters no track's ``reserve`` within the look-ahead."""
    for k in range(n):
        if detect_row(p_tr[k, 0] - px, p_tr[k, 1] - py, p_tr[k, 2] - pz,
                      cx - v_tr[k, 0], cy - v_tr[k, 1], cz - v_tr[k, 2], reserve[k], horizon, INF)[0]:
            return False
    return True


@njit(cache=True)
def _escape(p_own, v_own, vdx, vdy, vdz, p_tr, v_tr, used, n, prm):
    """The flyable escape against the reserves as used (:mod:`.escape`) of the ``MAX_CONES`` nearest tracks
    (all of them up to that many; beyond, the nearest, ties to the lower row, kept in row order): its cost is
    bounded as the union's is (README, the flyable escape's cost: at most 4.6 ms at 8 tracks, 23 ms at 64
    unbounded)."""
    if n > MAX_CONES:
        distance = np.empty(n)
        for k in range(n):
            dx, dy, dz = p_tr[k, 0] - p_own[0], p_tr[k, 1] - p_own[1], p_tr[k, 2] - p_own[2]
            distance[k] = dx * dx + dy * dy + dz * dz
        rows = np.sort(np.argsort(distance, kind="mergesort")[:MAX_CONES])
        p_tr, v_tr, used, n = p_tr[rows], v_tr[rows], used[rows], MAX_CONES
    return escape_row(p_own[0], p_own[1], p_own[2], v_own[0], v_own[1], v_own[2], vdx, vdy, vdz, p_tr, v_tr, used,
                      n, prm[P_LOOKAHEAD], prm[P_V_MIN], prm[P_V_MAX], prm[P_TAU], prm[P_ROLL_MAX], prm[P_Q_MAX],
                      prm[P_GAMMA_MAX], prm[P_PURSUIT])


@njit(cache=True)
def _resolve(p_own, v_own, px, py, pz, vdx, vdy, vdz, p_tr, v_tr, reserve, n, hint_row, mode, prm, state_f, used,
             lean, sense, los_sigma, pursued):
    """Step 2 of the tick: ``(resolution mode, cx, cy, cz, chosen row)``; chosen -1 without a threat.

    ``used`` (n,) gets the reserves used (hysteresis included; a held one, the UAV inside it at least
    ``core_m`` from the track, or passed, ``v_d`` opening from it by ``passed_sigmas`` of its ``los_sigma``,
    shrunk to just inside the current distance; the nearest passed one closer than ``passed_floor_m`` is left
    by :func:`_vertical_break` when nothing else is resolved). A row of
    ``lean`` above 0 is a cooperative UAV: its side of passage is the
    implicit rule's (:mod:`.cooperative`), or its row of ``sense`` where the two differ
    (:func:`.cooperative.heeded_side`), not the remembered side. Selections
    follow Python's ``min`` (the first of equals wins), so the service's
    earlier per-row loop is reproduced bit for bit. An emergency flies :func:`_escape` against every row, and
    so does a tangent (or union) answer when ``pursued`` (the threat is a pursuer).
    """
    horizon, v_min, v_max, side_tol = prm[P_LOOKAHEAD], prm[P_V_MIN], prm[P_V_MAX], prm[P_SIDE_HOLD]
    inflate = mode == AVOID or mode == EMERGENCY
    grow = 1.0 + prm[P_EXIT_MARGIN]
    core, passed, passed_floor = prm[P_CORE], prm[P_PASSED], prm[P_PASSED_FLOOR]
    em_k, em_d = -1, 0.0
    ac_k, ac_t, ac_m, ac_x, ac_y, ac_z = -1, 0.0, MODE_NONE, 0.0, 0.0, 0.0
    he_k, he_d = -1, 0.0
    vb_k, vb_d = -1, 0.0
    for k in range(n):
        pix, piy, piz = p_tr[k, 0], p_tr[k, 1], p_tr[k, 2]
        vix, viy, viz = v_tr[k, 0], v_tr[k, 1], v_tr[k, 2]
        rx, ry, rz = pix - px, piy - py, piz - pz
        distance = math.sqrt(rx * rx + ry * ry + rz * rz)
        res = reserve[k]
        if inflate:  # max(res, min(res * grow, distance)), with Python's tie rules
            limit = res * grow
            if distance < limit:
                limit = distance
            if limit > res:
                res = limit
        held = distance < res and 0.0 < core <= distance  # inside by the track's uncertainty only
        if distance < res and not held and _passed(rx, ry, rz, distance, vdx - vix, vdy - viy, vdz - viz,
                                                   passed * los_sigma[k]):
            held = True
            if distance < passed_floor and (vb_k < 0 or distance < vb_d):
                vb_k, vb_d = k, distance
        if held:  # no closing velocity
            res = distance * HELD
            if he_k < 0 or distance < he_d:
                he_k, he_d = k, distance
        used[k] = res
        t_in = detect_row(rx, ry, rz, vdx - vix, vdy - viy, vdz - viz, res, horizon, INF)[3]
        hx, hy, hz = 0.0, 0.0, 0.0
        tol = side_tol
        if lean[k] > 0.0:
            hx, hy, hz = cooperative_side(rx, ry, rz, vdx - vix, vdy - viy, vdz - viz, res, lean[k])
            hx, hy, hz = heeded_side(hx, hy, hz, sense[k, 0], sense[k, 1], sense[k, 2])
            tol = ALWAYS_SPECIAL_RAD
        elif k == hint_row:
            hx, hy, hz = state_f[F_SIDE], state_f[F_SIDE + 1], state_f[F_SIDE + 2]
        m, x, y, z = resolve_row(px, py, pz, vdx, vdy, vdz, pix, piy, piz, vix, viy, viz, res, horizon,
                                 v_min, v_max, tol, hx, hy, hz)
        if m == MODE_EMERGENCY and (em_k < 0 or distance < em_d):
            em_k, em_d = k, distance
        if m != MODE_NONE and (ac_k < 0 or t_in < ac_t):
            ac_k, ac_t, ac_m, ac_x, ac_y, ac_z = k, t_in, m, x, y, z
    if em_k >= 0:
        x, y, z = _escape(p_own, v_own, vdx, vdy, vdz, p_tr, v_tr, used, n, prm)
        return MODE_EMERGENCY, x, y, z, em_k
    if ac_k < 0:  # the nearest held track, if any, keeps the avoidance engaged while the UAV is inside it
        if vb_k >= 0:
            ok, x, y, z = _vertical_break(px, py, pz, vdx, vdy, vdz, p_tr[vb_k], v_tr[vb_k], prm[P_GAMMA_MAX],
                                          passed * los_sigma[vb_k])
            if ok and (n == 1 or _conflict_free(px, py, pz, x, y, z, p_tr, v_tr, used, n, horizon)):
                return MODE_NONE, x, y, z, he_k
        return MODE_NONE, vdx, vdy, vdz, he_k
    # (no row is an emergency here, so the chosen one is a tangent)
    if n > 1 and not _conflict_free(px, py, pz, ac_x, ac_y, ac_z, p_tr, v_tr, used, n, horizon):
        v_d = np.empty(3)
        v_d[0], v_d[1], v_d[2] = vdx, vdy, vdz
        v = np.empty(3)
        ac_m = many_row(p_own, v_d, p_tr, v_tr, used, n, horizon, v_min, v_max, side_tol, MAX_CONES, v,
                        np.zeros(n, np.bool_))
        ac_x, ac_y, ac_z = v[0], v[1], v[2]
        if ac_m == MODE_EMERGENCY:
            ac_x, ac_y, ac_z = _escape(p_own, v_own, vdx, vdy, vdz, p_tr, v_tr, used, n, prm)
    if pursued and ac_m == MODE_TANGENT:
        ac_x, ac_y, ac_z = _escape(p_own, v_own, vdx, vdy, vdz, p_tr, v_tr, used, n, prm)
    return ac_m, ac_x, ac_y, ac_z, ac_k


@njit(cache=True)
def _turn_toward(u0x, u0y, u0z, ux, uy, uz, lx, ly, lz, dt):
    """The rate at which a velocity turned from ``u0`` to ``u`` in ``dt`` s, positive toward the direction
    ``l`` (track to UAV), negative away, rad/s (0 for a speed below 1e-6 m/s or ``dt`` 0)."""
    n0 = math.sqrt(u0x * u0x + u0y * u0y + u0z * u0z)
    n1 = math.sqrt(ux * ux + uy * uy + uz * uz)
    if n0 < 1e-6 or n1 < 1e-6 or not dt > 0.0:
        return 0.0
    ax, ay, az = u0x / n0, u0y / n0, u0z / n0
    bx, by, bz = ux / n1, uy / n1, uz / n1
    cx, cy, cz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
    angle = math.atan2(math.sqrt(cx * cx + cy * cy + cz * cz), ax * bx + ay * by + az * bz)
    along = lx * ax + ly * ay + lz * az  # the turn's sign: toward the part of l across u0
    toward = (bx - ax) * (lx - along * ax) + (by - ay) * (ly - along * ay) + (bz - az) * (lz - along * az)
    return angle / dt if toward >= 0.0 else -angle / dt


@njit(cache=True, inline="always")
def _forget_pursuit(state_f, state_i):
    """No pursuit window, no turn measured."""
    state_i[I_PURSUIT] = -1
    state_f[F_PURSUIT + 3] = 0.0


@njit(cache=True)
def _pursuit(p_own, p_at, v_tr, turn_sigma, hint_row, tracks_stamp_ns, prm, state_f, state_i):
    """Whether the threat (``hint_row``) is flown as a pursuer this tick; updates its window in the state.

    The window runs on the tracks' stamps: once ``pursuit_window_s`` has passed since it started, the
    threat's turn toward the UAV over it (:func:`_turn_toward`), less :data:`PURSUIT_SIGMAS` of the turn its
    two estimates' noise could make (``turn_sigma`` at both ends, independent), is kept and a new window
    starts. No threat, no window."""
    if hint_row < 0 or prm[P_PURSUIT_RATE] == 0.0:
        _forget_pursuit(state_f, state_i)
        return False
    vx, vy, vz = v_tr[hint_row, 0], v_tr[hint_row, 1], v_tr[hint_row, 2]
    sigma = turn_sigma[hint_row]
    start = state_i[I_PURSUIT]
    span = (tracks_stamp_ns - start) * 1e-9
    if start < 0 or span < 0.0:
        state_f[F_PURSUIT + 3] = 0.0
    elif span >= prm[P_PURSUIT_WINDOW]:
        noise = PURSUIT_SIGMAS * math.sqrt(state_f[F_PURSUIT + 4] ** 2 + sigma * sigma) / span
        state_f[F_PURSUIT + 3] = _turn_toward(state_f[F_PURSUIT], state_f[F_PURSUIT + 1], state_f[F_PURSUIT + 2],
                                              vx, vy, vz, p_own[0] - p_at[hint_row, 0],
                                              p_own[1] - p_at[hint_row, 1], p_own[2] - p_at[hint_row, 2],
                                              span) - noise
    else:
        return state_f[F_PURSUIT + 3] >= prm[P_PURSUIT_RATE]
    state_f[F_PURSUIT], state_f[F_PURSUIT + 1], state_f[F_PURSUIT + 2] = vx, vy, vz
    state_f[F_PURSUIT + 4] = sigma
    state_i[I_PURSUIT] = tracks_stamp_ns
    return state_f[F_PURSUIT + 3] >= prm[P_PURSUIT_RATE]


@njit(cache=True)
def _vertical_break(px, py, pz, vdx, vdy, vdz, p_i, v_i, gamma_max, margin):
    """``(ok, x, y, z)``: ``v_d``'s heading and speed at the path angle ``gamma_max`` away from the track's altitude
    (a climb from a track level with the UAV), ok when it still opens from the track by ``margin`` m/s.

    Why: a track passed inside the protected sphere is inside the NMAC cylinder's radius, where what decides
    an NMAC is the 100 ft of height; ``v_d`` opens in 3-D but keeps the altitude, and an escape is an emergency
    for a track that is leaving (the paper's, ``V_max`` straight away, reversed the route). Not ok without a
    horizontal ``v_d``.
    """
    vh = math.sqrt(vdx * vdx + vdy * vdy)
    if not vh > 0.0:
        return False, vdx, vdy, vdz
    speed = math.sqrt(vdx * vdx + vdy * vdy + vdz * vdz)
    up = -1.0 if p_i[2] > pz else 1.0
    c, s = math.cos(gamma_max), math.sin(gamma_max)
    x, y, z = vdx / vh * speed * c, vdy / vh * speed * c, up * speed * s
    rx, ry, rz = p_i[0] - px, p_i[1] - py, p_i[2] - pz
    distance = math.sqrt(rx * rx + ry * ry + rz * rz)
    return _passed(rx, ry, rz, distance, x - v_i[0], y - v_i[1], z - v_i[2], margin), x, y, z


@njit(cache=True)
def _passed(rx, ry, rz, distance, ux, uy, uz, margin):
    """``v_d`` opens from the track (relative velocity ``u = v_d - v_i``, offset ``r`` to the track) faster than
    ``margin`` m/s: ``-r̂ · u > margin`` (NaN margin: never). Under constant velocities an opening range
    opens for good, so the velocity that does not close on the held sphere keeps the UAV leaving."""
    return distance > 0.0 and -(rx * ux + ry * uy + rz * uz) / distance > margin


@njit(cache=True, inline="always")
def _velocity_variance_along(P, ux, uy, uz):
    """``uᵀ P_vv u``: the variance of a track's velocity along the unit vector ``u`` (``P`` (6, 6))."""
    u = (ux, uy, uz)
    var = 0.0
    for i in range(3):
        for j in range(3):
            var += u[i] * P[3 + i, 3 + j] * u[j]
    return var


@njit(cache=True)
def line_of_sight_sigma(p_own, x, P):
    """The std of a track's velocity along the line of sight from ``p_own`` (3,): ``sqrt(r̂ᵀ P_vv r̂)``, m/s.

    ``x`` (6,), ``P`` (6, 6) the track's state and covariance; inf at the own position or for a variance
    that is NaN or negative. What a passed
    reserve trusts: a pulse-Doppler radar's range rate makes it a fraction of a m/s at the first scan,
    positions alone tens of m/s for the first seconds.
    """
    rx, ry, rz = x[0] - p_own[0], x[1] - p_own[1], x[2] - p_own[2]
    r = math.sqrt(rx * rx + ry * ry + rz * rz)
    if not r > 0.0:
        return INF
    var = _velocity_variance_along(P, rx / r, ry / r, rz / r)
    return math.sqrt(var) if var >= 0.0 else INF  # (NaN or negative: a covariance not to trust)


@njit(cache=True)
def line_of_sight_sigmas(p_own, X, P, out):
    """:func:`line_of_sight_sigma` of every row of ``X`` (K, 6), ``P`` (K, 6, 6) into ``out`` (K,): the service's
    call, every tick, with zero rows too (so its first tick compiles it)."""
    for k in range(X.shape[0]):
        out[k] = line_of_sight_sigma(p_own, X[k], P[k])


@njit(cache=True)
def turn_sigma(x, P):
    """The std of a track's velocity direction: ``sqrt(tr P_vv - v̂ᵀ P_vv v̂) / |v|``, the velocity's error
    across itself over its speed, rad; inf for a speed below 1e-6 m/s or a variance that is NaN or negative.
    What a measured turn must exceed to be one (:func:`_pursuit`): a young radar track's direction wanders by
    several degrees a second at 4 km."""
    vx, vy, vz = x[3], x[4], x[5]
    speed = math.sqrt(vx * vx + vy * vy + vz * vz)
    if not speed >= 1e-6:
        return INF
    along = _velocity_variance_along(P, vx / speed, vy / speed, vz / speed)
    total = P[3, 3] + P[4, 4] + P[5, 5]
    var = total - along
    if not var >= -1e-9 * abs(total):  # (NaN or negative: a covariance not to trust)
        return INF
    return math.sqrt(max(var, 0.0)) / speed


@njit(cache=True)
def turn_sigmas(X, P, out):
    """:func:`turn_sigma` of every row of ``X`` (K, 6), ``P`` (K, 6, 6) into ``out`` (K,), as
    :func:`line_of_sight_sigmas`."""
    for k in range(X.shape[0]):
        out[k] = turn_sigma(X[k], P[k])


@njit(cache=True)
def _at(p_tr, v_tr, n, lag_s):
    """The first ``n`` track positions ``lag_s`` later on their velocities (constant velocity): the tracks
    at the own state's time when they are older (live data arriving late); a plain copy at zero lag."""
    p = np.empty((n, 3))
    for k in range(n):
        for j in range(3):
            p[k, j] = p_tr[k, j] if lag_s == 0.0 else p_tr[k, j] + lag_s * v_tr[k, j]
    return p


@njit(cache=True)
def avoid_tick(stamp_ns, own_stamp_ns, data_stamp_ns, tracks_stamp_ns, p_own, v_own, p_tr, v_tr, reserve, n,
               hint_row, waypoints, n_wp, prm, state_f, state_i, out, lean=None, sense=None, los_sigma=None,
               turn_sigma=None):
    """One avoidance tick; arguments, state and outputs as in the module docstring."""
    if lean is None:
        lean = np.zeros(n)
    if sense is None:
        sense = np.zeros((n, 3))
    if los_sigma is None:
        los_sigma = np.full(n, INF)
    if turn_sigma is None:
        turn_sigma = np.zeros(n)
    px, py, pz = p_own[0], p_own[1], p_own[2]
    vx, vy, vz = v_own[0], v_own[1], v_own[2]
    mode = state_i[I_MODE]
    last = state_i[I_STAMP]
    dt = prm[P_DT] if last < 0 else (stamp_ns - last) * 1e-9
    if dt < 0.0:
        dt = 0.0

    # 1. the route
    sx, sy, sz = state_f[F_LEG], state_f[F_LEG + 1], state_f[F_LEG + 2]
    if math.isnan(sx):
        sx, sy, sz = px, py, pz
    vdx, vdy, vdz, wp, sx, sy, sz, cross_track = route_row(
        px, py, pz, vx, vy, vz, waypoints, n_wp, state_i[I_WP], sx, sy, sz, prm[P_CRUISE],
        prm[P_ROUTE_LOOKAHEAD], prm[P_ACCEPTANCE], prm[P_MIN_LEG])

    stale_after = prm[P_STALE_AFTER]
    stale = (stamp_ns - data_stamp_ns) * 1e-9 > stale_after or (stamp_ns - own_stamp_ns) * 1e-9 > stale_after
    clear = 0.0
    chosen = -1
    if stale:
        # 3. the contingency: the mode machine waits, the command is the last fresh one, then the fallback
        since = state_i[I_SINCE] if state_i[I_SINCE] >= 0 else stamp_ns
        clear = state_f[F_CLEAR]
        new_mode = mode
        out_mode = CONTINGENCY
        cx, cy, cz = vdx, vdy, vdz
        if (stamp_ns - since) * 1e-9 < prm[P_CONTINGENCY_HOLD] and not math.isnan(state_f[F_SAFE]):
            cx, cy, cz = state_f[F_SAFE], state_f[F_SAFE + 1], state_f[F_SAFE + 2]
        elif prm[P_FALLBACK] == FALLBACK_LEVEL:
            cx, cy, cz = vx, vy, vz
    else:
        # 2. the resolution and the mode machine
        since = -1
        p_at = _at(p_tr, v_tr, n, (own_stamp_ns - tracks_stamp_ns) * 1e-9)
        avoiding = mode == AVOID or mode == EMERGENCY
        if state_i[I_GHOST] >= 0 and state_i[I_GHOST_LIVE] == 1 and hint_row < 0 and avoiding:
            state_i[I_GHOST_LIVE] = 0  # the threat's track was deleted while avoiding: from now on its ghost
        ghost, age = False, 0.0
        if state_i[I_GHOST] >= 0 and state_i[I_GHOST_LIVE] == 0:
            age = (own_stamp_ns - state_i[I_GHOST]) * 1e-9
            ghost = 0.0 <= age <= prm[P_GHOST]
            if not ghost:
                state_i[I_GHOST] = -1
        m = n
        p_r, v_r, res_r, lean_r, sense_r, sig_r = p_at, v_tr, reserve, lean, sense, los_sigma
        if ghost:  # the last estimate flown straight on, its reserve held, resolved like any track
            m = n + 1
            p_r, v_r, res_r = np.empty((m, 3)), np.empty((m, 3)), np.empty(m)
            lean_r, sense_r, sig_r = np.zeros(m), np.zeros((m, 3)), np.full(m, INF)
            for k in range(n):
                for j in range(3):
                    p_r[k, j], v_r[k, j], sense_r[k, j] = p_at[k, j], v_tr[k, j], sense[k, j]
                res_r[k], lean_r[k], sig_r[k] = reserve[k], lean[k], los_sigma[k]
            for j in range(3):
                v_r[n, j] = state_f[F_GHOST + 3 + j]
                p_r[n, j] = state_f[F_GHOST + j] + age * v_r[n, j]
            res_r[n] = state_f[F_GHOST + 6]
        pursued = _pursuit(p_own, p_at, v_tr, turn_sigma, hint_row, tracks_stamp_ns, prm, state_f, state_i)
        res_mode, cx, cy, cz, chosen = _resolve(p_own, v_own, px, py, pz, vdx, vdy, vdz, p_r, v_r, res_r, m,
                                                hint_row, mode, prm, state_f, np.empty(m), lean_r, sense_r, sig_r,
                                                pursued)
        record = chosen if chosen < n else -1
        if record < 0 and avoiding and chosen < 0:
            record = hint_row
        if record >= 0 and prm[P_GHOST] > 0.0:  # the threat's last estimate, at the own state's time
            for j in range(3):
                state_f[F_GHOST + j], state_f[F_GHOST + 3 + j] = p_at[record, j], v_tr[record, j]
            state_f[F_GHOST + 6] = reserve[record]
            state_i[I_GHOST], state_i[I_GHOST_LIVE] = own_stamp_ns, 1
        new_mode = mode
        if chosen >= n:  # the ghost names the threat (no track does: the caller sees none)
            new_mode = EMERGENCY if res_mode == MODE_EMERGENCY else AVOID
            chosen = -1
        elif chosen >= 0:
            if chosen != hint_row:  # a new threat: its own pursuit window
                _forget_pursuit(state_f, state_i)
            new_mode = EMERGENCY if res_mode == MODE_EMERGENCY else AVOID
            state_f[F_SIDE] = cx - v_tr[chosen, 0]
            state_f[F_SIDE + 1] = cy - v_tr[chosen, 1]
            state_f[F_SIDE + 2] = cz - v_tr[chosen, 2]
        else:
            if mode == AVOID or mode == EMERGENCY:
                clear = state_f[F_CLEAR] + dt
                new_mode = RETURN if clear >= prm[P_HOLD] else AVOID
            if (new_mode == RETURN or new_mode == NOMINAL) and cross_track < prm[P_REJOIN]:
                new_mode = NOMINAL
        out_mode = new_mode
        state_f[F_SAFE], state_f[F_SAFE + 1], state_f[F_SAFE + 2] = cx, cy, cz

    # 4. guidance
    roll, q, speed = guidance_row(vx, vy, vz, cx, cy, cz, state_f[F_ROLL], dt, prm[P_TAU], prm[P_ROLL_MAX],
                                  prm[P_ROLL_RATE], prm[P_Q_MAX], prm[P_HEADING_DB], prm[P_PATH_DB],
                                  prm[P_HOLD_SPEED])
    if prm[P_V_MIN] > speed:  # min(max(speed, v_min), v_max)
        speed = prm[P_V_MIN]
    if prm[P_V_MAX] < speed:
        speed = prm[P_V_MAX]
    norm = math.sqrt(cx * cx + cy * cy + cz * cz)
    lead_s = prm[P_ROUTE_LOOKAHEAD] / (1.0 if 1.0 > norm else norm)
    ex, ey, ez = cx - vdx, cy - vdy, cz - vdz

    out[O_MODE] = out_mode
    out[O_V], out[O_V + 1], out[O_V + 2] = cx, cy, cz
    out[O_ROLL], out[O_Q], out[O_SPEED] = roll, q, speed
    out[O_DEV] = math.sqrt(ex * ex + ey * ey + ez * ez)
    out[O_WP], out[O_WP + 1], out[O_WP + 2] = px + cx * lead_s, py + cy * lead_s, pz + cz * lead_s
    out[O_CHOSEN] = chosen

    state_f[F_ROLL] = roll
    state_f[F_LEG], state_f[F_LEG + 1], state_f[F_LEG + 2] = sx, sy, sz
    state_f[F_CLEAR] = clear
    state_i[I_MODE] = new_mode
    state_i[I_WP] = wp
    state_i[I_STAMP] = stamp_ns
    state_i[I_SINCE] = since
