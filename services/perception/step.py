"""Perception service core: the own vehicle's sensor frame from every vehicle's truth.

Pure: ``step(state, truths, config) -> (state, Detections)``, one message
per tick (``scan=False`` and no detections on ticks without a scan, so
downstream lockstep never stalls).

Sensors (``[sensors]`` of the scenario): ``perfect`` (every other vehicle's
exact truth, with its id, every tick), ``radar`` (anonymous range/azimuth/
elevation within a field of view, missed detections and false alarms) and
``adsb`` (noisy absolute position and velocity with the id, within range).

Replay is exact: each scan draws from counter-based Philox streams at the
address (seed, crc32(vehicle id), tick) with ``tick = stamp_ns // dt_ns``
(:mod:`services.kernels.philox`); never a global or unseeded generator,
never the wall clock. The draws of a scan are fixed by the number of targets alone;
the compiled apply functions of :mod:`services.kernels.sensors` turn them
into the published detections, so a campaign that calls the same two gets
the same numbers.

Bad input never crashes the step and never produces a NaN: a truth with a
non-finite or malformed number, a stamp other than the tick's, an unknown
vehicle id or a second truth of the same vehicle is skipped and counted in
``PerceptionState.rejected``. The tick's stamp is the own vehicle's truth
stamp; without an own truth carrying a usable stamp it is the previous
output's stamp plus ``dt_ns`` (0 for the first). Without a valid own truth
there is no observer: the message has ``scan=False`` and no detections.

A scan keeps at most ``MAX_DETECTIONS`` detections, the nearest (by the
measured range, or the reported position's distance; ties to the earlier),
in their order: a cluttered scan (many false alarms, or more vehicles than
that in view) still makes a message every subscriber accepts.
"""

from __future__ import annotations

import math
from functools import cached_property

import msgspec
import numpy as np
from msgspec import UNSET

from uav_aca.schemas import (
    MAX_DETECTIONS, Adsb, Detection, Detections, Header, Perfect, Radar, Scenario, VehicleState,
)
from uav_aca.services.kernels._arrays import nearest
from uav_aca.services.kernels.philox import stream_key
from uav_aca.services.kernels.sensors import (
    adsb_apply, adsb_draws, adsb_params, radar_apply, radar_doppler_draws, radar_draws, radar_params,
    radar_range_rates, scan_due,
)

PERFECT, RADAR, ADSB = "perfect", "radar", "adsb"


class PerceptionConfig(msgspec.Struct, frozen=True, kw_only=True, dict=True):
    """One observer's sensor, in SI units (angles in radians, times in integer ns).

    ``vehicles`` are all vehicle ids in scenario order (targets are the
    others, in that order). ``period_ns`` is the scan period (0 for the
    perfect sensor, which senses every tick). The radar's fields of view are
    half-angles. Fields of the sensors not selected by ``sensor`` are unused;
    those of the selected one are checked at construction.
    """

    vehicle: str
    vehicles: list[str]
    seed: int
    dt_ns: int
    sensor: str = PERFECT
    period_ns: int = 0
    range_std_m: float = 15.0
    azimuth_std_rad: float = math.radians(0.3)
    elevation_std_rad: float = math.radians(0.3)
    fov_azimuth_rad: float = math.radians(110.0)
    fov_elevation_rad: float = math.radians(30.0)
    max_range_m: float = 8000.0
    p_detect: float = 0.95
    false_alarms_per_scan: float = 0.05
    range_rate_std_mps: float | None = None
    """The radar's Doppler range-rate sigma, m/s (None: no range rate measured)."""
    position_std_m: float = 10.0
    velocity_std_mps: float = 0.5

    def __post_init__(self) -> None:
        if self.sensor not in (PERFECT, RADAR, ADSB):
            raise ValueError(f"sensor must be one of {PERFECT!r}, {RADAR!r}, {ADSB!r}, got {self.sensor!r}")
        if self.vehicle not in self.vehicles:
            raise ValueError(f"vehicle {self.vehicle!r} is not one of {self.vehicles!r}")
        if self.dt_ns <= 0:
            raise ValueError(f"dt_ns must be positive, got {self.dt_ns}")
        if self.seed < 0:
            raise ValueError(f"seed must be >= 0, got {self.seed}")
        if self.sensor != PERFECT and self.period_ns <= 0:
            raise ValueError(f"period_ns must be positive for the {self.sensor} sensor, got {self.period_ns}")
        rr = self.range_rate_std_mps
        if rr is not None and not (math.isfinite(rr) and rr >= 0.0):
            raise ValueError(f"range_rate_std_mps must be >= 0 and finite, got {rr!r}")
        if self.sensor != PERFECT:
            self.sensor_params  # noqa: B018 -- builds and checks the kernels' parameter array once

    @cached_property
    def sensor_params(self) -> np.ndarray:
        """The selected sensor's parameters, packed as its apply kernel takes them."""
        if self.sensor == RADAR:
            return radar_params(
                range_std_m=self.range_std_m, azimuth_std_rad=self.azimuth_std_rad,
                elevation_std_rad=self.elevation_std_rad, fov_azimuth_rad=self.fov_azimuth_rad,
                fov_elevation_rad=self.fov_elevation_rad, max_range_m=self.max_range_m,
                p_detect=self.p_detect, false_alarms_per_scan=self.false_alarms_per_scan,
            )
        return adsb_params(position_std_m=self.position_std_m, velocity_std_mps=self.velocity_std_mps,
                           max_range_m=self.max_range_m)

    @cached_property
    def stream_key(self) -> tuple[int, int, int]:
        """The fixed part of this observer's Philox addresses: (seed words, crc32 of the vehicle id)."""
        return stream_key(self.seed, self.vehicle)

    @cached_property
    def known(self) -> frozenset[str]:
        """The vehicle ids as a set, built once."""
        return frozenset(self.vehicles)

    @cached_property
    def targets(self) -> list[str]:
        """The other vehicles' ids, in scenario order."""
        return [v for v in self.vehicles if v != self.vehicle]

    @classmethod
    def from_scenario(cls, scenario: Scenario, vehicle: str) -> "PerceptionConfig":
        common = dict(
            vehicle=vehicle,
            vehicles=[v.id for v in scenario.vehicles],
            seed=scenario.seed,
            dt_ns=round(scenario.dt_s * 1e9),
        )
        s = scenario.sensors
        if isinstance(s, Radar):
            return cls(
                **common, sensor=RADAR, period_ns=_period_ns(s.period_s),
                range_std_m=s.range_std_m,
                azimuth_std_rad=math.radians(s.azimuth_std_deg),
                elevation_std_rad=math.radians(s.elevation_std_deg),
                fov_azimuth_rad=math.radians(s.fov_azimuth_deg),
                fov_elevation_rad=math.radians(s.fov_elevation_deg),
                max_range_m=s.max_range_m, p_detect=s.p_detect,
                false_alarms_per_scan=s.false_alarms_per_scan, range_rate_std_mps=s.range_rate_std_mps,
            )
        if isinstance(s, Adsb):
            return cls(
                **common, sensor=ADSB, period_ns=_period_ns(s.period_s),
                position_std_m=s.position_std_m, velocity_std_mps=s.velocity_std_mps,
                max_range_m=s.max_range_m,
            )
        assert isinstance(s, Perfect)
        return cls(**common, sensor=PERFECT)


def _period_ns(period_s: float) -> int:
    """The period in integer ns (at least 1 ns: a shorter one scans every tick anyway)."""
    return max(round(period_s * 1e9), 1)


class PerceptionState(msgspec.Struct, frozen=True, kw_only=True):
    """Output sequence number, truths rejected so far, stamp of the last output (None before the first)."""

    seq: int = 0
    rejected: int = 0
    last_stamp_ns: int | None = None


def _stamp(truth: VehicleState) -> int | None:
    """The truth's stamp if it is a non-negative int (the generator's seed needs one), else None."""
    try:
        stamp = truth.header.stamp_ns
    except AttributeError:
        return None
    if type(stamp) is not int and (not isinstance(stamp, (int, np.integer)) or isinstance(stamp, bool)):
        return None
    return int(stamp) if stamp >= 0 else None


def _finite_number(x) -> bool:
    if type(x) is float:  # what the decoder gives: the common case first
        return math.isfinite(x)
    return isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, bool) and math.isfinite(x)


def _finite_vector(v) -> bool:
    return (isinstance(v, (list, tuple)) and len(v) == 3
            and _finite_number(v[0]) and _finite_number(v[1]) and _finite_number(v[2]))


def _valid(truth: VehicleState) -> bool:
    """Position, velocity (3 finite numbers each) and the scalar kinematics finite."""
    try:
        return (_finite_vector(truth.position) and _finite_vector(truth.velocity)
                and _finite_number(truth.speed_mps) and _finite_number(truth.heading_rad)
                and _finite_number(truth.flight_path_rad) and _finite_number(truth.roll_rad))
    except AttributeError:
        return False


def address(config: PerceptionConfig, stamp_ns: int) -> tuple[int, int, int, int]:
    """The Philox address of one step's draws: (seed, crc32(vehicle id), tick = ``stamp_ns // dt_ns``)."""
    key0, key1, vehicle = config.stream_key
    return key0, key1, stamp_ns // config.dt_ns, vehicle


def step(state: PerceptionState, truths: list[VehicleState], config: PerceptionConfig):
    """The own vehicle's ``Detections`` at the tick of ``truths`` (every vehicle's truth, own included)."""
    stamp = None
    for t in truths:
        if getattr(t, "vehicle", None) == config.vehicle and (stamp := _stamp(t)) is not None:
            break
    if stamp is None:
        stamp = 0 if state.last_stamp_ns is None else state.last_stamp_ns + config.dt_ns

    known = config.known
    accepted: dict[str, VehicleState] = {}
    rejected = 0
    for t in truths:
        vid = getattr(t, "vehicle", None)
        if vid in known and vid not in accepted and _stamp(t) == stamp and _valid(t):
            accepted[vid] = t
        else:
            rejected += 1

    own = accepted.get(config.vehicle)
    detections: list[Detection] = []
    scan = False
    observer = {}
    if own is not None:
        observer = {"observer_position": list(map(float, own.position)),
                    "observer_velocity": list(map(float, own.velocity))}
        targets = [accepted[v] for v in config.targets if v in accepted]
        if config.sensor == PERFECT:
            scan = True
            detections = [
                Detection(sensor=PERFECT, target_id=t.vehicle, position=list(map(float, t.position)),
                          velocity=list(map(float, t.velocity)))
                for t in targets
            ]
        elif scan_due(stamp, config.dt_ns, config.period_ns):
            scan = True
            at = address(config, stamp)
            if config.sensor == RADAR:
                detections = _radar(own, targets, at, config)
            else:
                detections = _adsb(own, targets, at, config)
        detections = _within_limit(detections, own)

    out = Detections(
        header=Header(stamp_ns=stamp, seq=state.seq, source="perception"),
        vehicle=config.vehicle, detections=detections, scan=scan, **observer,
    )
    return PerceptionState(seq=state.seq + 1, rejected=state.rejected + rejected, last_stamp_ns=stamp), out


def _within_limit(detections: list[Detection], own: VehicleState) -> list[Detection]:
    """At most ``MAX_DETECTIONS``: the nearest to the observer, in their order (see the module docstring)."""
    if len(detections) <= MAX_DETECTIONS:
        return detections
    distances = [d.range_m if d.position is UNSET else math.dist(d.position, own.position) for d in detections]
    return [detections[i] for i in nearest(distances, MAX_DETECTIONS).tolist()]


def _positions(targets: list[VehicleState]) -> np.ndarray:
    return np.array([t.position for t in targets], dtype=np.float64).reshape(-1, 3)


def _radar(own: VehicleState, targets: list[VehicleState], at: tuple[int, int, int, int],
           config: PerceptionConfig) -> list[Detection]:
    """Radar detections sorted by measured range (stable), so their order does not tell false alarms apart.

    ``angle_std_rad`` is the larger of the azimuth and elevation sigmas (the
    message has one angle sigma; the larger keeps a tracker conservative).
    """
    tg = _positions(targets)
    draws = radar_draws(at, tg.shape[0], config.sensor_params)
    size = tg.shape[0] + draws.false_alarms.shape[0]
    r, az, el, target = np.empty(size), np.empty(size), np.empty(size), np.empty(size, dtype=np.int64)
    count = radar_apply(np.asarray(own.position, dtype=np.float64), float(own.heading_rad), tg, *draws,
                        config.sensor_params, r, az, el, target)
    angle_std = max(config.azimuth_std_rad, config.elevation_std_rad)
    rates, rate_std = [UNSET] * count, UNSET  # (a radar without Doppler: the fields stay absent)
    if config.range_rate_std_mps is not None:
        vel = np.array([t.velocity for t in targets], dtype=np.float64).reshape(-1, 3)
        noise, false_rates = radar_doppler_draws(*at, tg.shape[0], draws.false_alarms.shape[0])
        rate = np.empty(size)
        radar_range_rates(np.asarray(own.position, dtype=np.float64), np.asarray(own.velocity, dtype=np.float64),
                          tg, vel, target, count, noise, false_rates, config.range_rate_std_mps, rate)
        rates, rate_std = rate[:count].tolist(), config.range_rate_std_mps
    return [
        Detection(sensor=RADAR, range_m=m_r, azimuth_rad=m_az, elevation_rad=m_el,
                  range_std_m=config.range_std_m, angle_std_rad=angle_std, range_rate_mps=m_rr,
                  range_rate_std_mps=rate_std)
        for m_r, m_az, m_el, m_rr in zip(r[:count].tolist(), az[:count].tolist(), el[:count].tolist(), rates)
    ]


def _adsb(own: VehicleState, targets: list[VehicleState], at: tuple[int, int, int, int],
          config: PerceptionConfig) -> list[Detection]:
    """ADS-B reports in target order (a report that overflowed to a non-finite value is dropped by the kernel)."""
    pos = _positions(targets)
    vel = np.array([t.velocity for t in targets], dtype=np.float64).reshape(-1, 3)
    n = pos.shape[0]
    target, position, velocity = np.empty(n, dtype=np.int64), np.empty((n, 3)), np.empty((n, 3))
    count = adsb_apply(np.asarray(own.position, dtype=np.float64), pos, vel, *adsb_draws(at, n),
                       config.sensor_params, target, position, velocity)
    return [
        Detection(sensor=ADSB, target_id=targets[i].vehicle, position=p, velocity=v,
                  position_std_m=config.position_std_m, velocity_std_mps=config.velocity_std_mps)
        for i, p, v in zip(target[:count].tolist(), position[:count].tolist(), velocity[:count].tolist())
    ]
