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
   At most ``MAX_TRACKS`` are published (the schema's limit): when more
   are held, the nearest to the message's ``observer_position`` (ties to
   the older track; without an observer, the oldest), still in creation
   order. The tracks held are not dropped, only not published: a track
   farther away than 64 others is the last a UAV must avoid, and it is
   published again as soon as it is among the nearest.
6. The table is bounded: before each message at most ``MAX_HELD_TRACKS``
   (3 x ``MAX_TRACKS`` = 192) held tracks are kept, the confirmed and
   coasting ones before the tentative, the nearest to the observer first
   (without an observer, the oldest), so a scan's table has at most 192 +
   ``MAX_DETECTIONS`` = 256 rows whatever arrives. The tracker's work per
   scan grows with the rows times the detections: unbounded, a stream of
   forged scans that confirms track after track (several scans at one
   stamp) held 2,000 tracks and took 10 s per message on the reference
   machine; at the bound a full scan against a full table costs 15 ms.
   Ordinary clutter (64 false alarms every scan) holds about 192 tentative
   tracks, each living three scans, so the bound only bites on an attack
   or a sensor gone wrong.

Steps 1-4 run in the compiled track-table kernels of
:mod:`services.kernels.tracker` (which the Monte Carlo engine calls
directly); this module validates the message, maps the string ids to the
kernels' integer keys (``"TN"`` is key N, other target ids negative keys)
and back, and builds the messages.

Bad input never raises and never yields NaN: a detection with missing or
non-finite values (or a polar one without a finite ``observer_position``)
is skipped; a radar's range rate (pulse-Doppler: a fourth polar component,
:func:`services.kernels.ekf.polar_measurement`, gated at ``gate_chi2_4dof``)
is used with the message's ``observer_velocity`` and left out without one; a message older than the last one, or from another observer,
is skipped whole (the held tracks are republished, unchanged, at the last
accepted stamp). Each skip adds one to ``state.rejected``.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import msgspec
import numpy as np
from msgspec import UNSET

from uav_aca.schemas import ANGLE_SENSORS, MAX_TRACKS, Detection, Detections, Header, Scenario, Track, Tracks
from uav_aca.services.kernels import tracker
from uav_aca.services.kernels._arrays import nearest
from uav_aca.services.kernels.ekf import STATE_DIM

TENTATIVE, CONFIRMED, COASTING = "tentative", "confirmed", "coasting"
PUBLISHED = (CONFIRMED, COASTING)
MAX_HELD_TRACKS = 3 * MAX_TRACKS
"""Most tracks held from one message to the next (step 6 of the module docstring)."""
COAST_S = 10.0
"""How long a confirmed track coasts without a detection before it is deleted, s."""
STATUS = {tracker.TENTATIVE: TENTATIVE, tracker.CONFIRMED: CONFIRMED, tracker.COASTING: COASTING}
"""Status names of the kernels' codes."""
_CODE = {name: code for code, name in STATUS.items()}


class EstimationConfig(msgspec.Struct, frozen=True, kw_only=True):
    """Tracker tuning for one observer vehicle (SI units); every default is documented.

    * ``accel_psd_m2ps3`` = 1.0 — white-acceleration spectral density q of
      the CV model: the velocity variance grows by q per second (1 m/s per
      √s), the order of a gently manoeuvring aircraft.
    * ``gate_chi2_3dof`` = 11.345, ``gate_chi2_4dof`` = 13.277,
      ``gate_chi2_6dof`` = 16.812 — the 99 % chi-square quantiles gating
      anonymous detections with 3 (radar, position), 4 (pulse-Doppler radar:
      with the range rate) or 6 (position + velocity) components.
    * ``confirm_m`` = 3 of ``confirm_n`` = 5 scans to confirm a track.
    * ``delete_tentative_misses`` = 3, ``delete_coasting_misses`` = 10 —
      consecutive missed scans that delete a tentative / coasting track.
      :meth:`from_scenario` sets the coasting count to ``COAST_S`` = 10 s of
      the scenario's scans: a forward radar loses an intruder it is passing
      (the target leaves the field of view), and a track kept coasting,
      its uncertainty growing into the reserve, keeps the avoidance from
      turning back into it; ten scans of a 10 Hz radar would forget it in
      one second.
    * ``max_position_std_m`` = 1000 — position sigma beyond which a track is
      dropped as diverged.
    * ``init_velocity_std_mps`` = 100 — velocity sigma of a track started
      from a measurement without velocity (radar, position-only).
    * Noise floors for sensors that report no or zero noise (a zero R makes
      S singular when P collapses): ``position_std_floor_m`` = 0.01,
      ``velocity_std_floor_mps`` = 0.001, ``range_std_floor_m`` = 0.01,
      ``angle_std_floor_rad`` = 1e-6, ``range_rate_std_floor_mps`` = 0.01. A reported std below its floor is
      raised to it; an absent one is the floor.
    """

    vehicle: str
    accel_psd_m2ps3: float = 1.0
    gate_chi2_3dof: float = 11.345
    gate_chi2_6dof: float = 16.812
    gate_chi2_4dof: float = 13.277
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
    range_rate_std_floor_mps: float = 0.01

    def __post_init__(self) -> None:
        positive = ("gate_chi2_3dof", "gate_chi2_4dof", "gate_chi2_6dof", "max_position_std_m",
                    "init_velocity_std_mps", "position_std_floor_m", "velocity_std_floor_mps", "range_std_floor_m",
                    "angle_std_floor_rad", "range_rate_std_floor_mps")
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
        sensors = scenario.sensors
        period_ns = max(round(getattr(sensors, "period_s", scenario.dt_s) * 1e9), round(scenario.dt_s * 1e9), 1)
        return cls(vehicle=vehicle, delete_coasting_misses=max(1, -(-round(COAST_S * 1e9) // period_ns)))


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


_Measurement = tuple[str | None, bool, list[float], list[float]]
"""A validated detection: ``(target_id, polar, z, r)``, ``r`` the diagonal of R
(the sensors report independent components), ``z`` 3, 4 (a range rate too) or 6 components."""


def _measurement(det: Detection, observer_ok: bool, config: EstimationConfig, moving: bool) -> _Measurement | None:
    """The detection as a measurement, or None if it is invalid.

    A radar's range rate is used when the observer's velocity is known (``moving``), else left out (the
    rest of the detection is still good); a range rate that is not finite, or a bad std, rejects it.
    """
    target = det.target_id if isinstance(det.target_id, str) and det.target_id else None
    if det.target_id is not UNSET and target is None:
        return None
    if det.sensor in ANGLE_SENSORS:
        r, az, el = det.range_m, det.azimuth_rad, det.elevation_rad
        if not observer_ok or not _finite(r, az, el) or r <= 0.0 or abs(el) > math.pi / 2:
            return None
        sr = _std(det.range_std_m, config.range_std_floor_m)
        sa = _std(det.angle_std_rad, config.angle_std_floor_rad)
        if sr is None or sa is None:
            return None
        rate = det.range_rate_mps
        if rate is UNSET or not moving:
            return target, True, [r, az, el], [sr * sr, sa * sa, sa * sa]
        sv = _std(det.range_rate_std_mps, config.range_rate_std_floor_mps)
        if not _finite(rate) or sv is None:
            return None
        return target, True, [r, az, el, rate], [sr * sr, sa * sa, sa * sa, sv * sv]
    p = _vector(det.position)
    sp = _std(det.position_std_m, config.position_std_floor_m)
    if p is None or sp is None:
        return None
    if det.velocity is UNSET:
        return target, False, list(p), [sp * sp] * 3
    v = _vector(det.velocity)
    sv = _std(det.velocity_std_mps, config.velocity_std_floor_mps)
    if v is None or sv is None:
        return None
    return target, False, [*p, *v], [sp * sp] * 3 + [sv * sv] * 3


def _is_scan(detections: Detections) -> bool:
    scan = getattr(detections, "scan", UNSET)
    return True if scan is UNSET else bool(scan)


def _observer(detections: Detections) -> np.ndarray | None:
    o = _vector(getattr(detections, "observer_position", UNSET))
    return None if o is None else np.array(o, dtype=np.float64)


def _observer_motion(observer: np.ndarray | None, velocity: list[float] | None) -> np.ndarray:
    """The tracker's ``observer`` (6,): the position (zeros without one) and the velocity (zeros without one)."""
    out = np.zeros(6)
    if observer is not None:
        out[:3] = observer
    if velocity is not None:
        out[3:] = velocity
    return out


def _nearest_tracks(tracks: list[TrackRecord], limit: int, observer: np.ndarray | None,
                    published_first: bool = False) -> list[TrackRecord]:
    """At most ``limit`` of ``tracks``, in creation order: the nearest to ``observer`` (None: the oldest),
    the published ones before the tentative when ``published_first``."""
    if len(tracks) <= limit:
        return tracks
    distances = (range(len(tracks)) if observer is None
                 else [math.dist(t.x[:3], observer.tolist()) for t in tracks])
    rank = [t.status not in PUBLISHED for t in tracks] if published_first else None
    return [tracks[i] for i in nearest(distances, limit, rank).tolist()]


def _publish(tracks: list[TrackRecord], stamp_ns: int, seq: int, config: EstimationConfig,
             observer: np.ndarray | None) -> Tracks:
    """The confirmed and coasting tracks, at most ``MAX_TRACKS``: the nearest to ``observer`` (module docstring)."""
    shown = _nearest_tracks([t for t in tracks if t.status in PUBLISHED], MAX_TRACKS, observer)
    return Tracks(
        header=Header(stamp_ns=stamp_ns, seq=seq, source="estimation"),
        vehicle=config.vehicle,
        tracks=[
            Track(track_id=t.track_id, status=t.status, position=t.x[:3], velocity=t.x[3:],
                  covariance=list(t.P), hits=t.hits, misses=t.misses)
            for t in shown
        ],
    )


@functools.lru_cache(maxsize=64)
def estimation_params(config: EstimationConfig) -> np.ndarray:
    """The kernels' packed parameter block of ``config`` (:func:`services.kernels.tracker.tracker_params`)."""
    return tracker.tracker_params(
        accel_psd=config.accel_psd_m2ps3, gate_3dof=config.gate_chi2_3dof, gate_6dof=config.gate_chi2_6dof,
        confirm_m=config.confirm_m, confirm_n=config.confirm_n,
        delete_tentative_misses=config.delete_tentative_misses,
        delete_coasting_misses=config.delete_coasting_misses, max_position_std=config.max_position_std_m,
        init_velocity_std=config.init_velocity_std_mps, gate_4dof=config.gate_chi2_4dof)


_KEY_LIMIT = 2**62


class _Keys:
    """String track ids <-> the kernels' int64 keys, for one step.

    ``"TN"`` (N >= 1, as the anonymous ids are spelled) is key N, so a
    target named like an anonymous track collides with it exactly as the
    strings do; any other target id gets a negative key (-2, -3, ...).
    """

    __slots__ = ("keys", "names")

    def __init__(self) -> None:
        self.keys: dict[str, int] = {}
        self.names: dict[int, str] = {}

    def key(self, track_id: str) -> int:
        k = self.keys.get(track_id)
        if k is None:
            k = _anonymous_key(track_id)
            if k is None:
                k = -2 - len(self.names)
                self.names[k] = track_id
            self.keys[track_id] = k
        return k

    def name(self, key: int) -> str:
        return f"T{key}" if key > 0 else self.names[key]


def _anonymous_key(track_id: str) -> int | None:
    """N if ``track_id`` is ``"TN"`` exactly as ``f"T{N}"`` spells it (1 <= N < 2**62), else None."""
    if track_id[:1] != "T" or not track_id[1:].isdigit() or not track_id[1:].isascii():
        return None
    k = int(track_id[1:])
    return k if 0 < k < _KEY_LIMIT and track_id == f"T{k}" else None


def step(state: EstimationState, detections: Detections,
         config: EstimationConfig) -> tuple[EstimationState, Tracks]:
    """Predict, associate, update, manage and publish the tracks for one Detections message."""
    stamp = detections.header.stamp_ns
    last = state.last_stamp_ns
    if (not isinstance(stamp, int) or isinstance(stamp, bool) or (last is not None and stamp < last)
            or detections.vehicle != config.vehicle):
        held = last if last is not None else 0
        out = _publish(state.tracks, held, state.seq, config, None)
        return msgspec.structs.replace(state, seq=state.seq + 1, rejected=state.rejected + 1), out

    rejected = state.rejected
    scan = _is_scan(detections)
    measurements: list[_Measurement] = []
    observer = _observer(detections)
    held_tracks = _nearest_tracks(state.tracks, MAX_HELD_TRACKS, observer, published_first=True)
    observer_velocity = _vector(getattr(detections, "observer_velocity", UNSET))
    if scan:
        for det in detections.detections:
            m = _measurement(det, observer is not None, config, observer_velocity is not None)
            if m is None:
                rejected += 1
            else:
                measurements.append(m)

    # The track table: the held tracks, then room for one new track per detection.
    n, d = len(held_tracks), len(measurements)
    size = n + d
    ids = _Keys()
    X, P = np.zeros((size, STATE_DIM)), np.zeros((size, STATE_DIM, STATE_DIM))
    table = np.zeros((6, size), dtype=np.int64)  # key, status, history, age, hits, misses
    identified = np.zeros(size, dtype=np.bool_)
    if n:
        X[:n] = [t.x for t in held_tracks]
        P[:n] = np.array([t.P for t in held_tracks], dtype=np.float64).reshape(n, STATE_DIM, STATE_DIM)
        table[:, :n] = np.array([(ids.key(t.track_id), _CODE[t.status], t.history, t.age, t.hits, t.misses)
                                 for t in held_tracks], dtype=np.int64).T
        identified[:n] = [t.identified for t in held_tracks]
    key, status, history, age, hits, misses = table
    prm = estimation_params(config)
    if n and last is not None and stamp > last:
        tracker.tracker_predict(X, P, n, (stamp - last) * 1e-9, prm[0, tracker.ACCEL_PSD])

    next_id = state.next_id
    if scan and size:
        Z, R = np.zeros((d, STATE_DIM)), np.zeros((d, STATE_DIM))
        dim = np.empty(d, dtype=np.int64)
        for i, (_, _, z, r) in enumerate(measurements):
            Z[i, :len(z)], R[i, :len(z)], dim[i] = z, r, len(z)
        polar = np.array([m[1] for m in measurements], dtype=np.bool_)
        target = np.array([tracker.NO_TARGET if m[0] is None else ids.key(m[0]) for m in measurements],
                          dtype=np.int64)
        # size = n + d rows: the kernel's capacity check cannot fail here.
        n, next_id, refused = tracker.tracker_scan(
            X, P, key, identified, status, history, age, hits, misses, n, next_id, Z, R, dim, polar, target,
            _observer_motion(observer, observer_velocity), prm)
        rejected += refused
    elif n:
        n = tracker.tracker_prune(X, P, key, identified, status, history, age, hits, misses, n, prm)

    tracks = [
        TrackRecord(track_id=ids.name(k), identified=i, status=STATUS[s], x=x, P=p, history=h, age=a,
                    hits=hi, misses=mi)
        for k, i, s, x, p, h, a, hi, mi in zip(
            key[:n].tolist(), identified[:n].tolist(), status[:n].tolist(), X[:n].tolist(),
            P[:n].reshape(n, STATE_DIM * STATE_DIM).tolist(), history[:n].tolist(), age[:n].tolist(),
            hits[:n].tolist(), misses[:n].tolist())
    ]
    new_state = EstimationState(tracks=tracks, next_id=next_id, last_stamp_ns=stamp,
                                seq=state.seq + 1, rejected=rejected)
    return new_state, _publish(tracks, stamp, state.seq, config, observer)
