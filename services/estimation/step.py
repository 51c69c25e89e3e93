"""Estimation service core: a multi-target EKF tracker as a pure step.

``step(state, detections, config) -> (state, Tracks)``; the state is a
frozen msgspec Struct (encodable, so it can be recorded) and the step
returns a new one, never modifying its input.

Per message:

1. Predict every track by ``dt`` = the stamp difference (integer ns; the
   first message has no predict; a message at the same stamp as the last
   one is not predicted and counts as another scan) with the
   constant-velocity model (:mod:`services.kernels.ekf`).
2. Only when ``detections.scan`` is true (absent/UNSET counts as true) are
   detections associated and tracks updated; a message that is not a scan
   only predicts, its detections are ignored and no track counts a miss.
3. Association. Identified detections (``target_id``: perfect, ADS-B)
   update the track whose id is the target id, in message order, ungated
   (a track is created at the first one). Then anonymous detections
   (radar) are associated by gated global-nearest-neighbour on the squared
   Mahalanobis distance ``νᵀ S⁻¹ ν`` over *all* tracks, identified ones
   included, so a radar return of an ADS-B aircraft updates its track
   instead of spawning a duplicate. The assignment is the optimal one
   (:func:`services.kernels.ekf.gnn_assign`, Hungarian algorithm:
   maximum ``Σ (gate − d²)``), not greedy nearest-first, which can leave
   a track without its only gated detection and swaps targets crossing
   at a shallow angle more often; it is solved first for the
   confirmed and coasting tracks, then for the tentative tracks with the
   detections left. Deterministic: rows in track (creation) order, columns
   in message order. Each anonymous detection goes to at most one track and
   each track takes at most one anonymous detection per scan.
4. Associated tracks are updated (Joseph form). Unassociated anonymous
   detections start tentative tracks ``"T1"``, ``"T2"``, ... (a counter in
   the state; an id already in use is skipped).
   Bookkeeping per scan: ``history`` holds the last ``confirm_n`` scans
   (bit 0 = this scan, 1 = updated). A tentative track is confirmed when
   ``confirm_m`` of them are hits; it is deleted after
   ``delete_tentative_misses`` consecutive misses or as soon as it can no
   longer reach ``confirm_m`` hits within its first ``confirm_n`` scans.
   A confirmed track that misses a scan becomes "coasting" (predicted
   only), returns to "confirmed" at its next hit, and is deleted after
   ``delete_coasting_misses`` consecutive misses. Any track whose position
   sigma ``sqrt(trace P_pos)`` exceeds ``max_position_std_m`` (the conflict
   service's sigma) or whose state is not finite is deleted.
5. The output ``Tracks`` holds every confirmed and coasting track, in
   creation order; **tentative tracks are not published**, so the conflict
   service never manoeuvres on an unconfirmed return. Stamp = the
   detections' stamp, source ``"estimation"``, covariance = P row-major.

Bad input never raises and never yields NaN: a detection with missing or
non-finite values (or a polar one without a finite ``observer_position``)
is skipped; a message older than the last one, or from another observer,
is skipped whole (the held tracks are republished, unchanged, at the last
accepted stamp). Each skip adds one to ``state.rejected``.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import msgspec
import numpy as np
from msgspec import UNSET

from schemas import ANGLE_SENSORS, Detection, Detections, Header, Scenario, Track, Tracks
from services.kernels.ekf import (
    STATE_DIM, finite_track, gnn_assign, init_from_cartesian, init_from_polar, measurement_distance2,
    measurement_update, predict_batch,
)

TENTATIVE, CONFIRMED, COASTING = "tentative", "confirmed", "coasting"
PUBLISHED = (CONFIRMED, COASTING)


class EstimationConfig(msgspec.Struct, frozen=True, kw_only=True):
    """Tracker tuning for one observer vehicle (SI units); every default is documented.

    * ``accel_psd_m2ps3`` = 1.0 — white-acceleration spectral density q of
      the CV model: the velocity variance grows by q per second (1 m/s per
      √s), the order of a gently manoeuvring aircraft.
    * ``gate_chi2_3dof`` = 11.345, ``gate_chi2_6dof`` = 16.812 — the 99 %
      chi-square quantiles gating anonymous detections with 3 (radar,
      position) or 6 (position + velocity) components.
    * ``confirm_m`` = 3 of ``confirm_n`` = 5 scans to confirm a track.
    * ``delete_tentative_misses`` = 3, ``delete_coasting_misses`` = 10 —
      consecutive missed scans that delete a tentative / coasting track.
    * ``max_position_std_m`` = 1000 — position sigma beyond which a track is
      dropped as diverged.
    * ``init_velocity_std_mps`` = 100 — velocity sigma of a track started
      from a measurement without velocity (radar, position-only).
    * Noise floors for sensors that report no or zero noise (a zero R makes
      S singular when P collapses): ``position_std_floor_m`` = 0.01,
      ``velocity_std_floor_mps`` = 0.001, ``range_std_floor_m`` = 0.01,
      ``angle_std_floor_rad`` = 1e-6. A reported std below its floor is
      raised to it; an absent one is the floor.
    """

    vehicle: str
    accel_psd_m2ps3: float = 1.0
    gate_chi2_3dof: float = 11.345
    gate_chi2_6dof: float = 16.812
    confirm_m: int = 3
    confirm_n: int = 5
    delete_tentative_misses: int = 3
    delete_coasting_misses: int = 10
    max_position_std_m: float = 1000.0
    init_velocity_std_mps: float = 100.0
    position_std_floor_m: float = 0.01
    velocity_std_floor_mps: float = 0.001
    range_std_floor_m: float = 0.01
    angle_std_floor_rad: float = 1e-6

    def __post_init__(self) -> None:
        positive = ("gate_chi2_3dof", "gate_chi2_6dof", "max_position_std_m", "init_velocity_std_mps",
                    "position_std_floor_m", "velocity_std_floor_mps", "range_std_floor_m",
                    "angle_std_floor_rad")
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"`{name}` must be finite and > 0, got {value!r}")
        if not (math.isfinite(self.accel_psd_m2ps3) and self.accel_psd_m2ps3 >= 0.0):
            raise ValueError(f"`accel_psd_m2ps3` must be finite and >= 0, got {self.accel_psd_m2ps3!r}")
        if not 1 <= self.confirm_m <= self.confirm_n <= 62:
            raise ValueError(
                f"need 1 <= confirm_m <= confirm_n <= 62, got {self.confirm_m} of {self.confirm_n}")
        for name in ("delete_tentative_misses", "delete_coasting_misses"):
            if getattr(self, name) < 1:
                raise ValueError(f"`{name}` must be >= 1, got {getattr(self, name)}")

    @classmethod
    def from_scenario(cls, scenario: Scenario, vehicle: str) -> "EstimationConfig":
        """The tracker of ``vehicle`` with the documented default tuning.

        Tracker tuning is not part of the scenario file; the scenario only
        names the observer, which must be one of its vehicles.
        """
        if vehicle not in {v.id for v in scenario.vehicles}:
            raise ValueError(f"vehicle {vehicle!r} is not in scenario {scenario.name!r}")
        return cls(vehicle=vehicle)


class TrackRecord(msgspec.Struct, frozen=True, kw_only=True):
    """One held track. ``x`` (6) and ``P`` (36, row-major) as float lists.

    ``history``: bit k is 1 if the track was updated k scans ago (bit 0 =
    the latest scan), over the last ``confirm_n`` scans. ``age``: scans since
    creation (1 at creation). ``hits``: updates in total. ``misses``:
    consecutive missed scans. ``identified``: the id is a target id.
    """

    track_id: str
    identified: bool
    status: str
    x: list[float]
    P: list[float]
    history: int = 1
    age: int = 1
    hits: int = 1
    misses: int = 0


class EstimationState(msgspec.Struct, frozen=True, kw_only=True):
    """Held tracks in creation order, the anonymous-id counter, the last
    accepted stamp, the output sequence number and the count of rejected
    detections and messages."""

    tracks: list[TrackRecord] = []
    next_id: int = 1
    last_stamp_ns: int | None = None
    seq: int = 0
    rejected: int = 0


class _Measurement(NamedTuple):
    """A validated detection: the measurement vector, its noise and its model.

    ``r`` is the diagonal of R (the sensors report independent
    components). ``observer`` is the radar's position for a ``polar``
    measurement (unused zeros for a cartesian one). A NamedTuple, not a
    dataclass: one is built per detection per scan, and a frozen dataclass
    costs several times more to construct.
    """

    index: int
    target_id: str | None
    polar: bool
    z: np.ndarray
    r: np.ndarray
    observer: np.ndarray

    def update(self, x: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """The updated ``(x, P)``, or None if the update is refused (S singular, result not finite)."""
        x_new, P_new = np.empty(STATE_DIM), np.empty((STATE_DIM, STATE_DIM))
        if not measurement_update(x, P, self.z, self.r, self.observer, self.polar, x_new, P_new):
            return None
        return x_new, P_new

    def distance2(self, x: np.ndarray, P: np.ndarray) -> float:
        """Squared Mahalanobis distance from the track (inf if undefined)."""
        return measurement_distance2(x, P, self.z, self.r, self.observer, self.polar)

    def init(self, config: EstimationConfig) -> tuple[np.ndarray, np.ndarray]:
        # Absurd finite inputs may overflow: the new track is checked for
        # finiteness before it is kept, so numpy's warnings are noise.
        with np.errstate(all="ignore"):
            R = np.diag(self.r)
            if self.polar:
                return init_from_polar(self.z, R, self.observer, config.init_velocity_std_mps)
            return init_from_cartesian(self.z, R, config.init_velocity_std_mps)


_NO_OBSERVER = np.zeros(3)


def _finite(*values: Any) -> bool:
    """Every value a finite int or float (not a bool); floats, the decoder's type, are checked first."""
    for v in values:
        if not ((type(v) is float or (isinstance(v, (int, float)) and not isinstance(v, bool)))
                and math.isfinite(v)):
            return False
    return True


def _vector(value: Any) -> list | tuple | None:
    """``value`` if it is a finite 3-vector, else None."""
    if value is UNSET or not isinstance(value, (list, tuple)) or len(value) != 3 or not _finite(*value):
        return None
    return value


def _std(value: Any, floor: float) -> float | None:
    """A reported std raised to ``floor`` (absent: the floor); None if invalid."""
    if value is UNSET:
        return floor
    if not _finite(value) or value < 0.0:
        return None
    return max(float(value), floor)


def _measurement(k: int, det: Detection, observer: np.ndarray | None,
                 config: EstimationConfig) -> _Measurement | None:
    """The detection as a measurement, or None if it is invalid."""
    target = det.target_id if isinstance(det.target_id, str) and det.target_id else None
    if det.target_id is not UNSET and target is None:
        return None
    if det.sensor in ANGLE_SENSORS:
        r, az, el = det.range_m, det.azimuth_rad, det.elevation_rad
        if observer is None or not _finite(r, az, el) or r <= 0.0 or abs(el) > math.pi / 2:
            return None
        sr = _std(det.range_std_m, config.range_std_floor_m)
        sa = _std(det.angle_std_rad, config.angle_std_floor_rad)
        if sr is None or sa is None:
            return None
        return _Measurement(k, target, True, np.array([r, az, el], dtype=np.float64),
                            np.array([sr * sr, sa * sa, sa * sa]), observer)
    p = _vector(det.position)
    sp = _std(det.position_std_m, config.position_std_floor_m)
    if p is None or sp is None:
        return None
    if det.velocity is UNSET:
        return _Measurement(k, target, False, np.array(p, dtype=np.float64), np.full(3, sp * sp), _NO_OBSERVER)
    v = _vector(det.velocity)
    sv = _std(det.velocity_std_mps, config.velocity_std_floor_mps)
    if v is None or sv is None:
        return None
    return _Measurement(k, target, False, np.array([*p, *v], dtype=np.float64),
                        np.array([sp * sp] * 3 + [sv * sv] * 3), _NO_OBSERVER)


def _is_scan(detections: Detections) -> bool:
    scan = getattr(detections, "scan", UNSET)
    return True if scan is UNSET else bool(scan)


def _observer(detections: Detections) -> np.ndarray | None:
    o = _vector(getattr(detections, "observer_position", UNSET))
    return None if o is None else np.array(o, dtype=np.float64)


def _publish(tracks: list[TrackRecord], stamp_ns: int, seq: int, config: EstimationConfig) -> Tracks:
    return Tracks(
        header=Header(stamp_ns=stamp_ns, seq=seq, source="estimation"),
        vehicle=config.vehicle,
        tracks=[
            Track(track_id=t.track_id, status=t.status, position=t.x[:3], velocity=t.x[3:],
                  covariance=list(t.P), hits=t.hits, misses=t.misses)
            for t in tracks if t.status in PUBLISHED
        ],
    )


def _keep(x: np.ndarray, P: np.ndarray, P_list: list[float], config: EstimationConfig) -> bool:
    """Finite and not diverged: sqrt(trace P_pos) within the limit (the trace from the row-major list)."""
    if not finite_track(x, P):
        return False
    return math.sqrt(max(P_list[0] + P_list[7] + P_list[14], 0.0)) <= config.max_position_std_m


def _predicted(state: EstimationState, stamp: int, config: EstimationConfig) -> tuple[np.ndarray, np.ndarray]:
    """The held tracks' ``X`` (n, 6) and ``P`` (n, 6, 6) predicted to ``stamp`` (as held without a dt)."""
    n = len(state.tracks)
    X = np.array([t.x for t in state.tracks], dtype=np.float64).reshape(n, STATE_DIM)
    P = np.array([t.P for t in state.tracks], dtype=np.float64).reshape(n, STATE_DIM, STATE_DIM)
    last = state.last_stamp_ns
    if not n or last is None or stamp <= last:
        return X, P
    # dt > 0 and the config's accel_psd >= 0 are checked: the kernel, not predict_many's checks.
    X_new, P_new = np.empty_like(X), np.empty_like(P)
    predict_batch(X, P, (stamp - last) * 1e-9, config.accel_psd_m2ps3, X_new, P_new)
    return X_new, P_new


def step(state: EstimationState, detections: Detections,
         config: EstimationConfig) -> tuple[EstimationState, Tracks]:
    """Predict, associate, update, manage and publish the tracks for one Detections message."""
    stamp = detections.header.stamp_ns
    last = state.last_stamp_ns
    if (not isinstance(stamp, int) or isinstance(stamp, bool) or (last is not None and stamp < last)
            or detections.vehicle != config.vehicle):
        held = last if last is not None else 0
        out = _publish(state.tracks, held, state.seq, config)
        return msgspec.structs.replace(state, seq=state.seq + 1, rejected=state.rejected + 1), out

    rejected = state.rejected
    n = len(state.tracks)
    X, P = _predicted(state, stamp, config)
    xs, Ps = list(X), list(P)
    ids = [t.track_id for t in state.tracks]
    identified = [t.identified for t in state.tracks]
    hit = [False] * n
    next_id = state.next_id

    scan = _is_scan(detections)
    if scan:
        observer = _observer(detections)
        measurements: list[_Measurement] = []
        for k, det in enumerate(detections.detections):
            m = _measurement(k, det, observer, config)
            if m is None:
                rejected += 1
            else:
                measurements.append(m)

        # Identified detections: by id, in message order, ungated.
        for m in (m for m in measurements if m.target_id is not None):
            if m.target_id in ids:
                j = ids.index(m.target_id)
                if not identified[j]:  # the id is held by an anonymous track
                    rejected += 1
                    continue
                result = m.update(xs[j], Ps[j])
                if result is None:
                    rejected += 1
                    continue
                xs[j], Ps[j] = result
                hit[j] = True
            else:
                x0, P0 = m.init(config)
                ids.append(m.target_id)
                identified.append(True)
                xs.append(x0)
                Ps.append(P0)
                hit.append(True)

        # Anonymous detections: gated global nearest neighbour, established
        # tracks first, then tentative ones with the detections left over (a
        # new track has a large P, hence small distances: it must not take
        # the detection of a confirmed track that coasted for a scan).
        anonymous = [m for m in measurements if m.target_id is None]
        gates = np.array([config.gate_chi2_3dof if m.z.shape[0] == 3 else config.gate_chi2_6dof
                          for m in anonymous])
        tentative = [j >= n or state.tracks[j].status == TENTATIVE for j in range(len(xs))]
        taken_detections: set[int] = set()
        for group in (False, True):
            rows = [j for j in range(len(xs)) if tentative[j] == group]
            cols = [i for i in range(len(anonymous)) if i not in taken_detections]
            if not rows or not cols:
                continue
            d2 = np.array([[anonymous[i].distance2(xs[j], Ps[j]) for i in cols] for j in rows])
            for r, c in gnn_assign(d2, gates[cols]):
                j, i = rows[r], cols[c]
                result = anonymous[i].update(xs[j], Ps[j])
                if result is None:
                    continue
                xs[j], Ps[j] = result
                hit[j] = True
                taken_detections.add(i)
        for i, m in enumerate(anonymous):
            if i in taken_detections:
                continue
            while f"T{next_id}" in ids:
                next_id += 1
            x0, P0 = m.init(config)
            ids.append(f"T{next_id}")
            next_id += 1
            identified.append(False)
            xs.append(x0)
            Ps.append(P0)
            hit.append(True)

    mask = (1 << config.confirm_n) - 1
    tracks: list[TrackRecord] = []
    for j in range(len(xs)):
        x, P_list = xs[j].tolist(), Ps[j].ravel().tolist()
        if not _keep(xs[j], Ps[j], P_list, config):
            continue
        if j >= n:  # created in this scan
            status = CONFIRMED if config.confirm_m <= 1 else TENTATIVE
            tracks.append(TrackRecord(track_id=ids[j], identified=identified[j], status=status, x=x, P=P_list))
            continue
        old = state.tracks[j]
        if not scan:
            tracks.append(TrackRecord(track_id=old.track_id, identified=old.identified, status=old.status,
                                      x=x, P=P_list, history=old.history, age=old.age, hits=old.hits,
                                      misses=old.misses))
            continue
        history = ((old.history << 1) | int(hit[j])) & mask
        age = old.age + 1
        hits = old.hits + int(hit[j])
        misses = 0 if hit[j] else old.misses + 1
        count = bin(history).count("1")
        status = old.status
        if status == TENTATIVE:
            if count >= config.confirm_m:
                status = CONFIRMED
            elif (misses >= config.delete_tentative_misses
                  or count + max(config.confirm_n - age, 0) < config.confirm_m):
                continue
        elif hit[j]:
            status = CONFIRMED
        elif misses >= config.delete_coasting_misses:
            continue
        else:
            status = COASTING
        tracks.append(TrackRecord(track_id=ids[j], identified=identified[j], status=status, x=x, P=P_list,
                                  history=history, age=age, hits=hits, misses=misses))

    new_state = EstimationState(tracks=tracks, next_id=next_id, last_stamp_ns=stamp,
                                seq=state.seq + 1, rejected=rejected)
    return new_state, _publish(tracks, stamp, state.seq, config)
