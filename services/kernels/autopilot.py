"""Inner loop of a 6-DOF aircraft: the guidance law's bank, pitch-rate and speed commands to its controls.

The guidance law (:mod:`guidance`) commands a bank φ_c, a pitch rate q_c
and a speed V_c for the point-mass model, where q_c is the rate of the
flight-path angle (γ̇ = q there). A real airframe has surfaces, so this
loop turns the three commands into aileron, elevator, rudder and throttle
(normalised, as JSBSim takes them), once per flight-model step:

* Bank: aileron = trim + K_φ e_φ + K_iφ ∫e_φ − K_p p, e_φ = φ_c − φ
  (φ_c within ±φ_max), the integral only within ``roll_integral_band`` of
  the command (it trims the steady turn; a roll-in would wind it up).
* Flight-path rate, commanded rate and held path: a reference path γ_r
  integrates q_c (kept within ±γ_max and ±Δγ of the flown γ), and the
  rate flown is γ̇_c = q_c + K_γ (γ_r − γ), so that q_c = 0 holds the
  path instead of letting it drift. The load factor that makes that rate
  in a banked turn, n_c = (V γ̇_c / g + cos γ) / cos φ, is tracked by the
  elevator,
  elevator = trim − K_n e_n − K_in ∫e_n + K_q (q − q_n), e_n = n_c − n_z,
  q_n = g (n_c − cos θ cos φ) / V the body pitch rate that n_c gives
  (pitch damping about it). Above ``alpha_max`` (13.2°) the load-factor error is
  at most −K_α (α − α_max): the elevator pushes and its integral unwinds,
  whatever the command (stall protection). q_c is first limited to ±q_max, toward
  ±γ_max at the flight-path limit (no push beyond it) and toward a
  descent when the airspeed is below V_min (a light aircraft cannot climb
  at the guidance law's 20°: it would stall first).
* Coordination: rudder = trim − K_β β − K_iβ ∫β + K_r (r − r_t), a
  sideslip PI with a yaw damper about the coordinated turn's yaw rate
  r_t = g sin φ cos θ / V.
* Speed: throttle = trim + K_V e_V + K_iV ∫e_V, e_V = V_c − V
  (V_c within [V_min, V_max]).

Each integrator stops integrating while its surface is saturated in the
direction of its error (no wind-up). Plain Python on floats: it runs per
flight-model step of one aircraft, where JSBSim's own step costs more
than the loop, and a numba compile would cost more than either.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from .guidance import G

__all__ = ["Gains", "Integrators", "Limits", "Measured", "Setpoint", "Surfaces", "inner_loop"]


class Measured(NamedTuple):
    """What the loop reads from the flight model: angles rad, rates rad/s, ``nz`` in g, ``airspeed`` m/s."""

    phi: float
    theta: float
    gamma: float
    alpha: float
    p: float
    q: float
    r: float
    beta: float
    nz: float
    airspeed: float


class Setpoint(NamedTuple):
    """The guidance law's commands: bank rad, flight-path rate rad/s, speed m/s."""

    roll: float
    gamma_rate: float
    speed: float


class Surfaces(NamedTuple):
    """Normalised controls: aileron, elevator, rudder in [−1, 1] (JSBSim's signs), throttle in [0, 1]."""

    aileron: float
    elevator: float
    rudder: float
    throttle: float


class Integrators(NamedTuple):
    """The integral of each loop's error (bank rad s, load factor g s, sideslip rad s, speed m) and the
    reference flight path γ_r (rad)."""

    roll: float = 0.0
    nz: float = 0.0
    beta: float = 0.0
    speed: float = 0.0
    gamma_ref: float = 0.0


class Limits(NamedTuple):
    """The vehicle's limits, SI (``schemas.VehicleLimits`` converted)."""

    roll_max: float
    gamma_rate_max: float
    gamma_max: float
    speed_min: float
    speed_max: float


class Gains(NamedTuple):
    """Loop gains (per rad, per g, per m/s of error; tuned on JSBSim's c172p at 30-60 m/s)."""

    k_phi: float = 5.0
    ki_phi: float = 0.3
    k_p: float = 0.5
    roll_integral_band: float = 0.05
    k_n: float = 0.25
    ki_n: float = 0.8
    k_q: float = 0.6
    k_beta: float = 2.0
    ki_beta: float = 0.5
    k_r: float = 0.4
    k_v: float = 0.08
    ki_v: float = 0.02
    alpha_max: float = 0.23
    k_alpha: float = 5.0
    k_gamma: float = 0.5
    gamma_ref_band: float = 0.035
    gamma_limit_tau_s: float = 1.0
    stall_gamma_rate: float = 0.01


def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def _pi(trim: float, p_term: float, i_term: float, integral: float, error: float, dt: float,
        lo: float, hi: float, sign: float) -> tuple[float, float]:
    """A PI output ``trim + sign (p + i)`` clipped to [lo, hi], and its integral, held while saturated."""
    raw = trim + sign * (p_term + i_term)
    out = _clip(raw, lo, hi)
    pushing_out = (raw > hi and sign * error > 0.0) or (raw < lo and sign * error < 0.0)
    return out, integral if pushing_out else integral + error * dt


def gamma_rate_limited(set_gamma_rate: float, m: Measured, lim: Limits, gains: Gains) -> float:
    """The flight-path rate to fly: q_c within ±q_max, toward ±γ_max at the limit, down below V_min."""
    rate = _clip(set_gamma_rate, -lim.gamma_rate_max, lim.gamma_rate_max)
    rate = _clip(rate, (-lim.gamma_max - m.gamma) / gains.gamma_limit_tau_s,
                 (lim.gamma_max - m.gamma) / gains.gamma_limit_tau_s)
    if m.airspeed < lim.speed_min:
        rate = min(rate, gains.stall_gamma_rate * (m.airspeed - lim.speed_min))
    return rate


def inner_loop(m: Measured, sp: Setpoint, integ: Integrators, trim: Surfaces, lim: Limits, dt: float,
               gains: Gains = Gains()) -> tuple[Surfaces, Integrators]:
    """One step of ``dt`` s: the controls for ``m`` under ``sp``, and the integrators after it."""
    v = max(m.airspeed, 1.0)
    e_phi = _clip(sp.roll, -lim.roll_max, lim.roll_max) - m.phi
    aileron, i_phi = _pi(trim.aileron, gains.k_phi * e_phi - gains.k_p * m.p, gains.ki_phi * integ.roll,
                         integ.roll, e_phi if abs(e_phi) < gains.roll_integral_band else 0.0, dt, -1.0, 1.0, 1.0)

    rate = gamma_rate_limited(sp.gamma_rate, m, lim, gains)
    gamma_ref = _clip(_clip(integ.gamma_ref + rate * dt, m.gamma - gains.gamma_ref_band, m.gamma + gains.gamma_ref_band),
                      -lim.gamma_max, lim.gamma_max)
    cos_phi = max(math.cos(m.phi), 0.1)
    n_c = (v * (rate + gains.k_gamma * (gamma_ref - m.gamma)) / G + math.cos(m.gamma)) / cos_phi
    e_n = n_c - m.nz
    if m.alpha > gains.alpha_max:
        e_n = min(e_n, -gains.k_alpha * (m.alpha - gains.alpha_max))
    q_n = G * (n_c - math.cos(m.theta) * math.cos(m.phi)) / v
    elevator, i_n = _pi(trim.elevator, gains.k_n * e_n - gains.k_q * (m.q - q_n), gains.ki_n * integ.nz,
                        integ.nz, e_n, dt, -1.0, 1.0, -1.0)

    r_t = G * math.sin(m.phi) * math.cos(m.theta) / v
    rudder, i_beta = _pi(trim.rudder, gains.k_beta * m.beta - gains.k_r * (m.r - r_t), gains.ki_beta * integ.beta,
                         integ.beta, m.beta, dt, -1.0, 1.0, -1.0)

    e_v = _clip(sp.speed, lim.speed_min, lim.speed_max) - m.airspeed
    throttle, i_v = _pi(trim.throttle, gains.k_v * e_v, gains.ki_v * integ.speed, integ.speed, e_v, dt,
                        0.0, 1.0, 1.0)
    return Surfaces(aileron, elevator, rudder, throttle), Integrators(i_phi, i_n, i_beta, i_v, gamma_ref)
