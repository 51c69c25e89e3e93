"""Sensor models: polar geometry, a field-of-view radar and ADS-B In.

Conventions (ARCHITECTURE.md): ENU (x east, y north, z up), SI units.
Polar coordinates of a relative vector ``rel = p_target - p_observer``:
range ``|rel|``, azimuth ``atan2(x, y)`` clockwise from north wrapped to
(-pi, pi], elevation ``atan2(z, |rel_h|)`` above the local horizontal, in
[-pi/2, pi/2]. They are ENU-referenced (not body-relative), as in the
``Detection`` message.

Each sensor is split in two so that the same maths runs in a service and
inside a compiled loop over many encounters:

* draws (``radar_draws``, ``adsb_draws``): every random number of one scan,
  from counter-based Philox streams at the scan's address (seed, vehicle,
  tick: :mod:`services.kernels.philox`). They depend only on the address,
  the number of targets and the parameters, never on the geometry (a
  target outside the field of view gets the same draws as one inside), so
  a scan is reproduced exactly by whoever computes it, a service or a
  compiled loop over encounters. No global random state, no clock.
* apply (``radar_apply``, ``adsb_apply``): ``@njit`` functions that turn the
  geometry and the draws into detections, written into preallocated arrays
  in the order the perception service publishes them; they return the count.

``radar_scan`` and ``adsb_report`` are the two composed for one call, with
their inputs checked. Parameters travel as one packed float64 array
(``radar_params``, ``adsb_params``), checked once when it is built.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ._arrays import check_limits, clip, limits, params, row_values, vectors
from .angles import heading_flight_path_row, velocity_from_row, wrap_pi_row
from .jit import njit
from .philox import normals, poisson, uniforms

__all__ = [
    "AdsbDraws",
    "AdsbReport",
    "RadarDraws",
    "RadarScan",
    "adsb_apply",
    "adsb_draws",
    "adsb_params",
    "adsb_report",
    "polar_from_relative",
    "polar_row",
    "radar_apply",
    "radar_doppler_draws",
    "radar_draws",
    "radar_range_rates",
    "radar_params",
    "radar_scan",
    "relative_from_polar",
    "scan_due",
]

HALF_PI = 0.5 * math.pi


# --------------------------------------------------------------------------
# Polar geometry
# --------------------------------------------------------------------------
@njit(cache=True)
def polar_row(x, y, z):
    """(range, azimuth, elevation) of one relative vector, as :func:`polar_from_relative`."""
    az, el = heading_flight_path_row(x, y, z)
    return math.hypot(math.hypot(x, y), z), az, el


@njit(cache=True)
def _polar_loop(rel, out):
    for k in range(rel.shape[0]):
        out[0, k], out[1, k], out[2, k] = polar_row(rel[k, 0], rel[k, 1], rel[k, 2])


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
    return scan_due_row(stamp_ns, dt_ns, period_ns)


@njit(cache=True)
def scan_due_row(stamp_ns, dt_ns, period_ns):
    """:func:`scan_due` for compiled callers, unchecked (both periods positive)."""
    return stamp_ns // period_ns != (stamp_ns - dt_ns) // period_ns


# --------------------------------------------------------------------------
# Radar
# --------------------------------------------------------------------------
_NEXT_ABOVE_0 = math.nextafter(0.0, 1.0)
_MAX = float(np.finfo(np.float64).max)

# Columns of the radar parameter array, in order, with their admissible ranges.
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


def radar_params(*, range_std_m: float, azimuth_std_rad: float, elevation_std_rad: float,
                 fov_azimuth_rad: float, fov_elevation_rad: float, max_range_m: float,
                 p_detect: float, false_alarms_per_scan: float) -> np.ndarray:
    """The radar's parameters as the ``(8,)`` float64 array the draws and the apply take, in argument order.

    Raises ``ValueError`` naming the first parameter out of its range
    (fields of view are half-angles: azimuth in (0, pi], elevation in
    (0, pi/2]; sigmas >= 0; 0 <= p_detect <= 1).
    """
    prm = params(1, range_std_m=range_std_m, azimuth_std_rad=azimuth_std_rad,
                 elevation_std_rad=elevation_std_rad, fov_azimuth_rad=fov_azimuth_rad,
                 fov_elevation_rad=fov_elevation_rad, max_range_m=max_range_m,
                 p_detect=p_detect, false_alarms_per_scan=false_alarms_per_scan)
    check_limits(prm, _RADAR_LIMITS)
    return prm[0]


class RadarDraws(NamedTuple):
    """The random numbers of one scan over N targets with F false alarms.

    ``detect_u`` ``(N,)`` uniform in [0, 1) (target k is detected if in view
    and ``detect_u[k] < p_detect``); ``noise`` ``(N, 3)`` standard normal
    errors of range, azimuth, elevation; ``false_alarms`` ``(F, 3)`` each false
    alarm's azimuth off the own heading (rad), elevation (rad) and range (m).
    """

    detect_u: np.ndarray
    noise: np.ndarray
    false_alarms: np.ndarray


RADAR_DETECT, RADAR_NOISE, RADAR_FALSE_COUNT, RADAR_FALSE, RADAR_DOPPLER, RADAR_FALSE_DOPPLER = range(6)
"""The radar's Philox streams: detection uniforms, measurement normals, false-alarm count, placement, range-rate
normals, false alarms' range-rate uniforms (the last two are new streams: a radar without Doppler draws exactly
what it drew before they existed)."""
FALSE_ALARM_RANGE_RATE_MPS = 250.0
"""A false alarm's range rate is uniform in +-this, m/s (beyond any closure of a 120 m/s intruder and the UAV)."""
ADSB_POSITION, ADSB_VELOCITY = range(2)
"""ADS-B's Philox streams: position and velocity normals."""


@njit(cache=True)
def _radar_draws(key0, key1, tick, vehicle, n_targets, prm):
    u = np.empty(n_targets)
    uniforms(key0, key1, tick, vehicle, RADAR_DETECT, u)
    noise = np.empty(3 * n_targets)
    normals(key0, key1, tick, vehicle, RADAR_NOISE, noise)
    f = poisson(key0, key1, tick, vehicle, RADAR_FALSE_COUNT, prm[7])
    fa = np.empty(3 * f)
    uniforms(key0, key1, tick, vehicle, RADAR_FALSE, fa)
    fa = fa.reshape(f, 3)
    sin_fov_e = math.sin(prm[4])
    for j in range(f):
        fa[j, 0] = prm[3] * (2.0 * fa[j, 0] - 1.0)
        fa[j, 1] = math.asin(clip(sin_fov_e * (2.0 * fa[j, 1] - 1.0), -1.0, 1.0))
        fa[j, 2] = prm[5] * fa[j, 2] ** (1.0 / 3.0)
    return u, noise.reshape(n_targets, 3), fa


def radar_draws(address: tuple[int, int, int, int], n_targets: int, prm: np.ndarray) -> RadarDraws:
    """The draws of one scan at ``address`` = (key0, key1, tick, vehicle) (:mod:`services.kernels.philox`).

    Detection uniforms, measurement normals, a Poisson(``false_alarms_per_scan``)
    count F and the 3F placement uniforms, each from its own stream, so the
    draws of a target never depend on the geometry nor on the false alarms.
    The false alarms are uniform in the volume of the field of view: azimuth
    offset uniform in +-fov_azimuth, ``sin(el)`` uniform in +-sin(fov_el),
    ``range = max_range * U^(1/3)``. ``prm`` is a :func:`radar_params` array.
    Compiled code calls the same kernel, ``_radar_draws``.
    """
    return RadarDraws(*_radar_draws(*address, n_targets, prm))


@njit(cache=True)
def _radar_measure(own_pos, heading, targets, detect_u, noise, false_alarms, prm,
                   out_range, out_az, out_el, out_target):
    """The detections in target order, then the false alarms; returns their count (see :func:`radar_apply`)."""
    s_r, s_a, s_e, fov_a, fov_e, r_max, p_d = prm[0], prm[1], prm[2], prm[3], prm[4], prm[5], prm[6]
    d = 0
    for k in range(targets.shape[0]):
        r, az, el = polar_row(targets[k, 0] - own_pos[0], targets[k, 1] - own_pos[1],
                              targets[k, 2] - own_pos[2])
        if r <= r_max and abs(wrap_pi_row(az - heading)) <= fov_a and abs(el) <= fov_e and detect_u[k] < p_d:
            m_r = r + s_r * noise[k, 0]
            out_range[d] = 0.0 if m_r < 0.0 else m_r
            out_az[d] = wrap_pi_row(az + s_a * noise[k, 1])
            out_el[d] = clip(el + s_e * noise[k, 2], -HALF_PI, HALF_PI)
            out_target[d] = k
            d += 1
    for j in range(false_alarms.shape[0]):
        out_range[d] = false_alarms[j, 2]
        out_az[d] = wrap_pi_row(heading + false_alarms[j, 0])
        out_el[d] = false_alarms[j, 1]
        out_target[d] = -1
        d += 1
    return d


@njit(cache=True)
def radar_apply(own_pos, heading, targets, detect_u, noise, false_alarms, prm,
                out_range, out_az, out_el, out_target):
    """One scan from its draws: the detections sorted by measured range (stable), their count returned.

    ``own_pos`` ``(3,)`` and ``heading`` (rad, finite) are the radar's;
    ``targets`` ``(N, 3)`` the true positions; ``detect_u``, ``noise``,
    ``false_alarms`` a :class:`RadarDraws` for N targets; ``prm`` a
    :func:`radar_params` array. Writes the first ``count`` entries of
    ``out_range`` (m), ``out_az``/``out_el`` (rad) and ``out_target`` (int:
    the target's row, -1 for a false alarm), each of length at least
    ``N + F``. Sorting by range (ties in target order, then false alarms)
    is what the perception service publishes: the order tells nothing of
    which detections are false.

    A target is in the field of view when its true range is at most
    ``max_range_m``, ``|wrap(az - heading)| <= fov_azimuth_rad`` and
    ``|el| <= fov_elevation_rad`` (bounds inclusive; the field of view is
    ENU-referenced: the own pitch and roll do not tilt it). It is detected
    when also ``u < p_detect``, and measured as range + range_std * n0,
    azimuth + az_std * n1 wrapped to (-pi, pi], elevation + el_std * n2.
    Reconstruction choices: a measured range below 0 is reported as 0 and a
    measured elevation beyond +-pi/2 is clipped there (both only for targets
    within a few sigma of the observer or the zenith). A non-finite target
    (or one whose offset overflows) is never in view.
    """
    d = _radar_measure(own_pos, heading, targets, detect_u, noise, false_alarms, prm,
                       out_range, out_az, out_el, out_target)
    if d > 1:
        order = np.argsort(out_range[:d], kind="mergesort")
        out_range[:d] = out_range[:d][order]
        out_az[:d] = out_az[:d][order]
        out_el[:d] = out_el[:d][order]
        out_target[:d] = out_target[:d][order]
    return d


@njit(cache=True)
def radar_doppler_draws(key0, key1, tick, vehicle, n_targets, n_false):
    """A scan's range-rate draws: ``(N,)`` standard normals (target k's error) and ``(F,)`` false-alarm range rates.

    From their own streams at the scan's address, so they change none of the scan's other draws; ``n_false``
    is the scan's false-alarm count (``len`` of :class:`RadarDraws` ``false_alarms``).
    """
    noise = np.empty(n_targets)
    normals(key0, key1, tick, vehicle, RADAR_DOPPLER, noise)
    fa = np.empty(n_false)
    uniforms(key0, key1, tick, vehicle, RADAR_FALSE_DOPPLER, fa)
    for j in range(n_false):
        fa[j] = FALSE_ALARM_RANGE_RATE_MPS * (2.0 * fa[j] - 1.0)
    return noise, fa


@njit(cache=True)
def radar_range_rates(own_pos, own_vel, targets, target_vel, out_target, count, noise, false_rates, std_mps,
                      out_rate):
    """The Doppler range rate of each of a scan's ``count`` detections (:func:`radar_apply`'s order) into ``out_rate``.

    A detection of target ``k`` (``out_target`` >= 0) measures ``r̂ · (v_k - v_o) + std_mps * noise[k]``,
    ``r̂`` the true line of sight (m/s, positive opening), 0 for a target at the observer; the j-th false alarm
    in that order takes ``false_rates[j]`` (the false alarms are drawn alike, so which takes which is immaterial).
    A pulse-Doppler radar measures the radial velocity directly, to a fraction of a m/s, where differencing
    ranges 15 m apart over a few scans gives tens of m/s.
    """
    j = 0
    for c in range(count):
        k = out_target[c]
        if k < 0:
            out_rate[c] = false_rates[j]
            j += 1
            continue
        rx, ry, rz = targets[k, 0] - own_pos[0], targets[k, 1] - own_pos[1], targets[k, 2] - own_pos[2]
        r = math.sqrt(rx * rx + ry * ry + rz * rz)
        rate = 0.0
        if r > 0.0:
            rate = (rx * (target_vel[k, 0] - own_vel[0]) + ry * (target_vel[k, 1] - own_vel[1])
                    + rz * (target_vel[k, 2] - own_vel[2])) / r
        out_rate[c] = rate + std_mps * noise[k]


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


def radar_scan(own_pos, own_heading_rad: float, targets, address: tuple[int, int, int, int], *,
               range_std_m: float, azimuth_std_rad: float, elevation_std_rad: float,
               fov_azimuth_rad: float, fov_elevation_rad: float, max_range_m: float,
               p_detect: float, false_alarms_per_scan: float) -> RadarScan:
    """One scan of a radar at ``own_pos`` ``(3,)`` looking along ``own_heading_rad`` over ``targets`` ``(N, 3)``.

    :func:`radar_draws` then the measurement of :func:`radar_apply`, checked
    and unsorted: the detected targets in target order, then the false
    alarms in draw order.
    """
    p_o = vectors(own_pos, "own_pos")
    if p_o.shape[0] != 1:
        raise ValueError(f"own_pos: expected one position (3,), got shape {np.shape(own_pos)}")
    heading = float(own_heading_rad)
    if not math.isfinite(heading):
        raise ValueError(f"own_heading_rad must be finite, got {heading!r}")
    tg = vectors(targets, "targets")
    prm = radar_params(range_std_m=range_std_m, azimuth_std_rad=azimuth_std_rad,
                       elevation_std_rad=elevation_std_rad, fov_azimuth_rad=fov_azimuth_rad,
                       fov_elevation_rad=fov_elevation_rad, max_range_m=max_range_m,
                       p_detect=p_detect, false_alarms_per_scan=false_alarms_per_scan)
    draws = radar_draws(address, tg.shape[0], prm)
    size = tg.shape[0] + draws.false_alarms.shape[0]
    r, az, el, target = np.empty(size), np.empty(size), np.empty(size), np.empty(size, dtype=np.int64)
    d = _radar_measure(p_o[0], heading, tg, *draws, prm, r, az, el, target)
    target = target[:d]
    return RadarScan(indices=target[target >= 0], range_m=r[:d], azimuth_rad=az[:d], elevation_rad=el[:d],
                     false_alarm=target < 0)


# --------------------------------------------------------------------------
# ADS-B In
# --------------------------------------------------------------------------
_ADSB_LIMITS = limits(
    position_std_m=(0.0, _MAX, "position_std_m must be >= 0 and finite"),
    velocity_std_mps=(0.0, _MAX, "velocity_std_mps must be >= 0 and finite"),
    max_range_m=(_NEXT_ABOVE_0, _MAX, "max_range_m must be > 0 and finite"),
)


def adsb_params(*, position_std_m: float, velocity_std_mps: float, max_range_m: float) -> np.ndarray:
    """ADS-B In's parameters as the ``(3,)`` float64 array :func:`adsb_apply` takes, in argument order, checked."""
    prm = params(1, position_std_m=position_std_m, velocity_std_mps=velocity_std_mps, max_range_m=max_range_m)
    check_limits(prm, _ADSB_LIMITS)
    return prm[0]


class AdsbDraws(NamedTuple):
    """Standard normal errors of one report over N targets: ``position_noise``, ``velocity_noise``, each ``(N, 3)``."""

    position_noise: np.ndarray
    velocity_noise: np.ndarray


@njit(cache=True)
def _adsb_draws(key0, key1, tick, vehicle, n_targets):
    position, velocity = np.empty(3 * n_targets), np.empty(3 * n_targets)
    normals(key0, key1, tick, vehicle, ADSB_POSITION, position)
    normals(key0, key1, tick, vehicle, ADSB_VELOCITY, velocity)
    return position.reshape(n_targets, 3), velocity.reshape(n_targets, 3)


def adsb_draws(address: tuple[int, int, int, int], n_targets: int) -> AdsbDraws:
    """The position then velocity normals of one report at ``address``, each its own Philox stream."""
    return AdsbDraws(*_adsb_draws(*address, n_targets))


@njit(cache=True)
def adsb_apply(own_pos, targets_pos, targets_vel, position_noise, velocity_noise, prm,
               out_target, out_position, out_velocity):
    """ADS-B In at ``own_pos`` ``(3,)`` from its draws; returns the number of reports written.

    Every target within ``max_range_m`` (3D distance, inclusive) is reported,
    in target order, as position = truth + position_std * noise and velocity
    = truth + velocity_std * noise per ENU axis; a report that overflowed to
    a non-finite value is dropped. Writes ``out_target`` (the target's row),
    ``out_position``/``out_velocity`` ``(>= N, 3)``. ``prm`` is an
    :func:`adsb_params` array.
    """
    s_p, s_v, r_max = prm[0], prm[1], prm[2]
    m = 0
    for k in range(targets_pos.shape[0]):
        dist, _, _ = polar_row(targets_pos[k, 0] - own_pos[0], targets_pos[k, 1] - own_pos[1],
                               targets_pos[k, 2] - own_pos[2])
        if not dist <= r_max:
            continue
        finite = True
        for j in range(3):
            out_position[m, j] = targets_pos[k, j] + s_p * position_noise[k, j]
            out_velocity[m, j] = targets_vel[k, j] + s_v * velocity_noise[k, j]
            finite = finite and math.isfinite(out_position[m, j]) and math.isfinite(out_velocity[m, j])
        if finite:
            out_target[m] = k
            m += 1
    return m


class AdsbReport(NamedTuple):
    """ADS-B reports: ``indices`` ``(M,)`` of the targets within range, their noisy ``position``/``velocity`` ``(M, 3)``."""

    indices: np.ndarray
    position: np.ndarray
    velocity: np.ndarray


def adsb_report(targets_pos, targets_vel, own_pos, address: tuple[int, int, int, int], *,
                position_std_m: float, velocity_std_mps: float, max_range_m: float) -> AdsbReport:
    """ADS-B In at ``own_pos`` ``(3,)``: :func:`adsb_draws` then :func:`adsb_apply`, checked."""
    tp, tv = vectors(targets_pos, "targets_pos"), vectors(targets_vel, "targets_vel")
    if tv.shape[0] != tp.shape[0]:
        raise ValueError(f"targets_vel: expected {tp.shape[0]} rows, got {tv.shape[0]}")
    p_o = vectors(own_pos, "own_pos")
    if p_o.shape[0] != 1:
        raise ValueError(f"own_pos: expected one position (3,), got shape {np.shape(own_pos)}")
    prm = adsb_params(position_std_m=position_std_m, velocity_std_mps=velocity_std_mps, max_range_m=max_range_m)
    n = tp.shape[0]
    target, position, velocity = np.empty(n, dtype=np.int64), np.empty((n, 3)), np.empty((n, 3))
    m = adsb_apply(p_o[0], tp, tv, *adsb_draws(address, n), prm, target, position, velocity)
    return AdsbReport(indices=target[:m], position=position[:m], velocity=velocity[:m])
