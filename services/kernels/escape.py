"""The flyable escape: inside a reserve, the reachable manoeuvre that keeps the largest predicted margin.

Why not the paper's escape. ``V_max (-e_r)`` (:func:`resolution.resolve_row`)
maximises the opening rate of a vehicle that could point its velocity
anywhere at once; a fixed-wing UAV turns at ``g tan(phi_max) / V`` (8.1 deg/s
at 30 deg of bank and 40 m/s) and needs ~22 s to reverse, flying an arc
meanwhile that may close on the intruder, or on another one, before it opens;
and against an intruder that steers toward it, straight away is where it is
followed.

The law (:func:`escape_row`). Candidates: the route's velocity ``v_d``, and
the velocities at ``V_max`` with the heading turned by ``Delta`` in ``0,
+-30, ..., +-150, 180`` deg from the current one and the path angle held, at
``+gamma_max`` or at ``-gamma_max`` (37 in all). Each candidate is flown in
prediction as the guidance law flies it: heading rate ``clip(e_psi / tau,
+-g tan(phi_max) / V_h)``, path-angle rate ``clip(e_gamma / tau, +-q_max)``,
the speed lagging toward the command with ``tau``, in steps of
:data:`STEP_S` over the look-ahead. Each track is flown against it as a
pursuer would fly (:func:`_pursue_step`): its velocity turned toward the
UAV's predicted position at a rate of at most ``pursuit_rate`` (rad/s), at
its speed (0: straight on). That is one member of what a manoeuvring
intruder can reach, the one that hurts: an escape scored against the
straight track is one the track can follow. The margin of track ``k`` at
time ``t`` is ``max(h, |dz| R / H) - S'_k`` (``h``, ``dz`` the horizontal
distance and the height difference of ``p_o(t) - p_k(t)``; ``R``, ``H`` the
NMAC cylinder's radius and half height, 500 ft and 100 ft; ``S'_k`` the
reserve): outside, positive, of the NMAC cylinder scaled to the reserve, so
100 ft of height counts as much as 500 ft across, as it does for an NMAC. A
candidate's score is its smallest margin over the tracks and the sampled
times, ``t = 0`` included. A candidate *keeps out* when it never takes a
negative margin from a track whose margin is not negative now (it enters no
reserve it is outside of, in that sense). The escape is, among the
candidates that keep out (all of them if none does), the one of the largest
score; equal scores go to the larger smallest margin :data:`TIE_S` ahead,
then to the smallest ``|v - v_d|`` (then to the first in the order above).

What it means. Every candidate starts from the same state, so a score is at
most the current smallest margin, and equals it exactly when nothing
predicted will close further: then the tie goes to the candidate that has
opened the most 10 s on. When the motion closes, the score is the predicted
worst penetration and the law minimises it over what the vehicle can fly,
so a turn or a climb away that opens sooner beats a reversal; and it does
so without entering another intruder's reserve whenever a flyable candidate
can. Exactness: the maximum over these 37 flown candidates, sampled every
``STEP_S`` (a pass between samples is missed by at most half a step of
closure), with the roll's own response (about 1 s to 30 deg) left out and
the speed's lag taken as ``tau``. Finite inputs give finite outputs (no
division by a speed below ``1e-6`` m/s).
"""

from __future__ import annotations

import math

import numpy as np

from .angles import heading_flight_path_row, wrap_pi_row
from .guidance import G
from .jit import njit

STEP_S = 0.25
"""Prediction step of the candidates, s."""
TIE_S = 10.0
"""Equal scores go to the larger margin this long ahead (the tracker's ``COAST_S``: a coasting track is
dropped after it, so that is the distance the UAV has put between them when it is forgotten), s."""
TURNS_DEG = (0.0, 30.0, -30.0, 60.0, -60.0, 90.0, -90.0, 120.0, -120.0, 150.0, -150.0, 180.0)
"""Heading changes of the candidates from the current heading, deg (right turns positive)."""
_TURNS = np.radians(np.array(TURNS_DEG))
NMAC_RADIUS_M, NMAC_HALF_HEIGHT_M = 152.4, 30.48
"""The NMAC cylinder (500 ft, +-100 ft) whose shape the margin takes, m (the campaign's default
``nmac_horizontal_m``, ``nmac_vertical_m``)."""
_MIN_SPEED = 1e-6


@njit(cache=True)
def _margin(dx, dy, dz, reserve):
    """The margin of an offset ``(dx, dy, dz)`` from the NMAC cylinder scaled to a reserve of radius ``reserve``,
    m."""
    return max(math.sqrt(dx * dx + dy * dy), abs(dz) * (NMAC_RADIUS_M / NMAC_HALF_HEIGHT_M)) - reserve


@njit(cache=True)
def _pursue_step(p, v, x, y, z, phi_max):
    """Track ``p``, ``v`` (3,) in place one step on: its velocity turned at its speed by at most ``phi_max`` toward
    the UAV at ``(x, y, z)`` (aligned within 1e-12, or exactly away: not turned), then flown ``STEP_S``."""
    lx, ly, lz = x - p[0], y - p[1], z - p[2]
    d = math.sqrt(lx * lx + ly * ly + lz * lz)
    s = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    if d > 0.0 and s > 0.0 and phi_max > 0.0:
        ax, ay, az = v[0] / s, v[1] / s, v[2] / s
        ux, uy, uz = lx / d, ly / d, lz / d
        c = ax * ux + ay * uy + az * uz
        nx, ny, nz = ux - c * ax, uy - c * ay, uz - c * az
        w = math.sqrt(nx * nx + ny * ny + nz * nz)
        if w > 1e-12:
            phi = min(math.atan2(w, c), phi_max)
            cp, sp = math.cos(phi), math.sin(phi)
            v[0], v[1], v[2] = s * (cp * ax + sp * nx / w), s * (cp * ay + sp * ny / w), s * (cp * az + sp * nz / w)
    for j in range(3):
        p[j] += v[j] * STEP_S


@njit(cache=True)
def _score(px, py, pz, speed, psi, gamma, speed_c, psi_c, gamma_c, p_tr, v_tr, reserve, n, tau, roll_max, q_max,
           horizon, pursuit_rate, outside, best, best_out):
    """``(score, margin at TIE_S, keeps out, beaten)`` of the candidate ``(speed_c, psi_c, gamma_c)`` flown from
    the own state (``outside`` (n,) is scratch: the tracks whose margin is not negative now).

    ``beaten``: the flight was cut short because the candidate can no longer beat the best so far (``best``,
    ``best_out``: its score and whether it keeps out; ``-inf``, False: none), the other values then partial.
    A score only falls and keeping out can only be lost, so the cut changes no choice."""
    worst, keeps_out = math.inf, True
    for k in range(n):
        d = _margin(p_tr[k, 0] - px, p_tr[k, 1] - py, p_tr[k, 2] - pz, reserve[k])
        outside[k] = d >= 0.0
        worst = min(worst, d)
    steps = int(math.ceil(horizon / STEP_S)) if horizon < math.inf else 0
    tie_step = int(round(TIE_S / STEP_S))
    at_tie = worst
    tp, tv = p_tr[:n].copy(), v_tr[:n].copy()
    x, y, z, v, h, g = px, py, pz, speed, psi, gamma
    lag = 1.0 - math.exp(-STEP_S / tau)
    for s in range(1, steps + 1):
        vh = max(v * math.cos(g), _MIN_SPEED)
        turn = G * math.tan(roll_max) / vh
        h_new = h + min(max(wrap_pi_row(psi_c - h) / tau, -turn), turn) * STEP_S
        g_new = g + min(max((gamma_c - g) / tau, -q_max), q_max) * STEP_S
        v_new = v + lag * (speed_c - v)
        hm, gm, vm = 0.5 * (h + h_new), 0.5 * (g + g_new), 0.5 * (v + v_new)
        x += vm * math.cos(gm) * math.sin(hm) * STEP_S
        y += vm * math.cos(gm) * math.cos(hm) * STEP_S
        z += vm * math.sin(gm) * STEP_S
        h, g, v = h_new, g_new, v_new
        nearest = math.inf
        for k in range(n):
            _pursue_step(tp[k], tv[k], x, y, z, pursuit_rate * STEP_S)
            dx = tp[k, 0] - x
            dy = tp[k, 1] - y
            dz = tp[k, 2] - z
            d = _margin(dx, dy, dz, reserve[k])
            nearest = min(nearest, d)
            if d < 0.0 and outside[k]:
                keeps_out = False
        worst = min(worst, nearest)
        if s == tie_step:
            at_tie = nearest
        if (best_out and not keeps_out) or (worst < best and (best_out or not keeps_out)):
            return worst, at_tie, keeps_out, True
    return worst, at_tie, keeps_out, False


@njit(cache=True)
def escape_row(px, py, pz, vx, vy, vz, vdx, vdy, vdz, p_tr, v_tr, reserve, n, horizon, v_min, v_max, tau,
               roll_max, q_max, gamma_max, pursuit_rate):
    """The escape velocity ``(x, y, z)`` from the own state against the first ``n`` tracks (module docstring).

    ``reserve`` (n,) the radii to keep (the ones the resolution used); ``horizon`` the look-ahead, s;
    ``pursuit_rate`` the turn rate the tracks are flown toward the UAV at, rad/s.
    """
    speed = math.sqrt(vx * vx + vy * vy + vz * vz)
    speed_c = v_max if v_max < math.inf else max(speed, math.sqrt(vdx * vdx + vdy * vdy + vdz * vdz))
    speed_c = max(speed_c, v_min)
    psi, gamma = heading_flight_path_row(vx, vy, vz)
    psi_d, gamma_d = heading_flight_path_row(vdx, vdy, vdz)
    outside = np.empty(n, np.bool_)
    best_x, best_y, best_z = vdx, vdy, vdz
    best, best_tie, best_out, _ = _score(px, py, pz, speed, psi, gamma,
                                         math.sqrt(vdx * vdx + vdy * vdy + vdz * vdz), psi_d, gamma_d, p_tr, v_tr,
                                         reserve, n, tau, roll_max, q_max, horizon, pursuit_rate, outside, -math.inf,
                                         False)
    best_dev = 0.0
    levels = (gamma, gamma_max, -gamma_max)
    for i in range(_TURNS.shape[0]):
        psi_c = wrap_pi_row(psi + _TURNS[i])
        for gamma_c in levels:
            score, tie, keeps_out, beaten = _score(px, py, pz, speed, psi, gamma, speed_c, psi_c, gamma_c, p_tr,
                                                   v_tr, reserve, n, tau, roll_max, q_max, horizon, pursuit_rate,
                                                   outside, best, best_out)
            if beaten:
                continue
            cx = speed_c * math.cos(gamma_c) * math.sin(psi_c)
            cy = speed_c * math.cos(gamma_c) * math.cos(psi_c)
            cz = speed_c * math.sin(gamma_c)
            dev = math.sqrt((cx - vdx) ** 2 + (cy - vdy) ** 2 + (cz - vdz) ** 2)
            if keeps_out != best_out:
                better = keeps_out
            elif score != best:
                better = score > best
            elif tie != best_tie:
                better = tie > best_tie
            else:
                better = dev < best_dev
            if better:
                best, best_tie, best_out, best_dev, best_x, best_y, best_z = score, tie, keeps_out, dev, cx, cy, cz
    return best_x, best_y, best_z
