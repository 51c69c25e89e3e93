"""The paper's guidance law (Section 4.2, eqs. 26–27, Tables 1–2): from the
current velocity v and the commanded velocity v_cmd (the avoidance or route
solution) to a roll command, a pitch-rate command and a speed command.

Reconstruction (../shared/MATH.md, "Guidance law"):

* Heading error e = wrap(ψ_c − ψ) ∈ (−π, π]. A reversal (e = π exactly)
  therefore turns right.
* Dead-bands as dead-zones: inside the band the command is zero (Table 1:
  wings level; Table 2: hold); outside, the error *beyond* the band drives
  the law, e' = sign(e)(|e| − band). The command is then continuous at the
  band edge, so an error hovering there (route tracking, sensor noise) gives
  no bank or pitch-rate spikes; the price is a steady error up to the band.
* Roll (Table 1): |e| ≤ heading dead-band → wings level (target 0);
  otherwise the coordinated turn that achieves the turn rate e'/τ,
  φ_target = atan(V_h e' / (g τ)) (computed as ``atan2(V_h e, g τ)``, which is
  the same for τ > 0 and cannot divide by zero), saturated at ±φ_max.
  Positive error → right turn, φ > 0 (heading is clockwise from north, so a
  positive bank increases ψ).
* Roll-rate limit: the command moves from the previous command by at most
  ``roll_rate_max_radps · dt_s``. The paper says "φ_max per second", so
  ``roll_rate_max_radps`` defaults to ``roll_max_rad`` (numerically, per
  second); pass another value for a different roll-rate limit. The previous
  command is first clamped into ±φ_max, so the output always is within
  ±φ_max.
* Pitch rate (Table 2): q_c = (γ_c − γ)'/τ, zero when |γ_c − γ| ≤ path
  dead-band (hold), saturated at ±q_max (climb / descend).
* Speed: V_c = |v_cmd|.
* Degenerate inputs: when v or v_cmd has horizontal speed below
  ``heading_hold_speed_mps`` (default 1e-6 m/s, i.e. zero) the heading is
  held (e = 0, roll target wings level). When v_cmd is the zero vector its
  path angle is meaningless, so the path angle is held too (q_c = 0). Finite
  inputs never produce NaN (v = 0 gives ψ = γ = 0).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ._arrays import check_limits, clip, limits, params, row_values, same_rows, stride, vectors
from .angles import heading_flight_path_row, wrap_pi_row
from .jit import njit

__all__ = ["G", "GuidanceCommands", "guidance_commands", "guidance_row"]

G = 9.80665  # m/s², standard gravity


class GuidanceCommands(NamedTuple):
    roll_cmd_rad: np.ndarray          # (N,)
    pitch_rate_cmd_radps: np.ndarray  # (N,)
    speed_cmd_mps: np.ndarray         # (N,)


@njit(cache=True, inline="always")
def _dead_zone(e, band):
    """0 inside ``[-band, band]``, else the part of ``e`` beyond the band."""
    if e > band:
        return e - band
    if e < -band:
        return e + band
    return 0.0


@njit(cache=True)
def guidance_row(ve, vn, vu, ce, cn, cu, prev_roll, dt, tau, roll_max,
                 roll_rate_max, q_max, heading_db, path_db, hold_speed):
    """One row of the guidance law. Returns (roll_cmd, pitch_rate_cmd,
    speed_cmd). See the module docstring for the law and its choices."""
    psi, gamma = heading_flight_path_row(ve, vn, vu)
    psi_c, gamma_c = heading_flight_path_row(ce, cn, cu)
    vh = math.hypot(ve, vn)
    vh_c = math.hypot(ce, cn)
    speed_c = math.sqrt(ce * ce + cn * cn + cu * cu)

    # --- roll (Table 1) ---
    if vh < hold_speed or vh_c < hold_speed:
        e = 0.0
    else:
        e = wrap_pi_row(psi_c - psi)
    e = _dead_zone(e, heading_db)
    target = clip(math.atan2(vh * e, G * tau), -roll_max, roll_max)
    prev = clip(prev_roll, -roll_max, roll_max)
    step = roll_rate_max * dt
    # prev + (target - prev) can round one ulp past the limit: clip the sum too.
    roll_cmd = clip(prev + clip(target - prev, -step, step), -roll_max, roll_max)

    # --- pitch rate (Table 2) ---
    if speed_c == 0.0:
        q_cmd = 0.0
    else:
        q_cmd = clip(_dead_zone(gamma_c - gamma, path_db) / tau, -q_max, q_max)
    return roll_cmd, q_cmd, speed_c


@njit(cache=True)
def _guidance_loop(v, v_cmd, prev_roll, prm, out):
    """Rows of ``guidance_row``; ``prm`` columns as ``_LIMITS``, ``out`` (3, N)."""
    ps = stride(prm)
    for k in range(v.shape[0]):
        j = k * ps
        out[0, k], out[1, k], out[2, k] = guidance_row(
            v[k, 0], v[k, 1], v[k, 2], v_cmd[k, 0], v_cmd[k, 1], v_cmd[k, 2],
            prev_roll[k], prm[j, 0], prm[j, 1], prm[j, 2], prm[j, 3],
            prm[j, 4], prm[j, 5], prm[j, 6], prm[j, 7])


# Columns of the parameter block, in order, with their admissible ranges.
_LIMITS = limits(
    dt_s=(0.0, math.inf, "dt_s must be >= 0"),
    tau_s=(math.nextafter(0.0, 1.0), math.inf, "tau_s must be > 0"),
    roll_max_rad=(0.0, math.nextafter(0.5 * math.pi, 0.0), "roll_max_rad must be in [0, pi/2)"),
    roll_rate_max_radps=(0.0, math.inf, "roll_rate_max_radps must be >= 0"),
    pitch_rate_max_radps=(0.0, math.inf, "pitch_rate_max_radps must be >= 0"),
    heading_deadband_rad=(0.0, math.inf, "heading_deadband_rad must be >= 0"),
    path_deadband_rad=(0.0, math.inf, "path_deadband_rad must be >= 0"),
    heading_hold_speed_mps=(0.0, math.inf, "heading_hold_speed_mps must be >= 0"),
)


def guidance_commands(v, v_cmd, prev_roll_cmd_rad, dt_s, tau_s, roll_max_rad,
                      pitch_rate_max_radps, heading_deadband_rad,
                      path_deadband_rad, *, roll_rate_max_radps=None,
                      heading_hold_speed_mps=1e-6) -> GuidanceCommands:
    """Roll, pitch-rate and speed commands of the paper's guidance law.

    Parameters (N vehicles; per-row parameters may be Python floats, they are
    packed into one ``params`` block and checked once per call)
    ----------
    v, v_cmd : (N, 3) current and commanded ENU velocity, m/s.
    prev_roll_cmd_rad : (N,) roll command of the previous step (rate limit).
    dt_s : step, s (≥ 0).
    tau_s : manoeuvre delay constant τ, s (> 0; MATH.md suggests 1 s).
    roll_max_rad : φ_max, rad, in [0, π/2).
    pitch_rate_max_radps : q_max, rad/s (≥ 0).
    heading_deadband_rad, path_deadband_rad : dead-bands (≥ 0) of Tables 1–2.
    roll_rate_max_radps : roll-command rate limit, rad/s; ``None`` (default)
        means φ_max per second, the paper's choice.
    heading_hold_speed_mps : horizontal speed below which the heading of v or
        v_cmd is undefined and the heading is held (e = 0).

    Returns ``GuidanceCommands(roll_cmd_rad, pitch_rate_cmd_radps,
    speed_cmd_mps)``, each (N,) and contiguous: the rows of one new (3, N)
    block. Positive roll = right turn (ψ increasing).
    """
    vv = vectors(v, "v")
    vc = vectors(v_cmd, "v_cmd")
    n = same_rows((vv, "v"), (vc, "v_cmd"))
    prev = row_values(prev_roll_cmd_rad, n, "prev_roll_cmd_rad")
    prm = params(
        n, dt_s=dt_s, tau_s=tau_s, roll_max_rad=roll_max_rad,
        roll_rate_max_radps=roll_max_rad if roll_rate_max_radps is None else roll_rate_max_radps,
        pitch_rate_max_radps=pitch_rate_max_radps, heading_deadband_rad=heading_deadband_rad,
        path_deadband_rad=path_deadband_rad, heading_hold_speed_mps=heading_hold_speed_mps)
    check_limits(prm, _LIMITS)
    out = np.empty((3, n))  # one block; each command is a contiguous row
    _guidance_loop(vv, vc, prev, prm, out)
    return GuidanceCommands(out[0], out[1], out[2])
