"""Scenario input: the TOML file a simulation run is configured from.

Decoded by :func:`load_scenario` with ``msgspec.toml.decode`` into frozen
Structs that forbid unknown fields, so a typo is an error naming the field.
Units are SI except user-facing angles, which are degrees (``_deg``,
``_dps``); services convert once when they read the config.

The separation volumes :class:`Sphere` and :class:`Cylinder` are defined here
and shared with :mod:`schemas.encounter`.

Bounds, so that a run stays within memory and its numbers within the
bounds of flight that every service screens its inputs by
(:mod:`schemas.validate`):

- every number within :data:`schemas.validate.BOUNDS` by its unit
  (distances 1e8 m, speeds 1e4 m/s, times 1e7 s): 1e300 is rejected before
  it can overflow;
- ``duration_s`` at most :data:`MAX_DURATION_S` (one day), ``dt_s`` at
  least :data:`MIN_DT_S` (1 ms), and at most :data:`MAX_VEHICLE_TICKS`
  (10^6) vehicle-ticks (``vehicles x round(duration_s / dt_s)``): a run keeps
  every truth, assessment and command, about 2 kB per vehicle-tick, so the
  largest run stays within a few GB;
- at most :data:`MAX_VEHICLES` (16) vehicles, :data:`MAX_ROUTE_POINTS`
  (1000) route points and :data:`MAX_MANOEUVRES` (64) manoeuvres each;
- each vehicle stays within the position bound for the whole run: its
  largest distance from the origin plus its fastest possible speed times
  ``duration_s`` is within 1e8 m (a vehicle that left it would be rejected
  by every service, and the run would stall);
- manoeuvre rates within :data:`MAX_ACCEL_MPS2` (100 m/s^2, about 10 g)
  and :data:`MAX_TURN_RATE_DPS` (360 deg/s);
- ``false_alarms_per_scan`` at most :data:`MAX_FALSE_ALARMS_PER_SCAN`.
"""

import math
import os
import pathlib
from typing import Annotated, Any, Literal

import msgspec
from msgspec import UNSET, Meta, Struct, UnsetType

from uav_aca.schemas.alerting import Alerting
from uav_aca.schemas.geodetic import Geodetic, enu_from_geodetic
from uav_aca.schemas.topics import validate_chunk
from uav_aca.schemas.validate import BOUNDS, first_invalid

__all__ = [
    "MAX_ACCEL_MPS2",
    "MAX_DURATION_S",
    "MAX_FALSE_ALARMS_PER_SCAN",
    "MAX_MANOEUVRES",
    "MAX_ROUTE_POINTS",
    "MAX_TURN_RATE_DPS",
    "MAX_VEHICLES",
    "MAX_VEHICLE_TICKS",
    "MIN_DT_S",
    "VEHICLE_ID_PATTERN",
    "WORLD",
    "Adsb",
    "Cylinder",
    "GuidanceConfig",
    "Manoeuvre",
    "Perfect",
    "Radar",
    "ReserveDesign",
    "Scenario",
    "ScenarioError",
    "SensorModel",
    "Separation",
    "Sphere",
    "VehicleLimits",
    "VehicleSpec",
    "Volume",
    "WELL_CLEAR_PRESETS",
    "WellClearVolume",
    "check_finite",
    "load_scenario",
]

MAX_DURATION_S = 86_400.0
"""Longest scenario, s (one day)."""
MIN_DT_S = 1e-3
"""Shortest simulation step, s (1 ms; 1e-12 would round to a 0 ns tick)."""
MAX_VEHICLE_TICKS = 1_000_000
"""Most vehicles x ticks of one run (each costs about 2 kB of kept messages)."""
MAX_VEHICLES = 16
"""Most vehicles in one scenario."""
MAX_ROUTE_POINTS = 1000
"""Most waypoints of one route."""
MAX_MANOEUVRES = 64
"""Most manoeuvres of one vehicle."""
MAX_ACCEL_MPS2 = 100.0
"""Largest manoeuvre acceleration, m/s^2 (about 10 g)."""
MAX_TURN_RATE_DPS = 360.0
"""Largest manoeuvre turn rate, deg/s."""
MAX_FALSE_ALARMS_PER_SCAN = 100.0
"""Largest mean number of radar false alarms per scan (each becomes a detection and a tentative track)."""

Coordinate = Annotated[float, Meta(ge=-BOUNDS["m"], le=BOUNDS["m"])]
"""One ENU coordinate, m, within the position bound of :mod:`schemas.validate`."""
Speed = Annotated[float, Meta(ge=-BOUNDS["mps"], le=BOUNDS["mps"])]
"""One ENU velocity component, m/s, within the speed bound of :mod:`schemas.validate`."""
Vec3 = Annotated[list[Coordinate], Meta(min_length=3, max_length=3)]


class ScenarioError(ValueError):
    """A scenario that cannot be read or is invalid; the message names the field."""


def check_finite(value: Any, path: str = "$") -> None:
    """Raise ``ValueError`` naming the JSON path of the first non-finite float.

    Walks Structs (by field), lists and floats; TOML accepts ``inf``/``nan``
    and JSON decoders may produce them, so every root config calls this.
    """
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"`{path}` must be finite, got {value!r}")
    elif isinstance(value, Struct):
        for name in value.__struct_fields__:
            check_finite(getattr(value, name), f"{path}.{name}")
    elif isinstance(value, list):
        for i, item in enumerate(value):
            check_finite(item, f"{path}[{i}]")


class Sphere(Struct, frozen=True, forbid_unknown_fields=True, tag="sphere", tag_field="kind"):
    """Spherical protected volume: radius = the separation minimum."""


class Cylinder(
    Struct, frozen=True, forbid_unknown_fields=True, tag="cylinder", tag_field="kind"
):
    """Vertical cylinder: horizontal radius = the separation minimum.

    Separation is lost only when both the horizontal distance is below the
    minimum and the vertical distance is below ``half_height_m``.
    """

    half_height_m: Annotated[float, Meta(gt=0, description="Half height, m.")]


WELL_CLEAR_PRESETS = ("do365_phase1", "do365_noncoop", "sUAS")
"""The named well-clear volumes; their thresholds are ``services.kernels.wellclear.PRESETS`` (a test checks
the names agree: schemas import no kernel)."""


class WellClearVolume(
    Struct, frozen=True, kw_only=True, forbid_unknown_fields=True, tag="well_clear", tag_field="kind"
):
    """DAA well clear, DAIDALUS's ``WCV_TAUMOD`` (``services.kernels.wellclear`` says exactly what it is).

    Not well clear when horizontally within ``dthr_m``, or converging with
    modified tau within ``tthr_s`` and the horizontal miss distance within
    ``dthr_m``; and vertically within ``zthr_m`` or converging with the time
    to co-altitude within ``tcoa_s``. Give either a ``preset`` (its
    thresholds, see :data:`WELL_CLEAR_PRESETS`) or the thresholds:
    ``dthr_m`` and ``zthr_m``, with ``tthr_s`` and ``tcoa_s`` 0 when absent.

    A conflict is then a loss of well clear within the look-ahead. The
    separation minimum S still sizes the reserve sphere the avoidance law
    steers around (S' = S + the reserve design); the volume judges, the
    reserve resolves, and a reserve smaller than ``dthr_m`` does not keep
    the UAV well clear.
    """

    preset: Literal[WELL_CLEAR_PRESETS] | UnsetType = UNSET
    dthr_m: Annotated[float, Meta(gt=0, description="Horizontal distance threshold DTHR, m.")] | UnsetType = UNSET
    zthr_m: Annotated[float, Meta(ge=0, description="Vertical distance threshold ZTHR, m.")] | UnsetType = UNSET
    tthr_s: Annotated[float, Meta(ge=0, description="Modified-tau threshold TTHR, s.")] | UnsetType = UNSET
    tcoa_s: Annotated[float, Meta(ge=0, description="Time-to-co-altitude threshold TCOA, s.")] | UnsetType = UNSET

    def __post_init__(self) -> None:
        given = [name for name in ("dthr_m", "zthr_m", "tthr_s", "tcoa_s") if getattr(self, name) is not UNSET]
        if self.preset is not UNSET and given:
            raise ValueError(f"a well_clear volume takes a `preset` or thresholds, not both (got `{given[0]}`)")
        if self.preset is UNSET and (self.dthr_m is UNSET or self.zthr_m is UNSET):
            raise ValueError("a well_clear volume needs a `preset` or both `dthr_m` and `zthr_m`")


Volume = Sphere | Cylinder | WellClearVolume
"""The protected-volume union, tagged by ``kind`` ("sphere" | "cylinder" | "well_clear")."""


class Separation(Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Required separation S and the look-ahead over which conflicts count."""

    minimum_m: Annotated[float, Meta(gt=0, description="Separation minimum S, m.")]
    lookahead_s: Annotated[float, Meta(gt=0, description="Conflict look-ahead, s.")]
    volume: Volume = Sphere()


class Manoeuvre(Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A manoeuvre of a non-cooperative vehicle: constant rates from ``start_s`` for ``duration_s``.

    While it is active the horizontal velocity turns at ``turn_rate_dps``
    (positive turns right: the heading, clockwise from north, grows), the
    horizontal (ground) speed changes at ``along_track_accel_mps2`` and the
    vertical speed at ``vertical_accel_mps2``; the rates of manoeuvres active
    at the same time add. Times are on the scenario clock, rounded to the
    nanosecond. Integrated exactly (``services.kernels.manoeuvre``).

    A pursuit (``pursue_turn_rate_dps`` > 0) instead turns the velocity
    toward the own (first equipped) UAV's position, at constant speed, at
    most at that rate: it takes no other rate and overlaps no other
    manoeuvre of its vehicle (what would be flown when both were active is
    not defined by the file), and no along-track deceleration may follow it
    (its ground speed after the pursuit is not known in advance).
    """

    start_s: Annotated[float, Meta(ge=0, description="Start, s of scenario time.")]
    duration_s: Annotated[float, Meta(gt=0, description="Duration, s.")]
    turn_rate_dps: Annotated[float, Meta(
        ge=-MAX_TURN_RATE_DPS, le=MAX_TURN_RATE_DPS,
        description="Turn rate of the horizontal velocity, deg/s; positive turns right.")] = 0.0
    vertical_accel_mps2: Annotated[float, Meta(
        ge=-MAX_ACCEL_MPS2, le=MAX_ACCEL_MPS2,
        description="Rate of change of the vertical speed, m/s^2; positive is upward.")] = 0.0
    along_track_accel_mps2: Annotated[float, Meta(
        ge=-MAX_ACCEL_MPS2, le=MAX_ACCEL_MPS2,
        description="Rate of change of the horizontal (ground) speed, m/s^2.")] = 0.0
    pursue_turn_rate_dps: Annotated[float, Meta(ge=0, le=30, description="Pursuit: steer the velocity toward the own (first equipped) UAV's position at most this turn rate, deg/s, at constant speed, during the manoeuvre; 0: no pursuit.")] = 0.0

    def __post_init__(self) -> None:
        rates = ("turn_rate_dps", "vertical_accel_mps2", "along_track_accel_mps2")
        if self.pursue_turn_rate_dps > 0.0:
            for name in rates:
                if getattr(self, name) != 0.0:
                    raise ValueError(f"a pursuit (`pursue_turn_rate_dps`) takes no other rate, got `{name}`")
        elif all(getattr(self, name) == 0.0 for name in rates):
            raise ValueError("a manoeuvre needs a non-zero `turn_rate_dps`, `vertical_accel_mps2`, "
                             "`along_track_accel_mps2` or `pursue_turn_rate_dps`")


VEHICLE_ID_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$"
"""The one pattern of a vehicle id: a plain Zenoh key chunk (no wildcard, no verbatim ``@``, no ``/``)."""
WORLD = "world"
"""The vehicle chunk of the services that belong to no vehicle (the sim): never a vehicle's id."""


class VehicleSpec(Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """One vehicle's initial state and route.

    Unequipped vehicles fly straight at their initial velocity, except
    during their ``manoeuvres``. An equipped vehicle flies ``route``
    (waypoints in order); an empty route means hold the initial velocity.

    Where the scenario has an ``origin``, the position and the route may be
    given on the Earth instead (``position_geodetic``, ``route_geodetic``:
    WGS84, heights above the ellipsoid); the scenario converts them to ENU
    when it loads (:meth:`Scenario._place_geodetic`), and ``velocity`` is
    ENU either way.

    A ``cooperative`` vehicle is equipped and says so in its identity (its
    ADS-B id): two cooperative vehicles that track each other by id pass on
    opposite sides by the implicit rule (``kernels.cooperative``); anonymous
    (radar) tracks and every other vehicle get the non-cooperative law.

    An equipped vehicle's ``dynamics`` is the model that flies its commands:
    the point mass (``services.kernels.dynamics``, the default and the
    Monte Carlo campaign's) or JSBSim's Cessna 172P behind an inner loop
    (``services.sim.jsbsim_fdm``; the ``jsbsim`` extra).

    A cooperative vehicle that ``coordinates`` also announces its side of
    passage over Zenoh and heeds the announcement of the lower id of a pair
    (``services.avoidance.coordination``), else falls back on the implicit rule.
    """

    id: Annotated[str, Meta(pattern=VEHICLE_ID_PATTERN, description=(
        "Vehicle id, a key chunk: a letter or digit, then up to 63 letters, digits, '_', '-' or '.'; "
        "not 'world' (the sim's)."))]
    equipped: bool = False
    cooperative: bool = False
    position: Annotated[list[Coordinate], Meta(min_length=3, max_length=3, description="ENU, m.")] | UnsetType = UNSET
    velocity: Annotated[list[Speed], Meta(min_length=3, max_length=3, description="ENU, m/s.")]
    route: Annotated[
        list[Vec3], Meta(max_length=MAX_ROUTE_POINTS, description="Waypoints [x, y, z] in m, flown in order.")
    ] = []
    manoeuvres: Annotated[list[Manoeuvre], Meta(
        max_length=MAX_MANOEUVRES, description="Turns, climbs and accelerations of a non-cooperative vehicle.")
    ] = []
    position_geodetic: Geodetic | UnsetType = UNSET
    route_geodetic: Annotated[list[Geodetic], Meta(
        max_length=MAX_ROUTE_POINTS, description="Waypoints on the Earth, flown in order (needs `origin`).")
    ] | UnsetType = UNSET
    dynamics: Annotated[Literal["point_mass", "jsbsim"], Meta(description=(
        "Equipped: the flight model of its commands, the point mass or JSBSim's c172p behind an inner loop."))
    ] = "point_mass"
    coordinates: bool = False

    def __post_init__(self) -> None:
        if (self.position is UNSET) == (self.position_geodetic is UNSET):
            raise ValueError("a vehicle takes exactly one of `position` (ENU, m) and `position_geodetic`")
        if self.route and self.route_geodetic is not UNSET:
            raise ValueError("a vehicle takes `route` (ENU, m) or `route_geodetic`, not both")
        if self.manoeuvres and self.equipped:
            raise ValueError("`manoeuvres` are for non-cooperative vehicles (equipped = false)")
        if self.cooperative and not self.equipped:
            raise ValueError("`cooperative` vehicles are equipped (equipped = true)")
        if self.dynamics != "point_mass" and not self.equipped:
            raise ValueError("`dynamics` flies commands: only equipped vehicles take it (equipped = true)")
        if self.coordinates and not self.cooperative:
            raise ValueError("vehicles that `coordinates` are cooperative (cooperative = true)")
        # The ground speed is piecewise linear in time: its minimum is at a start or an end.
        speed = math.hypot(self.velocity[0], self.velocity[1])
        for t in sorted({m.start_s for m in self.manoeuvres} | {m.start_s + m.duration_s for m in self.manoeuvres}):
            at = speed + sum(m.along_track_accel_mps2 * min(max(t - m.start_s, 0.0), m.duration_s)
                             for m in self.manoeuvres)
            if at < 0.0:
                raise ValueError(f"`manoeuvres` take the ground speed below 0 ({at!r} m/s at t = {t!r} s)")
        for i, p in enumerate(self.manoeuvres):
            if p.pursue_turn_rate_dps == 0.0:
                continue
            for j, m in enumerate(self.manoeuvres):
                if j != i and m.start_s < p.start_s + p.duration_s and p.start_s < m.start_s + m.duration_s:
                    raise ValueError(f"`manoeuvres[{i}]` (a pursuit) overlaps `manoeuvres[{j}]`")
                if m.along_track_accel_mps2 < 0.0 and m.start_s + m.duration_s > p.start_s:
                    raise ValueError(f"`manoeuvres[{j}].along_track_accel_mps2` < 0 after the pursuit "
                                     f"`manoeuvres[{i}]`: the ground speed could fall below 0")


class VehicleLimits(Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Performance limits of the equipped vehicles and their response lags."""

    speed_min_mps: Annotated[float, Meta(ge=0, description="Minimum airspeed, m/s.")] = 20.0
    speed_max_mps: Annotated[float, Meta(gt=0, description="Maximum airspeed, m/s.")] = 60.0
    roll_max_deg: Annotated[float, Meta(gt=0, lt=90, description="Bank limit, deg.")] = 30.0
    pitch_rate_max_dps: Annotated[
        float, Meta(gt=0, description="Pitch-rate limit, deg/s.")
    ] = 6.0
    flight_path_max_deg: Annotated[
        float, Meta(gt=0, lt=90, description="Climb/descent angle limit, deg.")
    ] = 20.0
    tau_s: Annotated[
        float, Meta(gt=0, description="Manoeuvre delay constant of the guidance law, s.")
    ] = 1.0
    roll_tau_s: Annotated[
        float, Meta(gt=0, description="Roll response lag of the point-mass model, s.")
    ] = 0.5
    speed_tau_s: Annotated[float, Meta(gt=0, description="Speed response lag, s.")] = 3.0

    def __post_init__(self) -> None:
        if self.speed_min_mps > self.speed_max_mps:
            raise ValueError(
                f"`speed_min_mps` ({self.speed_min_mps}) must not exceed "
                f"`speed_max_mps` ({self.speed_max_mps})"
            )


class ReserveDesign(Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Parameters of the reserve radius S' = S + 1/2 a_max t_r^2 + k sigma + extra.

    The formula lives in the kernels; this is data only.
    """

    intruder_accel_mps2: Annotated[
        float, Meta(ge=0, description="Intruder manoeuvre acceleration a_max, m/s^2.")
    ] = 2.0
    response_s: Annotated[float, Meta(ge=0, description="Response time t_r, s.")] = 5.0
    k_sigma: Annotated[
        float, Meta(ge=0, description=(
            "Multiplier k of the track position sigma (the root of the position covariance's trace: "
            "k = 2 holds 99.3 % of an isotropic 3-D Gaussian error, 95.4 % when one axis dominates)."))
    ] = 2.0
    extra_m: Annotated[float, Meta(ge=0, description="Fixed extra margin, m.")] = 0.0


class GuidanceConfig(Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Guidance, mode-switching (hysteresis) and stale-data contingency parameters.

    The contingency (the avoidance command mode ``contingency``) is entered
    when the tracks or their assessment are more than ``stale_after_s``
    older than the own state, or, in a live run, when the own state itself
    has been silent that long: the last velocity commanded on fresh data is
    kept for ``contingency_hold_s``, then ``contingency_fallback`` is flown,
    until fresh data return. Lockstep runs always have fresh data.
    """

    heading_deadband_deg: Annotated[
        float, Meta(ge=0, description="Heading error below which no roll is commanded, deg.")
    ] = 0.5
    path_deadband_deg: Annotated[
        float,
        Meta(ge=0, description="Flight-path error below which no pitch rate is commanded, deg."),
    ] = 0.25
    route_lookahead_m: Annotated[
        float, Meta(gt=0, description="Carrot distance for return to route, m.")
    ] = 500.0
    waypoint_acceptance_m: Annotated[
        float, Meta(gt=0, description="Distance at which a waypoint counts as reached, m.")
    ] = 50.0
    exit_margin: Annotated[
        float,
        Meta(
            ge=0,
            description=(
                "Hysteresis: leave avoidance only when the desired velocity clears "
                "a reserve inflated by this fraction."
            ),
        ),
    ] = 0.1
    hold_s: Annotated[
        float,
        Meta(ge=0, description="Hysteresis: the desired velocity must stay clear this long, s."),
    ] = 2.0
    rejoin_cross_track_m: Annotated[
        float,
        Meta(gt=0, description="return -> nominal when the cross-track error is below this, m."),
    ] = 10.0
    side_hold_deg: Annotated[
        float,
        Meta(
            ge=0,
            lt=90,
            description=(
                "Near head-on (desired relative velocity within this angle of the line of "
                "sight) keep the side of passage already flown; the first time, pass right, deg."
            ),
        ),
    ] = 5.0
    stale_after_s: Annotated[
        float,
        Meta(
            gt=0,
            description=(
                "Contingency: tracks or their assessment this much older than the own state (or, "
                "live, an own state this old) are stale, s."
            ),
        ),
    ] = 2.5
    contingency_hold_s: Annotated[
        float,
        Meta(ge=0, description="Contingency: keep the last velocity commanded on fresh data this long, s."),
    ] = 10.0
    contingency_fallback: Annotated[
        Literal["route", "level"],
        Meta(
            description=(
                "Contingency, after the hold: fly the route's desired velocity (route) or hold the "
                "own velocity, wings level (level)."
            ),
        ),
    ] = "route"
    trigger: Annotated[
        Literal["paper", "preventive", "corrective", "warning"],
        Meta(
            description=(
                "What starts a manoeuvre: the paper's rule (the desired velocity enters a reserve within "
                "the look-ahead) for every track, or that rule only for tracks at or above this alert level "
                "(the assessment's alert_level); once avoiding, every track counts until the exit hysteresis."
            ),
        ),
    ] = "paper"
    pursuit_rate_dps: Annotated[
        float,
        Meta(
            ge=0,
            description=(
                "A threat whose track turns toward the UAV at this rate or more (over pursuit_window_s) is "
                "flown against as a pursuer: the flyable escape's velocity instead of the tangent it would "
                "follow; 0: never, deg/s."
            ),
        ),
    ] = 1.0
    pursuit_window_s: Annotated[
        float, Meta(gt=0, description="The span of tracks a threat's turn toward the UAV is measured over, s.")
    ] = 4.0


class Perfect(Struct, frozen=True, forbid_unknown_fields=True, tag="perfect", tag_field="kind"):
    """Perfect perception: every other vehicle's exact position and velocity, every tick, with its id."""


class Radar(Struct, frozen=True, kw_only=True, forbid_unknown_fields=True, tag="radar", tag_field="kind"):
    """Forward-looking radar: noisy range/azimuth/elevation, anonymous (no target id).

    A true target is detectable when within ``max_range_m``, within
    ``fov_azimuth_deg`` either side of the own heading and within
    ``fov_elevation_deg`` above/below the local horizontal (the field of view
    is ENU-referenced, not body-fixed); it is then detected with probability
    ``p_detect`` and measured with independent Gaussian errors. Each scan adds
    a Poisson number (mean ``false_alarms_per_scan``) of false alarms
    uniformly distributed in the volume of the field of view out to
    ``max_range_m``. With ``range_rate_std_mps`` set it is a pulse-Doppler
    radar: each detection also carries its range rate (the radial velocity,
    ``r̂ · (v_target - v_own)``, opening positive) with that Gaussian error, a
    false alarm a range rate uniform in +-250 m/s.

    Scan timing, exactly, in integer nanoseconds: with ``P = round(period_s *
    1e9)`` and the tick step ``dt_ns``, the tick stamped ``t`` scans iff a
    multiple of ``P`` lies in ``(t - dt_ns, t]`` (the scenario time crossed a
    multiple of the period during the last step; t = 0 scans). A period
    shorter than the step scans every tick.

    The defaults are plausible for a small airborne detect-and-avoid radar
    (km-class detection range against light aircraft, a few tenths of a
    degree angular accuracy, 10 Hz update, a wide forward field of view); they
    are illustrative, not the data sheet of a particular product.
    """

    range_std_m: Annotated[float, Meta(ge=0, description="Range noise sigma, m.")] = 15.0
    azimuth_std_deg: Annotated[float, Meta(ge=0, description="Azimuth noise sigma, deg.")] = 0.3
    elevation_std_deg: Annotated[
        float, Meta(ge=0, description="Elevation noise sigma, deg.")
    ] = 0.3
    fov_azimuth_deg: Annotated[
        float,
        Meta(gt=0, le=180, description="Field of view half-angle either side of the own heading, deg."),
    ] = 110.0
    fov_elevation_deg: Annotated[
        float,
        Meta(gt=0, le=90, description="Field of view half-angle above/below the local horizontal, deg."),
    ] = 30.0
    max_range_m: Annotated[float, Meta(gt=0, description="Maximum detection range, m.")] = 8000.0
    p_detect: Annotated[
        float, Meta(ge=0, le=1, description="Probability of detecting a target in the field of view.")
    ] = 0.95
    false_alarms_per_scan: Annotated[
        float, Meta(ge=0, le=MAX_FALSE_ALARMS_PER_SCAN, description="Mean (Poisson) number of false alarms per scan.")
    ] = 0.05
    period_s: Annotated[float, Meta(gt=0, description="Scan period, s.")] = 0.1
    range_rate_std_mps: Annotated[
        float, Meta(ge=0, description="Doppler range-rate noise sigma, m/s; absent: no range rate is measured.")
    ] | None = None


class Adsb(Struct, frozen=True, kw_only=True, forbid_unknown_fields=True, tag="adsb", tag_field="kind"):
    """ADS-B In: the broadcast position and velocity of every vehicle within range, with its id.

    Every vehicle within ``max_range_m`` (3D distance) is reported at each
    report tick (same integer-nanosecond timing rule as :class:`Radar`) with
    independent Gaussian errors of ``position_std_m`` and
    ``velocity_std_mps`` per ENU axis. The defaults are plausible for ADS-B
    In on a small UAV: about NACp 9 / NACv 3 accuracy (95 % horizontal
    position error below 30 m, velocity error near 1 m/s), state vectors at
    1 Hz (airborne position squitters are broadcast twice a second) and a
    20 km reception range of a low-power 1090ES receiver.
    """

    position_std_m: Annotated[
        float, Meta(ge=0, description="Position noise sigma per axis, m.")
    ] = 10.0
    velocity_std_mps: Annotated[
        float, Meta(ge=0, description="Velocity noise sigma per axis, m/s.")
    ] = 0.5
    period_s: Annotated[float, Meta(gt=0, description="Report period, s.")] = 1.0
    max_range_m: Annotated[float, Meta(gt=0, description="Reception range, m.")] = 20000.0


SensorModel = Perfect | Radar | Adsb
"""The perception sensor union, tagged by ``kind`` ("perfect" | "radar" | "adsb")."""


class Scenario(Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A complete simulation run: timing, separation, vehicles and tuning."""

    name: Annotated[str, Meta(min_length=1)]
    duration_s: Annotated[float, Meta(gt=0, le=MAX_DURATION_S, description="Simulated duration, s.")]
    dt_s: Annotated[float, Meta(ge=MIN_DT_S, description="Simulation step, s.")]
    seed: Annotated[int, Meta(ge=0, le=2**63 - 1, description="Seed of all sensor noise.")] = 0
    separation: Separation
    vehicles: Annotated[list[VehicleSpec], Meta(min_length=1, max_length=MAX_VEHICLES)]
    limits: VehicleLimits = VehicleLimits()
    reserve: ReserveDesign = ReserveDesign()
    guidance: GuidanceConfig = GuidanceConfig()
    sensors: SensorModel = Perfect()
    alerting: Alerting = Alerting()
    stamp_lead_ticks: Annotated[int, Meta(ge=1, le=100, description=(
        "Real time: how many ticks ahead of a service's own scenario clock a stamp may be and still be "
        "taken (a forged stamp ahead of it is refused, never taken as the last). Lockstep takes only the "
        "awaited tick."))] = 2
    origin: Geodetic | UnsetType = UNSET
    """Where the ENU frame's origin is on the Earth; without it the scenario is ENU only, as before."""

    def __post_init__(self) -> None:
        self._place_geodetic()
        check_finite(self)
        bad = first_invalid(self)
        if bad is not None:
            raise ValueError(bad)
        if self.dt_s > self.duration_s:
            raise ValueError(
                f"`dt_s` ({self.dt_s}) must not exceed `duration_s` ({self.duration_s})"
            )
        ticks = round(self.duration_s / self.dt_s)
        if ticks * len(self.vehicles) > MAX_VEHICLE_TICKS:
            raise ValueError(
                f"`duration_s` / `dt_s` ({ticks} ticks) x {len(self.vehicles)} vehicles: more than "
                f"{MAX_VEHICLE_TICKS} vehicle-ticks (the run would not fit in memory)"
            )
        for i, vehicle in enumerate(self.vehicles):
            self._check_reach(i, vehicle)
            if not any(v.equipped for v in self.vehicles) and any(m.pursue_turn_rate_dps for m in vehicle.manoeuvres):
                raise ValueError(f"`$.vehicles[{i}].manoeuvres`: a pursuit needs an equipped vehicle to pursue")
        seen: dict[str, int] = {}
        for i, vehicle in enumerate(self.vehicles):
            try:
                validate_chunk(vehicle.id, what="vehicle id")
            except ValueError as exc:
                raise ValueError(f"`$.vehicles[{i}].id`: {exc}") from None
            if vehicle.id == WORLD:
                raise ValueError(f"`$.vehicles[{i}].id`: {WORLD!r} is reserved for the sim")
            if vehicle.id in seen:
                raise ValueError(
                    f"`$.vehicles[{i}].id`: duplicate vehicle id {vehicle.id!r} "
                    f"(first at `$.vehicles[{seen[vehicle.id]}]`)"
                )
            seen[vehicle.id] = i

    def _place_geodetic(self) -> None:
        """Convert every geodetic position and route to ENU from ``origin``, once, as the scenario loads.

        Nothing downstream sees a geodetic coordinate: the loaded scenario
        equals the one an ENU file with the same origin gives (and encodes
        back to it).
        """
        placed = []
        for i, vehicle in enumerate(self.vehicles):
            given = {name: getattr(vehicle, name) for name in ("position_geodetic", "route_geodetic")
                     if getattr(vehicle, name) is not UNSET}
            if given and self.origin is UNSET:
                raise ValueError(f"`$.vehicles[{i}].{next(iter(given))}` needs the scenario's `origin`")
            enu = {name.removesuffix("_geodetic"): _enu(points, self.origin) for name, points in given.items()}
            if "position" in enu:
                enu["position"] = enu["position"][0]
            placed.append(msgspec.structs.replace(vehicle, **enu, **dict.fromkeys(given, UNSET)) if given
                          else vehicle)
        msgspec.structs.force_setattr(self, "vehicles", placed)

    def _check_reach(self, i: int, vehicle: VehicleSpec) -> None:
        """Reject a vehicle that could leave the bounds of flight during the run.

        Every service rejects a truth beyond them (:mod:`schemas.validate`),
        so such a run would stall midway; the bound is the fastest speed the
        vehicle can reach (its initial speed or, equipped, the speed limit,
        plus every manoeuvre's accelerations over its duration) times
        ``duration_s``, from its farthest initial coordinate.
        """
        speed = max(math.hypot(*vehicle.velocity), self.limits.speed_max_mps if vehicle.equipped else 0.0)
        speed += sum((abs(m.along_track_accel_mps2) + abs(m.vertical_accel_mps2)) * min(m.duration_s, self.duration_s)
                     for m in vehicle.manoeuvres)
        if speed > BOUNDS["mps"]:
            raise ValueError(f"`$.vehicles[{i}]`: could reach {speed:,.1f} m/s, beyond ±{BOUNDS['mps']:g} m/s")
        reach = max(abs(c) for c in vehicle.position) + speed * self.duration_s
        if reach > BOUNDS["m"]:
            raise ValueError(f"`$.vehicles[{i}]`: could fly {reach:,.0f} m from the origin within `duration_s`, "
                             f"beyond ±{BOUNDS['m']:g} m")


def _enu(points: "Geodetic | list[Geodetic]", origin: Geodetic) -> list[list[float]]:
    """ENU metres from ``origin`` of one point or a list of them, as a list of ``[e, n, u]``."""
    points = [points] if isinstance(points, Geodetic) else points
    e, n, u = enu_from_geodetic([p.lat_deg for p in points], [p.lon_deg for p in points],
                                [p.alt_m for p in points], origin)
    return [[float(a), float(b), float(c)] for a, b, c in zip(e, n, u)]


def load_scenario(path_or_text: "str | bytes | os.PathLike[str]") -> Scenario:
    """Decode and validate a scenario from a TOML file path or TOML text.

    A ``pathlib.Path``/``os.PathLike`` is always a file; ``bytes`` are always
    TOML text; a ``str`` is TOML text if it contains a newline or ``=``,
    otherwise a file path. A file named ``*.json`` is the same Struct in
    JSON (what replay writes after applying overrides). Raises
    :class:`ScenarioError` (a ``ValueError``) whose message names the source
    and the offending field.
    """
    if isinstance(path_or_text, os.PathLike):
        source = os.fspath(path_or_text)
        data: str | bytes = _read(source)
    elif isinstance(path_or_text, bytes):
        source, data = "<scenario>", path_or_text
    elif isinstance(path_or_text, str):
        if "\n" in path_or_text or "=" in path_or_text:
            source, data = "<scenario>", path_or_text
        else:
            source = path_or_text
            data = _read(source)
    else:
        raise TypeError(
            f"load_scenario expects a path, str or bytes, got {type(path_or_text).__name__}"
        )
    decode = msgspec.json.decode if source.endswith(".json") else msgspec.toml.decode
    try:
        return decode(data, type=Scenario)
    except msgspec.ValidationError as exc:
        raise ScenarioError(f"{source}: invalid scenario: {exc}") from None
    except msgspec.DecodeError as exc:
        raise ScenarioError(f"{source}: invalid {_format(source)}: {exc}") from None
    except RecursionError:
        # tomllib and msgspec.json recurse per nesting level: 50,000 nested arrays exhaust the stack.
        raise ScenarioError(f"{source}: invalid {_format(source)}: nested deeper than the decoder's "
                            f"recursion limit") from None


def _format(source: str) -> str:
    """The name of a scenario source's format, for its error line."""
    return "JSON" if source.endswith(".json") else "TOML"


def _read(path: str) -> bytes:
    try:
        return pathlib.Path(path).read_bytes()
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read scenario: {exc.strerror or exc}") from None
