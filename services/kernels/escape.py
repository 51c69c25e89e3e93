"""The flyable escape: inside a reserve, the reachable manoeuvre that keeps the largest predicted margin.

Why not the paper's escape. ``V_max (-e_r)`` (:func:`resolution.resolve_row`)
maximises the opening rate of a vehicle that could point its velocity
anywhere at once; a fixed-wing UAV turns at ``g tan(phi_max) / V`` (8.1 deg/s
at 30 deg of bank and 40 m/s) and needs ~22 s to reverse, flying an arc
meanwhile that may close on the intruder, or on another one, before it opens.

The law (:func:`escape_row`). Candidates: the route's velocity ``v_d``, and
the velocities at ``V_max`` with the heading turned by ``Delta`` in ``0,
+-30, ..., +-150, 180`` deg from the current one and the path angle held, at
``+gamma_max`` or at ``-gamma_max`` (37 in all). Each candidate is flown in
prediction as the guidance law flies it: heading rate ``clip(e_psi / tau,
+-g tan(phi_max) / V_h)``, path-angle rate ``clip(e_gamma / tau, +-q_max)``,
the speed lagging toward the command with ``tau``, in steps of
:data:`STEP_S` over the look-ahead; the tracks fly straight on. The margin
of track ``k`` at time ``t`` is ``|p_o(t) - p_k(t)| - S'_k``; a candidate's
score is its smallest margin over the tracks and the sampled times, ``t =
0`` included. A candidate *keeps out* when it never takes a negative margin
from a track whose margin is not negative now (it enters no reserve it is
outside of). The escape is, among the candidates that keep out (all of them
if none does), the one of the largest score; equal scores go to the larger
smallest margin :data:`TIE_S` ahead, then to the smallest ``|v - v_d|``
(then to the first in the order above).

What it means. Every candidate starts from the same state, so a score is at
most the current smallest margin, and equals it exactly when nothing
predicted will close further: then the tie goes to the candidate that has
opened the most 10 s on, at full speed. When the current motion closes,
the score is the predicted worst penetration and the law minimises it over
what the vehicle can fly, so a turn away that opens sooner beats a
reversal; and it does so without entering another intruder's reserve
whenever a flyable candidate can (otherwise the worst penetration over
every track decides). Exactness: the maximum over these 37 flown
candidates, sampled every
``STEP_S`` (a pass between samples is missed by at most half a step of
closure), with the roll's own response (about 1 s to 30 deg) left out and the
speed's lag taken as ``tau``. Finite inputs give finite outputs (no division
by a speed below ``1e-6`` m/s).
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
_MIN_SPEED = 1e-6


@njit(cache=True)
def _score(px, py, pz, speed, psi, gamma, speed_c, psi_c, gamma_c, p_tr, v_tr, reserve, n, tau, roll_max, q_max,
           horizon, outside):
    """``(score, margin at TIE_S, keeps out)`` of the candidate ``(speed_c, psi_c, gamma_c)`` flown from the own
    state (``outside`` (n,) is scratch: the tracks whose margin is not negative now)."""
    worst, keeps_out = math.inf, True
    for k in range(n):
        d = math.sqrt((p_tr[k, 0] - px) ** 2 + (p_tr[k, 1] - py) ** 2 + (p_tr[k, 2] - pz) ** 2) - reserve[k]
        outside[k] = d >= 0.0
        worst = min(worst, d)
    steps = int(math.ceil(horizon / STEP_S)) if horizon < math.inf else 0
    tie_step = int(round(TIE_S / STEP_S))
    at_tie = worst
    x, y, z, v, h, g = px, py, pz, speed, psi, gamma
    lag = 1.0 - math.exp(-STEP_S / tau)
    for s in range(1, steps + 1):
        t = s * STEP_S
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
            dx = p_tr[k, 0] + v_tr[k, 0] * t - x
            dy = p_tr[k, 1] + v_tr[k, 1] * t - y
            dz = p_tr[k, 2] + v_tr[k, 2] * t - z
            d = math.sqrt(dx * dx + dy * dy + dz * dz) - reserve[k]
            nearest = min(nearest, d)
            if d < 0.0 and outside[k]:
                keeps_out = False
        worst = min(worst, nearest)
        if s == tie_step:
            at_tie = nearest
    return worst, at_tie, keeps_out


@njit(cache=True)
def escape_row(px, py, pz, vx, vy, vz, vdx, vdy, vdz, p_tr, v_tr, reserve, n, horizon, v_min, v_max, tau,
               roll_max, q_max, gamma_max):
    """The escape velocity ``(x, y, z)`` from the own state against the first ``n`` tracks (module docstring).

    ``reserve`` (n,) the radii to keep (the ones the resolution used); ``horizon`` the look-ahead, s.
    """
    speed = math.sqrt(vx * vx + vy * vy + vz * vz)
    speed_c = v_max if v_max < math.inf else max(speed, math.sqrt(vdx * vdx + vdy * vdy + vdz * vdz))
    speed_c = max(speed_c, v_min)
    psi, gamma = heading_flight_path_row(vx, vy, vz)
    psi_d, gamma_d = heading_flight_path_row(vdx, vdy, vdz)
    outside = np.empty(n, np.bool_)
    best_x, best_y, best_z = vdx, vdy, vdz
    best, best_tie, best_out = _score(px, py, pz, speed, psi, gamma, math.sqrt(vdx * vdx + vdy * vdy + vdz * vdz),
                                      psi_d, gamma_d, p_tr, v_tr, reserve, n, tau, roll_max, q_max, horizon, outside)
    best_dev = 0.0
    levels = (gamma, gamma_max, -gamma_max)
    for i in range(_TURNS.shape[0]):
        psi_c = wrap_pi_row(psi + _TURNS[i])
        for gamma_c in levels:
            score, tie, keeps_out = _score(px, py, pz, speed, psi, gamma, speed_c, psi_c, gamma_c, p_tr, v_tr,
                                           reserve, n, tau, roll_max, q_max, horizon, outside)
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
