"""Sensor models: polar geometry, a field-of-view radar and ADS-B In.

Conventions (ARCHITECTURE.md): ENU (x east, y north, z up), SI units.
Polar coordinates of a relative vector ``rel = p_target - p_observer``:
range ``|rel|``, azimuth ``atan2(x, y)`` clockwise from north wrapped to
(-pi, pi], elevation ``atan2(z, |rel_h|)`` above the local horizontal, in
[-pi/2, pi/2]. They are ENU-referenced (not body-relative), as in the
``Detection`` message.

Randomness: every random draw comes from the ``numpy.random.Generator``
passed in, and the number and order of the draws depend only on the array
shapes and the parameters, never on the geometry (a target outside the field
of view consumes the same draws as one inside), so a seeded generator
reproduces a scan exactly. No global random state, no clock.

The polar conversions are ``njit(cache=True)`` row loops over the row
helpers of :mod:`angles`; the sensor models are vectorised numpy around
them (the generator calls are numpy's).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from ._arrays import check_limits, limits, params, row_values, vectors
from .angles import heading_flight_path_row, velocity_from_row, wrap_pi

__all__ = [
    "AdsbReport",
    "RadarScan",
    "adsb_report",
    "polar_from_relative",
    "radar_scan",
    "relative_from_polar",
    "scan_due",
]

HALF_PI = 0.5 * math.pi


# --------------------------------------------------------------------------
# Polar geometry
# --------------------------------------------------------------------------
@njit(cache=True)
def _polar_loop(rel, out):
    for k in range(rel.shape[0]):
        x, y, z = rel[k, 0], rel[k, 1], rel[k, 2]
        out[0, k] = math.hypot(math.hypot(x, y), z)
        out[1, k], out[2, k] = heading_flight_path_row(x, y, z)


@njit(cache=True)
def _cartesian_loop(rng, az, el, out):
    for k in range(out.shape[0]):
        out[k, 0], out[k, 1], out[k, 2] = velocity_from_row(rng[k], az[k], el[k])


def polar_from_relative(rel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(range, azimuth, elevation)``, each ``(N,)``, of relative vectors ``rel`` ``(N, 3)``.

    Azimuth ``atan2(x_east, y_north)`` clockwise from north in (-pi, pi] (due
    south with ``x = -0.0`` is +pi), elevation ``atan2(z, |rel_h|)``. The zero
    vector gives (0, 0, 0); a vertical vector has azimuth 0 (or pi when
    ``y < 0`` rounds there), as atan2 decides.
    """
    r = vectors(rel, "rel")
    out = np.empty((3, r.shape[0]))
    _polar_loop(r, out)
    return out[0], out[1], out[2]


def relative_from_polar(range_m, azimuth_rad, elevation_rad) -> np.ndarray:
    """Relative ENU vectors ``(N, 3)``: ``range * (cos el sin az, cos el cos az, sin el)``.

    The inverse of :func:`polar_from_relative` (to rounding). Scalars
    broadcast against the arrays; N is the common length.
    """
    n = 1
    for x in (range_m, azimuth_rad, elevation_rad):
        if type(x) is not float and (m := np.size(x)) != 1:
            if n not in (1, m):
                sizes = {np.size(y) for y in (range_m, azimuth_rad, elevation_rad)} - {1}
                raise ValueError(f"range_m, azimuth_rad, elevation_rad have incompatible lengths {sizes}")
            n = m
    out = np.empty((n, 3))
    _cartesian_loop(row_values(range_m, n, "range_m"), row_values(azimuth_rad, n, "azimuth_rad"),
                    row_values(elevation_rad, n, "elevation_rad"), out)
    return out


# --------------------------------------------------------------------------
# Scan timing
# --------------------------------------------------------------------------
def scan_due(stamp_ns: int, dt_ns: int, period_ns: int) -> bool:
    """Whether the tick stamped ``stamp_ns`` scans: a multiple of ``period_ns`` lies in ``(stamp_ns - dt_ns, stamp_ns]``.

    Exact integer arithmetic (floor division), so a period that is not a
    multiple of the step never drifts: over any run the scans are exactly the
    ticks at or just after each multiple of the period. ``stamp_ns = 0``
    scans; a period not longer than the step scans every tick.
    """
    if dt_ns <= 0 or period_ns <= 0:
        raise ValueError(f"dt_ns ({dt_ns}) and period_ns ({period_ns}) must be positive")
    return stamp_ns // period_ns != (stamp_ns - dt_ns) // period_ns


# --------------------------------------------------------------------------
# Radar
# --------------------------------------------------------------------------
_NEXT_ABOVE_0 = math.nextafter(0.0, 1.0)
_MAX = float(np.finfo(np.float64).max)

_RADAR_LIMITS = limits(
    range_std_m=(0.0, _MAX, "range_std_m must be >= 0 and finite"),
    azimuth_std_rad=(0.0, _MAX, "azimuth_std_rad must be >= 0 and finite"),
    elevation_std_rad=(0.0, _MAX, "elevation_std_rad must be >= 0 and finite"),
    fov_azimuth_rad=(_NEXT_ABOVE_0, math.pi, "fov_azimuth_rad must be in (0, pi]"),
    fov_elevation_rad=(_NEXT_ABOVE_0, HALF_PI, "fov_elevation_rad must be in (0, pi/2]"),
    max_range_m=(_NEXT_ABOVE_0, _MAX, "max_range_m must be > 0 and finite"),
    p_detect=(0.0, 1.0, "p_detect must be in [0, 1]"),
    false_alarms_per_scan=(0.0, 1e6, "false_alarms_per_scan must be in [0, 1e6]"),
)


class RadarScan(NamedTuple):
    """One radar scan. Detections are the detected targets (in target order) then the false alarms.

    ``indices`` ``(D,)`` are the rows of the detected targets;
    ``range_m``/``azimuth_rad``/``elevation_rad`` ``(D + F,)`` the measured
    polar coordinates of every detection; ``false_alarm`` ``(D + F,)`` is
    False for the first D and True for the F false alarms.
    """

    indices: np.ndarray
    range_m: np.ndarray
    azimuth_rad: np.ndarray
    elevation_rad: np.ndarray
    false_alarm: np.ndarray


def radar_scan(own_pos, own_heading_rad: float, targets, rng: np.random.Generator, *,
               range_std_m: float, azimuth_std_rad: float, elevation_std_rad: float,
               fov_azimuth_rad: float, fov_elevation_rad: float, max_range_m: float,
               p_detect: float, false_alarms_per_scan: float) -> RadarScan:
    """One scan of a radar at ``own_pos`` ``(3,)`` looking along ``own_heading_rad`` over ``targets`` ``(N, 3)``.

    A target is in the field of view when its true range is at most
    ``max_range_m``, ``|wrap(az - heading)| <= fov_azimuth_rad`` and
    ``|el| <= fov_elevation_rad`` (bounds inclusive; the field of view is
    ENU-referenced: the own pitch and roll do not tilt it). It is detected
    when also ``u < p_detect`` (``u`` uniform in [0, 1)), and measured as
    range + N(0, range_std²), azimuth + N(0, az_std²) wrapped to (-pi, pi],
    elevation + N(0, el_std²). Reconstruction choices: a measured range below
    0 is reported as 0 and a measured elevation beyond ±pi/2 is clipped there
    (both only for targets within a few sigma of the observer or the zenith).

    False alarms: a Poisson(``false_alarms_per_scan``) count, each uniform in
    the volume of the field of view: azimuth uniform in heading ± fov,
    ``sin(el)`` uniform in ±sin(fov_el), ``range = max_range * U^(1/3)``.

    Draws, in this order, whatever the geometry: ``rng.random(N)`` (detection),
    ``rng.standard_normal((N, 3))`` (range/az/el noise of every target),
    ``rng.poisson(mean)``, ``rng.random((F, 3))`` (false alarms).
    """
    p_o = vectors(own_pos, "own_pos")
    if p_o.shape[0] != 1:
        raise ValueError(f"own_pos: expected one position (3,), got shape {np.shape(own_pos)}")
    heading = float(own_heading_rad)
    if not math.isfinite(heading):
        raise ValueError(f"own_heading_rad must be finite, got {heading!r}")
    tg = vectors(targets, "targets")
    prm = params(1, range_std_m=range_std_m, azimuth_std_rad=azimuth_std_rad,
                 elevation_std_rad=elevation_std_rad, fov_azimuth_rad=fov_azimuth_rad,
                 fov_elevation_rad=fov_elevation_rad, max_range_m=max_range_m,
                 p_detect=p_detect, false_alarms_per_scan=false_alarms_per_scan)
    check_limits(prm, _RADAR_LIMITS)
    s_r, s_a, s_e, fov_a, fov_e, r_max, p_d, lam = prm[0]
    n = tg.shape[0]

    u = rng.random(n)
    noise = rng.standard_normal((n, 3))
    n_fa = int(rng.poisson(lam))
    fa = rng.random((n_fa, 3))

    with np.errstate(over="ignore", invalid="ignore"):  # far-off rows overflow to inf: out of range
        rel = tg - p_o
    rng_t, az_t, el_t = polar_from_relative(rel)
    off = wrap_pi(az_t - heading)
    detected = (rng_t <= r_max) & (np.abs(off) <= fov_a) & (np.abs(el_t) <= fov_e) & (u < p_d)
    idx = np.flatnonzero(detected)
    z = noise[idx]
    m_r = np.maximum(rng_t[idx] + s_r * z[:, 0], 0.0)
    m_az = wrap_pi(az_t[idx] + s_a * z[:, 1])
    m_el = np.clip(el_t[idx] + s_e * z[:, 2], -HALF_PI, HALF_PI)

    f_az = wrap_pi(heading + fov_a * (2.0 * fa[:, 0] - 1.0))
    f_el = np.arcsin(np.clip(math.sin(fov_e) * (2.0 * fa[:, 1] - 1.0), -1.0, 1.0))
    f_r = r_max * np.cbrt(fa[:, 2])

    false_alarm = np.zeros(idx.size + n_fa, dtype=np.bool_)
    false_alarm[idx.size:] = True
    return RadarScan(
        indices=idx,
        range_m=np.concatenate((m_r, f_r)),
        azimuth_rad=np.concatenate((m_az, f_az)),
        elevation_rad=np.concatenate((m_el, f_el)),
        false_alarm=false_alarm,
    )


# --------------------------------------------------------------------------
# ADS-B In
# --------------------------------------------------------------------------
_ADSB_LIMITS = limits(
    position_std_m=(0.0, _MAX, "position_std_m must be >= 0 and finite"),
    velocity_std_mps=(0.0, _MAX, "velocity_std_mps must be >= 0 and finite"),
    max_range_m=(_NEXT_ABOVE_0, _MAX, "max_range_m must be > 0 and finite"),
)


class AdsbReport(NamedTuple):
    """ADS-B reports: ``indices`` ``(M,)`` of the targets within range, their noisy ``position``/``velocity`` ``(M, 3)``."""

    indices: np.ndarray
    position: np.ndarray
    velocity: np.ndarray


def adsb_report(targets_pos, targets_vel, own_pos, rng: np.random.Generator, *,
                position_std_m: float, velocity_std_mps: float, max_range_m: float) -> AdsbReport:
    """ADS-B In at ``own_pos`` ``(3,)``: every target within ``max_range_m`` (3D distance, inclusive).

    Reported position = truth + N(0, position_std²) and velocity = truth +
    N(0, velocity_std²), independently per ENU axis; absolute ENU, in target
    order. Draws, whatever the geometry: ``rng.standard_normal((N, 3))``
    (position noise) then ``rng.standard_normal((N, 3))`` (velocity noise).
    """
    tp, tv = vectors(targets_pos, "targets_pos"), vectors(targets_vel, "targets_vel")
    if tv.shape[0] != tp.shape[0]:
        raise ValueError(f"targets_vel: expected {tp.shape[0]} rows, got {tv.shape[0]}")
    p_o = vectors(own_pos, "own_pos")
    if p_o.shape[0] != 1:
        raise ValueError(f"own_pos: expected one position (3,), got shape {np.shape(own_pos)}")
    prm = params(1, position_std_m=position_std_m, velocity_std_mps=velocity_std_mps,
                 max_range_m=max_range_m)
    check_limits(prm, _ADSB_LIMITS)
    s_p, s_v, r_max = prm[0]
    n = tp.shape[0]
    z_p = rng.standard_normal((n, 3))
    z_v = rng.standard_normal((n, 3))
    with np.errstate(over="ignore", invalid="ignore"):  # far-off rows overflow to inf: out of range
        rel = tp - p_o
    dist, _, _ = polar_from_relative(rel)
    idx = np.flatnonzero(dist <= r_max)
    return AdsbReport(indices=idx, position=tp[idx] + s_p * z_p[idx], velocity=tv[idx] + s_v * z_v[idx])
