"""Angles of a velocity vector and angle wrapping.

Conventions (ARCHITECTURE.md): ENU (x east, y north, z up); heading
ψ = atan2(v_e, v_n), clockwise from north, wrapped to (−π, π]; flight-path
angle γ = atan2(v_up, |v_h|) ∈ [−π/2, π/2].

Row helpers (``*_row``) are plain ``@njit`` functions for use inside other
njit code; the batch loops are ``@njit(cache=True)``; the public functions are
thin wrappers that validate shapes (with the helpers of ``_arrays``) and
allocate outputs.
"""

from __future__ import annotations

import math

import numpy as np

from ._arrays import row_values, vectors
from .jit import njit

__all__ = [
    "TWO_PI",
    "wrap_pi",
    "wrap_pi_row",
    "heading_flight_path",
    "heading_flight_path_row",
    "velocity_from",
    "velocity_from_row",
]

TWO_PI = 2.0 * math.pi


# --------------------------------------------------------------------------
# Row helpers (njit, for other njit code)
# --------------------------------------------------------------------------
@njit(cache=True)
def wrap_pi_row(a):
    """Wrap one angle to (−π, π]: +π stays +π, −π maps to +π."""
    r = a - TWO_PI * math.ceil((a - math.pi) / TWO_PI)
    # Rounding in the subtraction can land exactly on −π or just past +π.
    if r <= -math.pi:
        r += TWO_PI
    elif r > math.pi:
        r -= TWO_PI
    return r


@njit(cache=True)
def heading_flight_path_row(ve, vn, vu):
    """(ψ, γ) of one velocity. ψ = atan2(v_e, v_n) ∈ (−π, π] (a due-south
    velocity with v_e = −0.0 gives +π, not −π); γ = atan2(v_up, |v_h|).
    A zero vector gives (0, 0), never NaN."""
    psi = math.atan2(ve, vn)
    if psi <= -math.pi:
        psi += TWO_PI
    gamma = math.atan2(vu, math.hypot(ve, vn))
    return psi, gamma


@njit(cache=True)
def velocity_from_row(speed, heading, gamma):
    """ENU velocity (v_e, v_n, v_u) of speed V, heading ψ, path angle γ."""
    cg = math.cos(gamma)
    return (speed * cg * math.sin(heading),
            speed * cg * math.cos(heading),
            speed * math.sin(gamma))


# --------------------------------------------------------------------------
# Batch loops
# --------------------------------------------------------------------------
@njit(cache=True)
def _wrap_pi_batch(a, out):
    for i in range(a.shape[0]):
        out[i] = wrap_pi_row(a[i])


@njit(cache=True)
def _heading_flight_path_batch(v, out):
    for i in range(v.shape[0]):
        out[0, i], out[1, i] = heading_flight_path_row(v[i, 0], v[i, 1], v[i, 2])


@njit(cache=True)
def _velocity_from_batch(speed, heading, gamma, out):
    for i in range(out.shape[0]):
        out[i, 0], out[i, 1], out[i, 2] = velocity_from_row(
            speed[i], heading[i], gamma[i])


# --------------------------------------------------------------------------
# Public API
# --------------------------------------------------------------------------
def wrap_pi(a):
    """Wrap angles (any shape, radians) to (−π, π]. Returns an array of the
    same shape (a Python float for a scalar input)."""
    arr = np.asarray(a, dtype=np.float64)
    flat = np.ascontiguousarray(arr.reshape(-1))
    out = np.empty_like(flat)
    _wrap_pi_batch(flat, out)
    if arr.ndim == 0:
        return float(out[0])
    return out.reshape(arr.shape)


def heading_flight_path(v) -> tuple[np.ndarray, np.ndarray]:
    """Heading ψ = atan2(v_e, v_n) ∈ (−π, π] (clockwise from north) and
    flight-path angle γ = atan2(v_up, |v_h|) of velocities ``v`` (N, 3).
    Returns ``(psi, gamma)``, each (N,). A zero velocity gives (0, 0)."""
    vv = vectors(v, "v")
    out = np.empty((2, vv.shape[0]))  # rows: contiguous psi and gamma
    _heading_flight_path_batch(vv, out)
    return out[0], out[1]


def velocity_from(speed, heading, gamma) -> np.ndarray:
    """ENU velocities (N, 3) from speed V, heading ψ and path angle γ:
    v = V (cos γ sin ψ, cos γ cos ψ, sin γ). Scalars broadcast against the
    arrays; N is the common length (1 when all are scalars)."""
    n = 1
    for x in (speed, heading, gamma):
        if type(x) is not float and (m := np.size(x)) != 1:
            if n not in (1, m):
                sizes = {np.size(y) for y in (speed, heading, gamma)} - {1}
                raise ValueError(f"speed, heading, gamma have incompatible lengths {sizes}")
            n = m
    s = row_values(speed, n, "speed")
    h = row_values(heading, n, "heading")
    g = row_values(gamma, n, "gamma")
    out = np.empty((n, 3))
    _velocity_from_batch(s, h, g, out)
    return out
