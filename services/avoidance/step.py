"""Avoidance decision service core: resolution, mode machine and guidance law.

Pure: ``step(state, own, tracks, assessment, config) -> (state, AvoidanceCommand)``,
one command for every own-state message (every tick). The maths is one
kernel call, :func:`services.kernels.decision.avoid_tick`; this wrapper maps
messages to its arrays (track ids to rows) and back.

Modes (Figure 1 of the paper: anticollision guidance, emergency, pre-planned
route tracking, and back to the route):

- ``nominal``: fly the route (carrot chasing on the current leg).
- ``avoid``: the desired velocity enters a reserve sphere within the
  look-ahead; fly the minimum-deviation tangent velocity (eq. 25 with the
  exact speed limits), or, against a threat whose track turns toward the
  UAV (``pursuit_rate_radps`` over ``pursuit_window_s``, beyond its noise),
  the flyable escape's velocity: the tangent is what a pursuer follows.
- ``emergency``: inside a reserve sphere closer than its held floor
  (``core_m``), or no velocity clears the cones: the flyable escape
  (``kernels.escape``), the turn, climb or descent the vehicle can fly that
  keeps the largest predicted margin from every track (each flown toward
  the UAV at ``escape_pursuit_rate_radps``), until outside, then tangent
  again. Inside a reserve but at least ``core_m``
  from its track (inside by the track's uncertainty only) the reserve is
  *held*: the velocity nearest the route's that does not close on it.
  A threat whose track is deleted while avoiding is flown on as a *ghost*
  for ``ghost_s`` (``kernels.decision``).
- ``return``: the conflict is over; fly the route law, which converges back
  on the leg, until the cross-track error is below ``rejoin_cross_track_m``.
- ``contingency``: the data are stale (below).

Hysteresis, so the mode and the command do not chatter at the cone boundary:
once avoiding, each reserve is inflated by ``exit_margin`` (never beyond the
current distance), and ``avoid`` is left for ``return`` only after the
desired velocity has stayed clear of every inflated reserve for ``hold_s``.

With several tracks the most urgent (emergency first, then the earliest
reserve entry) is resolved and names the threat; if that velocity would
enter another track's reserve within the look-ahead, the command is the
minimum-deviation velocity outside the union of all the cones instead
(``kernels.multi``), so one track alone always gets its single-cone answer.
That solve takes at most ``MAX_CONES`` (8) cones, the most urgent, and checks
its answer against every other track; when it would need more, the command
is the flyable escape (the kernel's docstring has the
argument and the guarantee). With at most ``MAX_TRACKS`` (64) tracks in a
message, the tick's cost has a constant bound (README, Benchmarks).

Two cooperative UAVs (both ``cooperative`` in the scenario, each tracking
the other by its id: ADS-B or perfect perception; an anonymous radar track
never counts) pass on opposite sides by the implicit rule of
:mod:`services.kernels.cooperative` (no message; both pass right, leaned by
``cooperative_lean`` cone half-angles); every other track gets the paper's
non-cooperative law, bit for bit.

What starts a manoeuvre (``trigger``, the scenario's ``guidance.trigger``):
``paper`` (the default) is the paper's rule above, for every track. An
alert level (``preventive``, ``corrective``, ``warning``) applies the same
rule only to the tracks the conflict service grades at or above it
(``Assessment.alert_level``, DO-365 alerting with its persistence) while
the mode is ``nominal`` or ``return``; once ``avoid`` or ``emergency``,
every track counts again and the exit is the hysteresis above, so an alert
that drops because the manoeuvre works does not cut it short. The law is
the same either way: an alert only decides which tracks may start it.

Stale data are a mode, not a hang (the ``contingency`` command mode): when
the tracks or their assessment are more than ``stale_after_s`` older than the
own state — or, on a live shell's timer tick (``now_ns``), the own state
itself is that old — the command is the velocity of the last tick with
fresh data for ``contingency_hold_s``, then the fallback
(``contingency_fallback``: ``route``, the route's desired velocity, or
``level``, the own velocity: wings level, path angle held). The mode machine
waits meanwhile, the state's ``alerts`` say why (the node puts them in its
health message), and the first tick with fresh data resolves and switches
as usual. In a lockstep run every tick's data are fresh.
"""

from __future__ import annotations

import math
from functools import cached_property
from typing import Mapping

import msgspec
import numpy as np

from uav_aca.schemas import (AVOIDANCE_TRIGGERS, AvoidanceCommand, ConflictAssessment, Coordination, Header,
                             Scenario, Track, Tracks, VehicleState, crc32_of)
from uav_aca.services.avoidance import coordination
from uav_aca.services.kernels.decision import (
    AVOID, COMMAND_MODES, CONTINGENCY, EMERGENCY, F_CLEAR, F_GHOST, F_LEG, F_PURSUIT, F_ROLL, F_SAFE, F_SIDE, FALLBACKS,
    I_GHOST, I_GHOST_LIVE, I_MODE, I_PURSUIT, I_SINCE, I_WP, NOMINAL, O_CHOSEN, O_DEV, O_MODE, O_Q, O_ROLL, O_SPEED,
    O_V, O_WP, OUT, avoid_params, avoid_tick, line_of_sight_sigmas, turn_sigmas,
)
from uav_aca.services.kernels.cooperative import DEFAULT_LEAN
from uav_aca.services.kernels.resolution import reserve_radius_row
from uav_aca.services.kernels.guidance import guidance_commands
from uav_aca.services.kernels.route import planned_path, route_desired_velocity

HEADING_HOLD_SPEED_MPS = 1e-6
"""Horizontal speed below which the guidance law holds the heading (its default)."""
MIN_LEG_M = 1e-9
"""Route legs not longer than this are skipped (the route kernel's default)."""
MODE_CODES = {name: code for code, name in enumerate(COMMAND_MODES)}
_UNSET3 = (math.nan, math.nan, math.nan)
_ZERO3 = (0.0, 0.0, 0.0)
_NO_TRACKS = np.empty((0, 3))
_NO_RESERVES = np.empty(0)
_NO_COVARIANCES = np.empty((0, 6, 6))
_ZERO7 = (0.0,) * 7
_ZERO5 = (0.0,) * 5
HOLD_MARGIN_M = 30.0
"""How far beyond the reserve's core a reserve is held rather than escaped (m): the estimate's error the held
distance may hide. Measured on branch ``ghost`` (classes model, seed 4, 2,000 encounters): 0 m gave 38 escapes
but 73 LoS against 61; 30 m gave 117 escapes, 56 LoS."""


class AvoidanceConfig(msgspec.Struct, frozen=True, kw_only=True, dict=True):
    """Everything the step needs about one equipped vehicle, in SI units.

    The constant parameters are checked once, at construction, by a dry run
    of the kernels' public wrappers; the step then calls the tick kernel,
    which does not check again.
    """

    vehicle: str
    route: list[list[float]]
    cruise_speed_mps: float
    lookahead_s: float
    dt_s: float
    speed_min_mps: float
    speed_max_mps: float
    roll_max_rad: float
    pitch_rate_max_radps: float
    tau_s: float
    heading_deadband_rad: float
    path_deadband_rad: float
    route_lookahead_m: float
    waypoint_acceptance_m: float
    exit_margin: float
    hold_s: float
    rejoin_cross_track_m: float
    side_hold_rad: float
    stale_after_s: float = 2.5
    contingency_hold_s: float = 10.0
    contingency_fallback: str = "route"
    trigger: str = "paper"
    cooperative_ids: list[str] = []
    """Track ids of the cooperative UAVs (empty unless this one is cooperative too)."""
    cooperative_lean: float = DEFAULT_LEAN
    coordinates: bool = False
    """Announce the side taken against a cooperative UAV, and heed the announcements of lower ids
    (:mod:`services.avoidance.coordination`)."""
    coordination_max_age_s: float = 1.0
    """Oldest announcement heeded, before the own state's stamp."""
    core_m: float = 0.0
    """The held floor: inside a reserve at this distance or more from the track, the reserve is held (shrunk to
    just inside the distance: the velocity nearest ``v_d`` that does not close, no escape); 0: none held.
    :meth:`from_scenario` sets the reserve's core ``S + a t_r^2 / 2 + extra`` (the reserve without ``k sigma``)
    plus :data:`HOLD_MARGIN_M`."""
    ghost_s: float = 10.0
    """How long a threat whose track was deleted while avoiding is flown on as a ghost (0: not)."""
    passed_sigmas: float = 3.0
    """The passed reserve: inside a reserve closer than ``core_m``, it is held all the same while the route's
    velocity opens from the track faster than this many of the track's velocity sigmas along the line of
    sight (inf: never)."""
    passed_floor_m: float = 150.0
    """Below it a passed track is left by the vertical break (``v_d``'s heading at ``flight_path_max_rad`` away
    from the track's altitude: the 100 ft an NMAC is judged by); :meth:`from_scenario` sets the separation
    minimum S."""
    flight_path_max_rad: float = math.radians(20.0)
    """The path angle of the vertical break and of the escape's climbs and descents (:meth:`from_scenario`: the
    scenario's climb/descent limit)."""
    escape_pursuit_rate_radps: float = math.radians(3.0)
    """The escape scores its manoeuvres against tracks steering toward the UAV at this turn rate (3 deg/s, the
    standard rate; 0: flown straight on)."""
    pursuit_rate_radps: float = math.radians(1.0)
    """A threat whose track turned toward the UAV at this rate or more over a ``pursuit_window_s`` is a pursuer:
    the tangent, which it would follow, gives way to the flyable escape's velocity (0: never)."""
    pursuit_window_s: float = 4.0
    """The span of tracks the threat's turn is measured over, s."""

    @classmethod
    def from_scenario(cls, scenario: Scenario, vehicle: str) -> "AvoidanceConfig":
        """The cruise speed is the vehicle's initial speed; the route goes on past its last waypoint.

        Angles become radians here, at the edge.
        """
        spec = next(v for v in scenario.vehicles if v.id == vehicle)
        lim, gd = scenario.limits, scenario.guidance
        return cls(
            vehicle=vehicle,
            route=planned_path(spec.position, spec.velocity, spec.route).tolist(),
            cruise_speed_mps=math.sqrt(sum(c * c for c in spec.velocity)),
            lookahead_s=scenario.separation.lookahead_s,
            dt_s=scenario.dt_s,
            speed_min_mps=lim.speed_min_mps,
            speed_max_mps=lim.speed_max_mps,
            roll_max_rad=math.radians(lim.roll_max_deg),
            pitch_rate_max_radps=math.radians(lim.pitch_rate_max_dps),
            tau_s=lim.tau_s,
            heading_deadband_rad=math.radians(gd.heading_deadband_deg),
            path_deadband_rad=math.radians(gd.path_deadband_deg),
            route_lookahead_m=gd.route_lookahead_m,
            waypoint_acceptance_m=gd.waypoint_acceptance_m,
            exit_margin=gd.exit_margin,
            hold_s=gd.hold_s,
            rejoin_cross_track_m=gd.rejoin_cross_track_m,
            side_hold_rad=math.radians(gd.side_hold_deg),
            stale_after_s=gd.stale_after_s,
            contingency_hold_s=gd.contingency_hold_s,
            contingency_fallback=gd.contingency_fallback,
            trigger=gd.trigger,
            cooperative_ids=[v.id for v in scenario.vehicles if v.cooperative and v.id != vehicle]
            if spec.cooperative else [],
            coordinates=spec.coordinates,
            core_m=reserve_radius_row(scenario.separation.minimum_m, scenario.reserve.intruder_accel_mps2,
                                      scenario.reserve.response_s, 0.0, scenario.reserve.k_sigma,
                                      scenario.reserve.extra_m) + HOLD_MARGIN_M,
            passed_floor_m=scenario.separation.minimum_m,
            flight_path_max_rad=math.radians(lim.flight_path_max_deg),
            pursuit_rate_radps=math.radians(gd.pursuit_rate_dps), pursuit_window_s=gd.pursuit_window_s,
        )

    def __post_init__(self) -> None:
        if self.contingency_fallback not in FALLBACKS:
            raise ValueError(f"contingency_fallback must be one of {FALLBACKS}, got {self.contingency_fallback!r}")
        if self.trigger not in AVOIDANCE_TRIGGERS:
            raise ValueError(f"trigger must be one of {AVOIDANCE_TRIGGERS}, got {self.trigger!r}")
        if not self.stale_after_s > 0.0 or not self.contingency_hold_s >= 0.0:
            raise ValueError("stale_after_s must be > 0 and contingency_hold_s >= 0")
        if not self.cooperative_lean > 1.0:
            raise ValueError(f"cooperative_lean must be > 1 (a margin against noise), got {self.cooperative_lean!r}")
        if not (self.passed_sigmas >= 0.0 and self.passed_floor_m >= 0.0
                and 0.0 <= self.flight_path_max_rad < 0.5 * math.pi):
            raise ValueError(f"passed_sigmas and passed_floor_m must be >= 0 (inf: no passed reserve) and "
                             f"flight_path_max_rad in [0, pi/2), got {self.passed_sigmas!r}, {self.passed_floor_m!r}, "
                             f"{self.flight_path_max_rad!r}")
        if not 0.0 <= self.escape_pursuit_rate_radps < math.inf:
            raise ValueError(f"escape_pursuit_rate_radps must be finite and >= 0, "
                             f"got {self.escape_pursuit_rate_radps!r}")
        if not (0.0 <= self.pursuit_rate_radps < math.inf and 0.0 < self.pursuit_window_s < math.inf):
            raise ValueError(f"pursuit_rate_radps must be finite and >= 0 (0: never) and pursuit_window_s finite "
                             f"and > 0, got {self.pursuit_rate_radps!r}, {self.pursuit_window_s!r}")
        if not self.coordination_max_age_s > 0.0:
            raise ValueError(f"coordination_max_age_s must be > 0, got {self.coordination_max_age_s!r}")
        zero = np.zeros((1, 3))
        route_desired_velocity(zero, zero, self.waypoints, len(self.route), 0, zero, self.cruise_speed_mps,
                               self.route_lookahead_m, self.waypoint_acceptance_m, min_leg_m=MIN_LEG_M)
        guidance_commands(zero, zero, 0.0, self.dt_s, self.tau_s, self.roll_max_rad, self.pitch_rate_max_radps,
                          self.heading_deadband_rad, self.path_deadband_rad, roll_rate_max_radps=self.roll_max_rad,
                          heading_hold_speed_mps=HEADING_HOLD_SPEED_MPS)

    @cached_property
    def waypoints(self) -> np.ndarray:
        """``route`` as the ``(W, 3)`` array of the kernels, built once."""
        return np.asarray(self.route, dtype=np.float64).reshape(-1, 3)

    @cached_property
    def kernel_params(self) -> np.ndarray:
        """The parameter block of :func:`avoid_tick`, built once.

        The roll-rate limit is φ_max per second (the guidance law's default).
        """
        return avoid_params(
            cruise_speed_mps=self.cruise_speed_mps, lookahead_s=self.lookahead_s, dt_s=self.dt_s,
            speed_min_mps=self.speed_min_mps, speed_max_mps=self.speed_max_mps, tau_s=self.tau_s,
            roll_max_rad=self.roll_max_rad, roll_rate_max_radps=self.roll_max_rad,
            pitch_rate_max_radps=self.pitch_rate_max_radps, heading_deadband_rad=self.heading_deadband_rad,
            path_deadband_rad=self.path_deadband_rad, heading_hold_speed_mps=HEADING_HOLD_SPEED_MPS,
            route_lookahead_m=self.route_lookahead_m, waypoint_acceptance_m=self.waypoint_acceptance_m,
            min_leg_m=MIN_LEG_M, exit_margin=self.exit_margin, hold_s=self.hold_s,
            rejoin_cross_track_m=self.rejoin_cross_track_m, side_hold_rad=self.side_hold_rad,
            stale_after_s=self.stale_after_s, contingency_hold_s=self.contingency_hold_s,
            fallback=FALLBACKS.index(self.contingency_fallback), core_m=self.core_m, ghost_s=self.ghost_s,
            passed_sigmas=self.passed_sigmas, passed_floor_m=self.passed_floor_m,
            flight_path_max_rad=self.flight_path_max_rad, escape_pursuit_rate_radps=self.escape_pursuit_rate_radps,
            pursuit_rate_radps=self.pursuit_rate_radps, pursuit_window_s=self.pursuit_window_s,
        )


class AvoidanceState(msgspec.Struct, frozen=True, kw_only=True):
    """What the step remembers between ticks; ``leg_start`` is unset until the first state.

    ``side`` is the relative velocity last flown against ``threat`` (the side
    of passage that the special case keeps). ``mode`` is the avoidance mode
    (a contingency leaves it as it was). ``last_stamp_ns`` is the last own
    state stepped on, ``timer_ns`` the last timer tick (-1: none);
    ``safe_velocity`` the command of the last tick with fresh data,
    ``contingency_since_ns`` the start of the current contingency (-1: none)
    and ``alerts`` why it is on. ``basis``: the coordination basis of the
    last tick against a cooperative threat (``Coordination.basis``; empty: none).
    """

    mode: str = COMMAND_MODES[NOMINAL]
    roll_cmd_rad: float = 0.0
    wp_index: int = 0
    leg_start: list[float] = []
    clear_s: float = 0.0
    last_stamp_ns: int = -1
    seq: int = 0
    threat: str = ""
    side: list[float] = []
    timer_ns: int = -1
    safe_velocity: list[float] = []
    contingency_since_ns: int = -1
    alerts: list[str] = []
    basis: str = ""
    ghost: list[float] = []
    """The threat's last estimate (position, velocity, reserve) at ``ghost_stamp_ns`` (-1: none);
    ``ghost_live`` 1 while its track lives, 0 once it is a ghost."""
    ghost_stamp_ns: int = -1
    ghost_live: int = 0
    pursuit: list[float] = []
    """The threat's velocity when its pursuit window started at ``pursuit_stamp_ns`` (-1: none), its turn
    rate toward the UAV over the last full window less its noise (rad/s), and its direction's sigma at the
    window's start (rad)."""
    pursuit_stamp_ns: int = -1


def _assessed_tracks(tracks: Tracks, assessment: ConflictAssessment, floor: int) -> list[tuple[Track, float]]:
    """Every assessed track alerted at ``floor`` or above, with its reserve radius.

    With ``floor`` 0 every track counts, not only those the assessment flags:
    the assessment judges the current velocity, the avoidance the desired one.
    """
    reserve_by_id = {a.track_id: a.reserve_m for a in assessment.assessments if a.alert_level >= floor}
    return [(t, reserve_by_id[t.track_id]) for t in tracks.tracks if t.track_id in reserve_by_id]


def _alerts(stamp: int, own_stamp: int, data_stamp: int, config: AvoidanceConfig) -> list[str]:
    """Why the contingency is on: each input older than ``stale_after_s`` and its age."""
    ages = (("own state", (stamp - own_stamp) * 1e-9), ("tracks/assessment", (stamp - data_stamp) * 1e-9))
    return [f"contingency: {what} {age:.2f} s old (stale after {config.stale_after_s:g} s)"
            for what, age in ages if age > config.stale_after_s]


def step(state: AvoidanceState, own: VehicleState, tracks: Tracks, assessment: ConflictAssessment,
         config: AvoidanceConfig, now_ns: int | None = None, announcements: Mapping[str, Coordination] = {}):
    """One tick: the command for ``own`` given the latest tracks and their assessment.

    ``announcements``: by vehicle, the coordination message of each leader
    (the graph gives that of the tick before; heeded only with ``config.coordinates``).

    ``now_ns`` is a live shell's timer tick while the own state is silent: the
    contingency command at that stamp once ``own`` is older than
    ``stale_after_s``, else ``None`` (nothing to say yet; the state unchanged).
    """
    own_stamp = own.header.stamp_ns
    if now_ns is None:
        stamp = own_stamp
        if 0 <= state.last_stamp_ns and stamp < state.last_stamp_ns:
            raise ValueError("dt_s must be >= 0")
    else:
        if (now_ns - own_stamp) * 1e-9 <= config.stale_after_s or now_ns <= max(state.last_stamp_ns, state.timer_ns):
            return state, None
        stamp = now_ns
    avoiding = state.mode in (COMMAND_MODES[AVOID], COMMAND_MODES[EMERGENCY])
    threats = _assessed_tracks(tracks, assessment, 0 if avoiding else AVOIDANCE_TRIGGERS.index(config.trigger))
    k = len(threats)
    pv = np.array([own.position, own.velocity], dtype=np.float64)
    if k:
        p_tr = np.array([t.position for t, _ in threats], dtype=np.float64)
        v_tr = np.array([t.velocity for t, _ in threats], dtype=np.float64)
        reserves = np.array([r for _, r in threats], dtype=np.float64)
        covariances = np.array([t.covariance for t, _ in threats], dtype=np.float64).reshape(k, 6, 6)
    else:
        p_tr, v_tr, reserves, covariances = _NO_TRACKS, _NO_TRACKS, _NO_RESERVES, _NO_COVARIANCES
    los_sigma, direction_sigma = np.empty(k), np.empty(k)
    states = np.hstack((p_tr, v_tr))
    line_of_sight_sigmas(pv[0], states, covariances, los_sigma)
    turn_sigmas(states, covariances, direction_sigma)
    hint_row = next((row for row, (t, _) in enumerate(threats) if t.track_id == state.threat), -1)
    # The kernel's state, in its F_* and I_* order.
    state_f = np.array([state.roll_cmd_rad, *(state.leg_start or _UNSET3), state.clear_s, *(state.side or _ZERO3),
                        *(state.safe_velocity or _UNSET3), *(state.ghost or _ZERO7), *(state.pursuit or _ZERO5)])
    state_i = np.array([MODE_CODES[state.mode], state.wp_index, max(state.last_stamp_ns, state.timer_ns),
                        state.contingency_since_ns, state.ghost_stamp_ns, state.ghost_live,
                        state.pursuit_stamp_ns], dtype=np.int64)
    data_stamp = min(tracks.header.stamp_ns, assessment.header.stamp_ns)
    out = np.empty(OUT)
    lean = sense = None  # (a non-cooperative vehicle calls the kernel as the Monte Carlo engine does)
    basis = [""] * k
    if config.cooperative_ids:
        lean = np.array([config.cooperative_lean if t.track_id in config.cooperative_ids else 0.0
                         for t, _ in threats], dtype=np.float64)
        if config.coordinates:
            sense, basis = coordination.heed(own, [t for t, _ in threats], announcements,
                                             config.coordination_max_age_s, config.cooperative_ids)
    avoid_tick(stamp, own_stamp, data_stamp, tracks.header.stamp_ns, pv[0], pv[1], p_tr, v_tr, reserves, k,
               hint_row, config.waypoints, len(config.route), config.kernel_params, state_f, state_i, out, lean,
               sense, los_sigma, direction_sigma)

    o, f, i = out.tolist(), state_f.tolist(), state_i.tolist()
    mode = int(o[O_MODE])
    chosen = int(o[O_CHOSEN])
    threat_id = threats[chosen][0].track_id if chosen >= 0 else None
    extra = {} if threat_id is None else {"threat_track_id": threat_id}
    command = AvoidanceCommand(
        header=Header(stamp_ns=stamp, seq=state.seq, source="avoidance"),
        vehicle=own.vehicle, mode=COMMAND_MODES[mode], velocity=o[O_V:O_V + 3],
        roll_cmd_rad=o[O_ROLL], pitch_rate_cmd_radps=o[O_Q], speed_cmd_mps=o[O_SPEED],
        deviation_mps=o[O_DEV], waypoint=o[O_WP:O_WP + 3], answers_crc32=crc32_of(own) if now_ns is None else -1,
        **extra,
    )
    new_state = AvoidanceState(
        mode=COMMAND_MODES[i[I_MODE]], roll_cmd_rad=f[F_ROLL], wp_index=i[I_WP], leg_start=f[F_LEG:F_LEG + 3],
        clear_s=f[F_CLEAR], last_stamp_ns=stamp if now_ns is None else state.last_stamp_ns, seq=state.seq + 1,
        threat=threat_id or state.threat, side=f[F_SIDE:F_SIDE + 3] if chosen >= 0 else state.side,
        timer_ns=state.timer_ns if now_ns is None else stamp,
        safe_velocity=state.safe_velocity if math.isnan(f[F_SAFE]) else f[F_SAFE:F_SAFE + 3],
        contingency_since_ns=i[I_SINCE],
        ghost=f[F_GHOST:F_GHOST + 7] if i[I_GHOST] >= 0 else [], ghost_stamp_ns=i[I_GHOST], ghost_live=i[I_GHOST_LIVE],
        pursuit=f[F_PURSUIT:F_PURSUIT + 5] if i[I_PURSUIT] >= 0 else [], pursuit_stamp_ns=i[I_PURSUIT],
        alerts=_alerts(stamp, own_stamp, data_stamp, config) if mode == CONTINGENCY else [],
        basis=basis[chosen] if chosen >= 0 else "",
    )
    return new_state, command


def announce(state: AvoidanceState, command: AvoidanceCommand, own: VehicleState, tracks: Tracks,
             config: AvoidanceConfig) -> Coordination | None:
    """The coordination message of the tick that gave ``state`` and ``command`` (a vehicle that ``coordinates``
    only, else None): while ``avoid`` steers against a cooperative UAV the side it takes, else ``"clear"``.
    Its ``seq`` is the command's."""
    if not config.coordinates:
        return None
    threat = None
    if command.mode == COMMAND_MODES[AVOID] and state.basis:
        threat = next(t for t in tracks.tracks if t.track_id == command.threat_track_id)
    return coordination.announcement(own, threat, command.velocity, state.basis, command.header.seq)
