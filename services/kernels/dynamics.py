"""Point-mass UAV that answers the guidance commands, and the straight-line
motion of non-cooperative vehicles.

Model (../shared/MATH.md, end of "Guidance law"): coordinated turn
ψ̇ = g tan φ / (V cos γ), roll φ̇ = (φ_c − φ)/τ_φ, γ̇ = q, V̇ = (V_c − V)/τ_V.

Discretisation choices (one step of ``dt_s``):

* Roll and speed lags use the exact solution of the first-order lag for a
  command held over the step: x += (1 − exp(−dt/τ)) (x_c − x). τ = 0 means
  no lag (x = x_c). The roll command is first clamped to ±φ_max, the speed
  command to [V_min, V_max].
* γ += q dt, then clamped to ±γ_max.
* Heading: trapezoid of the turn rate at the old state (φ, V, γ) and at the
  new one (φ', V', γ'), ψ += dt (ψ̇ + ψ̇')/2, wrapped to (−π, π]. A steady
  turn is exact. The denominator V cos γ is guarded from below by
  ``min_turn_speed_mps`` (default 0.1 m/s) so that a near-zero horizontal
  speed gives a large but finite turn rate, never a division by zero.
* Position: trapezoid of the old and new velocity vectors,
  p += dt (v + v')/2, so straight constant-speed flight is exact.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ._arrays import check_limits, clip, limits, params, row_values, same_rows, stride, vectors
from .angles import velocity_from_row, wrap_pi_row
from .guidance import G
from .jit import njit

__all__ = ["PointMassState", "point_mass_step", "point_mass_row", "straight_step"]


class PointMassState(NamedTuple):
    position: np.ndarray         # (N, 3) m, ENU
    speed_mps: np.ndarray        # (N,)
    heading_rad: np.ndarray      # (N,) clockwise from north, (−π, π]
    flight_path_rad: np.ndarray  # (N,)
    roll_rad: np.ndarray         # (N,) positive = right wing down


@njit(cache=True)
def _lag_gain(dt, tau):
    """1 − exp(−dt/τ), exact first-order-lag gain; 1 for τ = 0."""
    if tau <= 0.0:
        return 1.0
    return -math.expm1(-dt / tau)


@njit(cache=True)
def _turn_rate(roll, speed, gamma, min_turn_speed):
    vh = speed * math.cos(gamma)
    if vh < min_turn_speed:
        vh = min_turn_speed
    return G * math.tan(roll) / vh


@njit(cache=True)
def point_mass_row(px, py, pz, speed, heading, gamma, roll, roll_cmd, q_cmd,
                   speed_cmd, dt, roll_tau, speed_tau, roll_max, gamma_max,
                   speed_min, speed_max, min_turn_speed):
    """One row of ``point_mass_step``. Returns (px, py, pz, speed, heading,
    gamma, roll) after ``dt``."""
    phi_c = clip(roll_cmd, -roll_max, roll_max)
    roll_n = roll + _lag_gain(dt, roll_tau) * (phi_c - roll)
    v_c = clip(speed_cmd, speed_min, speed_max)
    speed_n = speed + _lag_gain(dt, speed_tau) * (v_c - speed)
    gamma_n = clip(gamma + q_cmd * dt, -gamma_max, gamma_max)

    rate0 = _turn_rate(roll, speed, gamma, min_turn_speed)
    rate1 = _turn_rate(roll_n, speed_n, gamma_n, min_turn_speed)
    heading_n = wrap_pi_row(heading + 0.5 * dt * (rate0 + rate1))

    v0e, v0n, v0u = velocity_from_row(speed, heading, gamma)
    v1e, v1n, v1u = velocity_from_row(speed_n, heading_n, gamma_n)
    h = 0.5 * dt
    return (px + h * (v0e + v1e), py + h * (v0n + v1n), pz + h * (v0u + v1u),
            speed_n, heading_n, gamma_n, roll_n)


@njit(cache=True)
def _point_mass_loop(pos, speed, heading, gamma, roll, roll_cmd, q_cmd,
                     speed_cmd, prm, pos_o, out):
    """Rows of ``point_mass_row``; ``prm`` columns as ``_LIMITS``; new
    position to ``pos_o`` (N, 3), speed/heading/gamma/roll to ``out`` (4, N)."""
    ps = stride(prm)
    for k in range(pos.shape[0]):
        j = k * ps
        (pos_o[k, 0], pos_o[k, 1], pos_o[k, 2], out[0, k], out[1, k],
         out[2, k], out[3, k]) = point_mass_row(
            pos[k, 0], pos[k, 1], pos[k, 2], speed[k], heading[k], gamma[k],
            roll[k], roll_cmd[k], q_cmd[k], speed_cmd[k], prm[j, 0], prm[j, 1],
            prm[j, 2], prm[j, 3], prm[j, 4], prm[j, 5], prm[j, 6], prm[j, 7])


@njit(cache=True)
def _straight_loop(pos, vel, prm, out):
    ps = stride(prm)
    for k in range(pos.shape[0]):
        dt = prm[k * ps, 0]
        out[k, 0] = pos[k, 0] + vel[k, 0] * dt
        out[k, 1] = pos[k, 1] + vel[k, 1] * dt
        out[k, 2] = pos[k, 2] + vel[k, 2] * dt


# Columns of the parameter block, in order, with their admissible ranges.
_LIMITS = limits(
    dt_s=(0.0, math.inf, "dt_s must be >= 0"),
    roll_tau_s=(0.0, math.inf, "roll_tau_s must be >= 0"),
    speed_tau_s=(0.0, math.inf, "speed_tau_s must be >= 0"),
    roll_max_rad=(0.0, math.nextafter(0.5 * math.pi, 0.0), "roll_max_rad must be in [0, pi/2)"),
    flight_path_max_rad=(0.0, 0.5 * math.pi, "flight_path_max_rad must be in [0, pi/2]"),
    speed_min_mps=(0.0, math.inf, "speed_min_mps must be >= 0"),
    speed_max_mps=(0.0, math.inf, "speed_min_mps must be <= speed_max_mps"),
    min_turn_speed_mps=(math.nextafter(0.0, 1.0), math.inf, "min_turn_speed_mps must be > 0"),
)


def point_mass_step(position, speed, heading, gamma, roll, roll_cmd,
                    pitch_rate_cmd, speed_cmd, dt_s, roll_tau_s, speed_tau_s,
                    roll_max_rad, flight_path_max_rad, speed_min_mps,
                    speed_max_mps, *, min_turn_speed_mps=0.1) -> PointMassState:
    """Advance N point-mass UAVs by ``dt_s`` under roll / pitch-rate / speed
    commands (see the module docstring for the discretisation).

    State: ``position`` (N, 3) m; ``speed`` (N,) m/s; ``heading`` (N,) rad
    clockwise from north; ``gamma`` (N,) flight-path angle, rad; ``roll``
    (N,) rad. Commands: ``roll_cmd`` rad, ``pitch_rate_cmd`` rad/s,
    ``speed_cmd`` m/s, each (N,) (or scalars). Parameters (scalars or (N,),
    packed into one ``params`` block, checked once per call): ``dt_s`` ≥ 0;
    ``roll_tau_s``, ``speed_tau_s`` ≥ 0 (0 = no lag); ``roll_max_rad`` in
    [0, π/2); ``flight_path_max_rad`` in [0, π/2]; 0 ≤ ``speed_min_mps`` ≤
    ``speed_max_mps``; ``min_turn_speed_mps`` > 0 guards V cos γ in the turn
    rate.

    Returns ``PointMassState(position, speed_mps, heading_rad,
    flight_path_rad, roll_rad)`` of new arrays (inputs are not modified):
    ``position`` (N, 3), the four others contiguous rows of one (4, N) block.
    """
    pos = vectors(position, "position")
    n = pos.shape[0]
    prm = params(n, dt_s=dt_s, roll_tau_s=roll_tau_s, speed_tau_s=speed_tau_s,
                 roll_max_rad=roll_max_rad, flight_path_max_rad=flight_path_max_rad,
                 speed_min_mps=speed_min_mps, speed_max_mps=speed_max_mps,
                 min_turn_speed_mps=min_turn_speed_mps)
    check_limits(prm, _LIMITS)
    if prm.shape[0] == 1:
        bad = prm[0, 5] > prm[0, 6]
    else:
        bad = np.any(prm[:, 5] > prm[:, 6])
    if bad:
        raise ValueError("speed_min_mps must be <= speed_max_mps")

    pos_o = np.empty((n, 3))
    out = np.empty((4, n))  # speed, heading, gamma, roll: contiguous rows
    _point_mass_loop(pos, row_values(speed, n, "speed"), row_values(heading, n, "heading"),
                     row_values(gamma, n, "gamma"), row_values(roll, n, "roll"),
                     row_values(roll_cmd, n, "roll_cmd"),
                     row_values(pitch_rate_cmd, n, "pitch_rate_cmd"),
                     row_values(speed_cmd, n, "speed_cmd"), prm, pos_o, out)
    return PointMassState(pos_o, out[0], out[1], out[2], out[3])


def straight_step(position, velocity, dt_s) -> np.ndarray:
    """Non-cooperative vehicles flying straight: ``position + velocity·dt_s``
    (N, 3), a new array. ``dt_s`` may be a scalar or (N,)."""
    pos = vectors(position, "position")
    vel = vectors(velocity, "velocity")
    n = same_rows((pos, "position"), (vel, "velocity"))
    out = np.empty((n, 3))
    _straight_loop(pos, vel, params(n, dt_s=dt_s), out)
    return out
