"""Messages that flow between services (floor 1: msgspec + stdlib only).

Conventions shared by every message:

* Frame: ENU, x east, y north, z up, SI units. Positions are absolute in the
  scenario ENU frame unless a field says otherwise. Heading and azimuth are
  clockwise from north, wrapped to (-pi, pi].
* Units are in field names (``_m``, ``_mps``, ``_s``, ``_ns``, ``_rad``,
  ``_radps``) or in the field's schema description (vectors).
* Foxglove-safe: every field is a plain JSON type (number, integer, string,
  boolean, object, flat array). Optional values are ``X | UnsetType`` and are
  omitted from the encoded message when absent, never encoded as ``null``.
  Modes and statuses are plain strings (the allowed values are listed in the
  constants below), so adding one is not a schema change.
* Evolution is additive: new fields go at the end of a Struct and must have a
  default (or be ``UNSET``). Decoders do not forbid unknown fields, so an old
  reader accepts a newer writer's messages.
* Bounded: every list has a maximum length in the schema (``maxItems`` in
  the JSON Schema), so a decoder rejects an oversized message before any
  service spends time or memory on it ("Expected `array` of length <=
  64 - at `$.tracks`"). The vectors have their fixed lengths; the lists of
  objects have the limits below, and the services that produce them keep
  within them (perception and estimation keep the nearest, see there).
"""

from typing import Annotated

import zlib

from msgspec import UNSET, Meta, Struct, UnsetType
from msgspec.json import Encoder

__all__ = [
    "ANGLE_SENSORS",
    "crc32_of",
    "MAX_DETECTIONS",
    "MAX_TRACKS",
    "COMMAND_MODES",
    "COORDINATION_BASES",
    "MESSAGE_TYPES",
    "SENSORS",
    "THREAT_CLEAR",
    "THREAT_CONFLICT",
    "THREAT_EMERGENCY",
    "THREAT_PROXIMATE",
    "TRACK_STATUSES",
    "Assessment",
    "AvoidanceCommand",
    "ConflictAssessment",
    "Coordination",
    "Detection",
    "Detections",
    "Header",
    "Track",
    "Tracks",
    "VehicleState",
]

# --- Plain-string vocabularies (documented here, not enforced by the schema) --

SENSORS = ("perfect", "radar", "adsb")
"""Values of :attr:`Detection.sensor`."""

ANGLE_SENSORS = ("radar",)
"""Sensors that report polar measurements (range/azimuth/elevation)."""

TRACK_STATUSES = ("tentative", "confirmed", "coasting")
"""Values of :attr:`Track.status`."""

COMMAND_MODES = ("nominal", "avoid", "emergency", "return", "contingency")
"""Values of :attr:`AvoidanceCommand.mode`."""

COORDINATION_BASES = ("clear", "lead", "announced", "no announcement", "stale", "ahead", "another pair",
                      "inconsistent")
"""Values of :attr:`Coordination.basis`: no tangent against a cooperative UAV this tick, the leader's own
(implicit) rule, the leader's fresh announcement followed, or why the follower fell back on the implicit rule."""

THREAT_CLEAR = 0
"""No predicted loss of separation within the look-ahead."""
THREAT_PROXIMATE = 1
"""Proximate traffic: the reserve sphere is entered within the look-ahead, the separation minimum is not."""
THREAT_CONFLICT = 2
"""Conflict predicted: separation below the minimum within the look-ahead."""
THREAT_EMERGENCY = 3
"""Already inside the reserve sphere: no tangent exists, emergency escape."""

# --- List limits --------------------------------------------------------------

MAX_DETECTIONS = 64
"""Most detections in one :class:`Detections` message (one scan of one observer).

A scan holds the other aircraft the sensor sees plus its false alarms. The
tracker's work per scan grows with the detections times the tracks it holds
(each unassociated detection starts a tentative track that lives about three
scans, so a saturated stream holds about 3 x 64 tracks): on the reference
machine a stream of 64-detection scans costs 8 ms per estimation tick, one
of 256 costs 340 ms, more than a 10 Hz tick. 64 is still far above the
traffic of any encounter (the shipped scenarios have two intruders at most,
the Monte Carlo generator nine) plus a cluttered radar's false alarms; a
scan with more returns is clutter or an attack, and perception publishes
the nearest 64.
"""

MAX_TRACKS = 64
"""Most tracks in one :class:`Tracks` message, and assessments in one :class:`ConflictAssessment`.

Published tracks are confirmed aircraft; 64 at once around one UAV is
beyond any airspace it flies (the shipped scenarios have two intruders at
most, the Monte Carlo generator nine).
Each tick's avoidance resolves every track once (linear) and solves the
union of at most ``services.kernels.multi.MAX_CONES`` cones among them, so
this bounds the avoidance tick; estimation publishes the nearest 64 when it
holds more. A ``Tracks`` of 1,000 tracks is rejected by the decoder.
"""

# --- Field type aliases -------------------------------------------------------

PositionM = Annotated[
    list[float],
    Meta(min_length=3, max_length=3, description="Position [x east, y north, z up] in m (ENU)."),
]
VelocityMps = Annotated[
    list[float],
    Meta(min_length=3, max_length=3, description="Velocity [v east, v north, v up] in m/s (ENU)."),
]
Covariance6 = Annotated[
    list[float],
    Meta(
        min_length=36,
        max_length=36,
        description=(
            "Flat row-major 6x6 covariance of [x, y, z, vx, vy, vz] "
            "(m^2, m^2/s, m^2/s^2)."
        ),
    ),
]
NonNegInt = Annotated[int, Meta(ge=0)]


class Header(Struct, frozen=True, kw_only=True):
    """Provenance of a message: when (scenario/sensor clock), which, and who.

    The stamp is the simulated or sensor time, never the wall clock, so
    recordings replay deterministically.
    """

    stamp_ns: Annotated[int, Meta(description="Scenario/sensor clock time in ns.")]
    seq: Annotated[int, Meta(ge=0, description="Per-publisher sequence number, from 0.")]
    source: Annotated[str, Meta(description='Producing service, e.g. "sim", "avoidance".')]


class VehicleState(Struct, frozen=True, kw_only=True):
    """Kinematic state of one vehicle (truth from the simulator, or own state).

    Velocity is the primary quantity; speed, heading, flight-path angle are
    derived from it and carried so that consumers and plots need no maths:
    heading = atan2(v_e, v_n), flight path = atan2(v_up, |v_h|).
    """

    header: Header
    vehicle: Annotated[str, Meta(description="Vehicle id (a key-expression chunk).")]
    position: PositionM
    velocity: VelocityMps
    speed_mps: float
    heading_rad: Annotated[float, Meta(description="Clockwise from north, (-pi, pi].")]
    flight_path_rad: Annotated[float, Meta(description="Climb angle, positive up.")]
    roll_rad: Annotated[float, Meta(description="Bank angle, positive right wing down.")]
    equipped: Annotated[
        bool, Meta(description="True when the vehicle runs detect-and-avoid.")
    ] = False
    command_crc32: Annotated[int, Meta(ge=-1, le=2**32 - 1, description=(
        "Equipped, from the sim: crc32_of the command it flew into this state, -1 when it flew none. What "
        "the sim flew, for whoever reports it."
    ))] = -1


class Detection(Struct, frozen=True, kw_only=True):
    """One sensor measurement of one intruder, as seen by the observer.

    Polar sensors (radar) fill ``range_m``/``azimuth_rad``/``elevation_rad``
    measured from the observer's position (azimuth clockwise from north,
    elevation above the local horizontal: ENU-referenced, not body-relative),
    and a pulse-Doppler radar ``range_rate_mps`` (radial velocity relative to
    the observer's ``observer_velocity``).
    Cartesian sensors (ADS-B, perfect) fill ``position``/``velocity`` in the
    absolute scenario ENU frame. Only ADS-B and the perfect sensor know the
    intruder's identity (``target_id``); the tracker must associate radar.
    """

    sensor: Annotated[str, Meta(description='"perfect" | "radar" | "adsb".')]
    target_id: Annotated[
        str, Meta(description="Intruder id; absent for radar.")
    ] | UnsetType = UNSET
    range_m: float | UnsetType = UNSET
    azimuth_rad: Annotated[
        float, Meta(description="Clockwise from north, from the observer.")
    ] | UnsetType = UNSET
    elevation_rad: Annotated[
        float, Meta(description="Above the observer's local horizontal.")
    ] | UnsetType = UNSET
    position: PositionM | UnsetType = UNSET
    velocity: VelocityMps | UnsetType = UNSET
    range_std_m: float | UnsetType = UNSET
    angle_std_rad: float | UnsetType = UNSET
    position_std_m: float | UnsetType = UNSET
    velocity_std_mps: float | UnsetType = UNSET
    range_rate_mps: Annotated[
        float, Meta(description="Doppler range rate (radar), m/s, opening positive.")
    ] | UnsetType = UNSET
    range_rate_std_mps: float | UnsetType = UNSET


class Detections(Struct, frozen=True, kw_only=True):
    """All detections of one observer's sensors in one sensor frame.

    Published every tick so that downstream lockstep never stalls: ``scan``
    is False on ticks without a sensor scan, and the message then carries no
    detections. ``observer_position``/``observer_velocity`` are the
    observer's own state at the scan (absolute ENU), the origin of the polar
    measurements; absent when the observer's own state was unavailable.
    """

    header: Header
    vehicle: Annotated[str, Meta(description="The observer's vehicle id.")]
    detections: Annotated[
        list[Detection], Meta(max_length=MAX_DETECTIONS, description=f"At most {MAX_DETECTIONS}, the nearest kept.")
    ]
    observer_position: Annotated[
        list[float],
        Meta(
            min_length=3,
            max_length=3,
            description="Observer position at the scan [x east, y north, z up] in m (ENU).",
        ),
    ] | UnsetType = UNSET
    observer_velocity: Annotated[
        list[float],
        Meta(
            min_length=3,
            max_length=3,
            description="Observer velocity at the scan [v east, v north, v up] in m/s (ENU).",
        ),
    ] | UnsetType = UNSET
    scan: Annotated[
        bool, Meta(description="False on ticks without a sensor scan (then no detections).")
    ] = True


class Track(Struct, frozen=True, kw_only=True):
    """One estimated intruder track (absolute ENU) with its uncertainty.

    ``hits``/``misses`` are the association counters behind ``status``
    ("tentative" until confirmed, "coasting" while predicted without updates).
    """

    track_id: str
    status: Annotated[str, Meta(description='"tentative" | "confirmed" | "coasting".')]
    position: PositionM
    velocity: VelocityMps
    covariance: Covariance6
    hits: NonNegInt = 0
    misses: NonNegInt = 0


class Tracks(Struct, frozen=True, kw_only=True):
    """All tracks held by one observer's tracker at one time."""

    header: Header
    vehicle: Annotated[str, Meta(description="The observer's vehicle id.")]
    tracks: Annotated[list[Track], Meta(max_length=MAX_TRACKS, description=f"At most {MAX_TRACKS}, the nearest kept.")]


class Assessment(Struct, frozen=True, kw_only=True):
    """Conflict prediction for one intruder track against the own vehicle.

    ``t_cpa_s``/``d_cpa_m`` are the time to and distance at the closest point
    of approach of the straight-line extrapolation. ``t_in_s``/``t_out_s``
    bound the predicted loss of separation and are absent when there is no
    conflict. ``threat_level``: 0 clear, 1 proximate traffic (within the
    look-ahead, no conflict), 2 conflict predicted, 3 inside the reserve or
    emergency. ``reserve_m`` is the inflated radius S' the prediction used.
    ``alert_level`` and ``time_to_lowc_s`` grade the track against the
    scenario's DO-365 alerter (``schemas.alerting``); a recording made before
    they existed decodes with 0 and absent.
    """

    track_id: str
    conflict: bool
    t_cpa_s: float
    d_cpa_m: float
    t_in_s: float | UnsetType = UNSET
    t_out_s: float | UnsetType = UNSET
    threat_level: Annotated[
        int,
        Meta(
            ge=0,
            le=3,
            description=(
                "0 clear, 1 proximate traffic, 2 conflict predicted, "
                "3 inside reserve/emergency."
            ),
        ),
    ]
    reserve_m: Annotated[float, Meta(description="Reserve radius S' used, m.")]

    range_m: Annotated[float, Meta(description="Current distance to the track, m (the separation to plot).")] = 0.0
    alert_level: Annotated[int, Meta(ge=0, le=3, description=(
        "DO-365 alert level after M of N, persistence and hysteresis: 0 none, 1 preventive, 2 corrective, "
        "3 warning (ALERT_LEVEL_NAMES)."))] = 0
    time_to_lowc_s: Annotated[float, Meta(ge=0, description=(
        "Time to loss of DAA well-clear (the alerter's corrective volume) within the alerting look-ahead, s; "
        "0 inside it, absent when it is not entered."))] | UnsetType = UNSET

class ConflictAssessment(Struct, frozen=True, kw_only=True):
    """The own vehicle's conflict assessment against every current track."""

    header: Header
    vehicle: Annotated[str, Meta(description="The own (assessing) vehicle id.")]
    assessments: Annotated[
        list[Assessment], Meta(max_length=MAX_TRACKS, description=f"One per track: at most {MAX_TRACKS}.")
    ]


class AvoidanceCommand(Struct, frozen=True, kw_only=True):
    """What the avoidance service asks the own vehicle's autopilot to fly.

    ``velocity`` is the commanded (possibly deviated) velocity; the roll,
    pitch-rate and speed commands are its bank/pitch guidance realisation.
    ``deviation_mps`` is |v_cmd - v_desired|, the cost the minimum-deviation
    law minimises. ``waypoint`` serves autopilots that only fly waypoints.
    """

    header: Header
    vehicle: str
    mode: Annotated[str, Meta(description='"nominal" | "avoid" | "emergency" | "return" | "contingency" (stale inputs).')]
    velocity: VelocityMps
    roll_cmd_rad: float
    pitch_rate_cmd_radps: float
    speed_cmd_mps: float
    deviation_mps: float = 0.0
    waypoint: PositionM | UnsetType = UNSET
    threat_track_id: Annotated[
        str, Meta(description="Track that drove the manoeuvre.")
    ] | UnsetType = UNSET
    answers_crc32: Annotated[int, Meta(ge=-1, le=2**32 - 1, description=(
        "CRC-32 (crc32_of) of the own truth this command answers; -1 for a contingency command, which "
        "answers none. In lockstep the sim flies only a command that answers the truth it sent."
    ))] = -1


class Coordination(Struct, frozen=True, kw_only=True):
    """The side of passage a cooperative UAV takes against another cooperative UAV (Definition 7, explicit).

    Published by ``vehicle``'s avoidance every tick, so that a follower's tick
    can wait for it (``services.avoidance.coordination``); ``"clear"`` (no
    ``with_vehicle``, a zero ``side``) when it flies no tangent against a
    cooperative UAV. Of a pair, the lower id leads and
    announces its side; the other flies the complement of a fresh, consistent
    announcement, else the implicit rule. ``side`` is the unit normal part, to
    ``vehicle``'s line of sight to ``with_vehicle``, of the relative velocity
    it flies against it: which of the mutually exclusive senses it takes.
    """

    header: Header
    vehicle: str
    with_vehicle: Annotated[str, Meta(description='The other cooperative UAV of the pair (its track id); "" if clear.')]
    side: Annotated[list[float], Meta(min_length=3, max_length=3, description=(
        "Unit vector [east, north, up], dimensionless: the side of passage, normal to the line of sight "
        "(zeros if clear)."))]
    basis: Annotated[str, Meta(description=(
        '"clear" | "lead" | "announced" (the leader\'s side, complemented) | the follower\'s fallback to the '
        'implicit rule: '
        '"no announcement" | "stale" | "ahead" (of its own state) | "another pair" | "inconsistent".'))]


_ENCODER = Encoder()


def crc32_of(msg: Struct) -> int:
    """A message's identity: the CRC-32 of its JSON as msgspec encodes it, which a decoded copy re-encodes
    to bit for bit (so a sender and a receiver agree on it without sharing bytes)."""
    return zlib.crc32(_ENCODER.encode(msg))


MESSAGE_TYPES: tuple[type[Struct], ...] = (
    VehicleState,
    Detections,
    Tracks,
    ConflictAssessment,
    AvoidanceCommand,
    Coordination,
)
"""Every message type that flows between services (one topic each)."""
