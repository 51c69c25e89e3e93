"""Perception service core: the own vehicle's sensor frame from every vehicle's truth.

Pure: ``step(state, truths, config) -> (state, Detections)``, one message
per tick (``scan=False`` and no detections on ticks without a scan, so
downstream lockstep never stalls).

Sensors (``[sensors]`` of the scenario): ``perfect`` (every other vehicle's
exact truth, with its id, every tick), ``radar`` (anonymous range/azimuth/
elevation within a field of view, missed detections and false alarms) and
``adsb`` (noisy absolute position and velocity with the id, within range).

Replay is exact: each step draws from a fresh
``np.random.default_rng([seed, crc32(vehicle id), tick])`` with
``tick = stamp_ns // dt_ns``; never a global or unseeded generator, never the
wall clock. The draws of a scan are fixed by the number of targets alone
(see :mod:`services.kernels.sensors`).

Bad input never crashes the step and never produces a NaN: a truth with a
non-finite or malformed number, a stamp other than the tick's, an unknown
vehicle id or a second truth of the same vehicle is skipped and counted in
``PerceptionState.rejected``. The tick's stamp is the own vehicle's truth
stamp; without an own truth carrying a usable stamp it is the previous
output's stamp plus ``dt_ns`` (0 for the first). Without a valid own truth
there is no observer: the message has ``scan=False`` and no detections.
"""

from __future__ import annotations

import math
import zlib
from functools import cached_property

import msgspec
import numpy as np

from schemas import Adsb, Detection, Detections, Header, Perfect, Radar, Scenario, VehicleState
from services.kernels.sensors import adsb_report, radar_scan, scan_due

PERFECT, RADAR, ADSB = "perfect", "radar", "adsb"


class PerceptionConfig(msgspec.Struct, frozen=True, kw_only=True, dict=True):
    """One observer's sensor, in SI units (angles in radians, times in integer ns).

    ``vehicles`` are all vehicle ids in scenario order (targets are the
    others, in that order). ``period_ns`` is the scan period (0 for the
    perfect sensor, which senses every tick). The radar's fields of view are
    half-angles. Fields of the sensors not selected by ``sensor`` are unused.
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
                false_alarms_per_scan=s.false_alarms_per_scan,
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


def rng_for(config: PerceptionConfig, stamp_ns: int) -> np.random.Generator:
    """The generator of one step: ``default_rng([seed, crc32(vehicle id), stamp_ns // dt_ns])``."""
    return np.random.default_rng([config.seed, zlib.crc32(config.vehicle.encode()), stamp_ns // config.dt_ns])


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
            rng = rng_for(config, stamp)
            if config.sensor == RADAR:
                detections = _radar(own, targets, rng, config)
            else:
                detections = _adsb(own, targets, rng, config)

    out = Detections(
        header=Header(stamp_ns=stamp, seq=state.seq, source="perception"),
        vehicle=config.vehicle, detections=detections, scan=scan, **observer,
    )
    return PerceptionState(seq=state.seq + 1, rejected=state.rejected + rejected, last_stamp_ns=stamp), out


def _positions(targets: list[VehicleState]) -> np.ndarray:
    return np.array([t.position for t in targets], dtype=np.float64).reshape(-1, 3)


def _radar(own: VehicleState, targets: list[VehicleState], rng: np.random.Generator,
           config: PerceptionConfig) -> list[Detection]:
    """Radar detections sorted by measured range (stable), so their order does not tell false alarms apart.

    ``angle_std_rad`` is the larger of the azimuth and elevation sigmas (the
    message has one angle sigma; the larger keeps a tracker conservative).
    """
    scan = radar_scan(
        np.asarray(own.position, dtype=np.float64), float(own.heading_rad), _positions(targets), rng,
        range_std_m=config.range_std_m, azimuth_std_rad=config.azimuth_std_rad,
        elevation_std_rad=config.elevation_std_rad, fov_azimuth_rad=config.fov_azimuth_rad,
        fov_elevation_rad=config.fov_elevation_rad, max_range_m=config.max_range_m,
        p_detect=config.p_detect, false_alarms_per_scan=config.false_alarms_per_scan,
    )
    angle_std = max(config.azimuth_std_rad, config.elevation_std_rad)
    order = np.argsort(scan.range_m, kind="stable")
    return [
        Detection(sensor=RADAR, range_m=float(scan.range_m[k]), azimuth_rad=float(scan.azimuth_rad[k]),
                  elevation_rad=float(scan.elevation_rad[k]), range_std_m=config.range_std_m,
                  angle_std_rad=angle_std)
        for k in order
    ]


def _adsb(own: VehicleState, targets: list[VehicleState], rng: np.random.Generator,
          config: PerceptionConfig) -> list[Detection]:
    """ADS-B reports in target order; a report that overflowed to a non-finite value is dropped."""
    vel = np.array([t.velocity for t in targets], dtype=np.float64).reshape(-1, 3)
    rep = adsb_report(
        _positions(targets), vel, np.asarray(own.position, dtype=np.float64), rng,
        position_std_m=config.position_std_m, velocity_std_mps=config.velocity_std_mps,
        max_range_m=config.max_range_m,
    )
    finite = np.isfinite(rep.position).all(axis=1) & np.isfinite(rep.velocity).all(axis=1)
    return [
        Detection(sensor=ADSB, target_id=targets[i].vehicle, position=rep.position[j].tolist(),
                  velocity=rep.velocity[j].tolist(), position_std_m=config.position_std_m,
                  velocity_std_mps=config.velocity_std_mps)
        for j, i in enumerate(rep.indices) if finite[j]
    ]
