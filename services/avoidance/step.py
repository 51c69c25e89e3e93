"""Avoidance decision service core: resolution, mode machine and guidance law.

Pure: ``step(state, own, tracks, assessment, config) -> (state, AvoidanceCommand)``,
one command for every own-state message (every tick).

Modes (Figure 1 of the paper: anticollision guidance, emergency, pre-planned
route tracking, and back to the route):

- ``nominal``: fly the route (carrot chasing on the current leg).
- ``avoid``: the desired velocity enters a reserve sphere within the
  look-ahead; fly the minimum-deviation tangent velocity (eq. 25 with the
  exact speed limits).
- ``emergency``: already inside a reserve sphere; fly straight away from the
  intruder at full speed until outside, then tangent again.
- ``return``: the conflict is over; fly the route law, which converges back
  on the leg, until the cross-track error is below ``rejoin_cross_track_m``.

Hysteresis, so the mode and the command do not chatter at the cone boundary:
once avoiding, each reserve is inflated by ``exit_margin`` (never beyond the
current distance), and ``avoid`` is left for ``return`` only after the
desired velocity has stayed clear of every inflated reserve for ``hold_s``.

With several tracks the most urgent (emergency first, then the earliest
reserve entry) is resolved and names the threat; if that velocity would
enter another track's reserve within the look-ahead, the command is the
minimum-deviation velocity outside the union of all the cones instead
(``kernels.multi``), so one track alone always gets its single-cone answer.
"""

from __future__ import annotations

import math
from functools import cached_property

import msgspec
import numpy as np

from schemas import AvoidanceCommand, ConflictAssessment, Header, Scenario, Track, Tracks, VehicleState
from services.kernels.geometry import detect_row
from services.kernels.multi import many_row
from services.kernels.guidance import guidance_commands, guidance_row
from services.kernels.resolution import MODE_EMERGENCY, MODE_NONE, resolve_row
from services.kernels.route import planned_path, route_desired_velocity

NOMINAL, AVOID, EMERGENCY, RETURN = "nominal", "avoid", "emergency", "return"
HEADING_HOLD_SPEED_MPS = 1e-6
"""Horizontal speed below which the guidance law holds the heading (its default)."""


class AvoidanceConfig(msgspec.Struct, frozen=True, kw_only=True, dict=True):
    """Everything the step needs about one equipped vehicle, in SI units.

    The constant parameters are checked once, at construction, by a dry run
    of the kernels' public wrappers; the step then calls the kernels' row
    functions, which do not check again (about 5 us per wrapper per tick).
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
        )

    def __post_init__(self) -> None:
        zero = np.zeros((1, 3))
        route_desired_velocity(zero, zero, self.waypoints, len(self.route), 0, zero, self.cruise_speed_mps,
                               self.route_lookahead_m, self.waypoint_acceptance_m)
        tau, roll_max, roll_rate_max, q_max, heading_db, path_db, hold = self.guidance_params
        guidance_commands(zero, zero, 0.0, self.dt_s, tau, roll_max, q_max, heading_db, path_db,
                          roll_rate_max_radps=roll_rate_max, heading_hold_speed_mps=hold)

    @cached_property
    def waypoints(self) -> np.ndarray:
        """``route`` as the ``(1, W, 3)`` array of the route kernel, built once."""
        return np.asarray(self.route, dtype=np.float64).reshape(1, -1, 3)

    @cached_property
    def guidance_params(self) -> tuple[float, ...]:
        """The constant arguments of :func:`guidance_row` after ``dt``, in its order.

        The roll-rate limit is φ_max per second (the guidance law's default).
        """
        return (self.tau_s, self.roll_max_rad, self.roll_max_rad, self.pitch_rate_max_radps,
                self.heading_deadband_rad, self.path_deadband_rad, HEADING_HOLD_SPEED_MPS)


class AvoidanceState(msgspec.Struct, frozen=True, kw_only=True):
    """What the step remembers between ticks; ``leg_start`` is unset until the first state.

    ``side`` is the relative velocity last flown against ``threat`` (the side
    of passage that the special case keeps).
    """

    mode: str = NOMINAL
    roll_cmd_rad: float = 0.0
    wp_index: int = 0
    leg_start: list[float] = []
    clear_s: float = 0.0
    last_stamp_ns: int = -1
    seq: int = 0
    threat: str = ""
    side: list[float] = []


def _assessed_tracks(tracks: Tracks, assessment: ConflictAssessment) -> list[tuple[Track, float]]:
    """Every assessed track with its reserve radius.

    Every track counts, not only those the assessment flags: the assessment
    judges the current velocity, the avoidance the desired one.
    """
    reserve_by_id = {a.track_id: a.reserve_m for a in assessment.assessments}
    return [(t, reserve_by_id[t.track_id]) for t in tracks.tracks if t.track_id in reserve_by_id]


def _norm(x: float, y: float, z: float) -> float:
    return math.sqrt(x * x + y * y + z * z)


def _resolutions(state: AvoidanceState, p: list[float], v_d: list[float], threats, config: AvoidanceConfig):
    """``(mode, distance, t_in, velocity)`` of every threat, resolved on the desired velocity ``v_d``.

    Row kernels, one call per threat: a vehicle sees a handful of tracks, and
    the batch wrappers' array handling would cost more than the geometry.
    Once avoiding, each reserve is inflated by ``exit_margin`` (never beyond
    the current distance): the hysteresis.
    """
    hint_row = next((k for k, (t, _) in enumerate(threats) if t.track_id == state.threat), -1)
    inflate = state.mode in (AVOID, EMERGENCY)
    rows = []
    for k, (track, reserve) in enumerate(threats):
        (pix, piy, piz), (vix, viy, viz) = track.position, track.velocity
        rx, ry, rz = pix - p[0], piy - p[1], piz - p[2]
        distance = _norm(rx, ry, rz)  # as the kernels compute it, bit for bit
        if inflate:
            reserve = max(reserve, min(reserve * (1.0 + config.exit_margin), distance))
        t_in = detect_row(rx, ry, rz, v_d[0] - vix, v_d[1] - viy, v_d[2] - viz,
                          reserve, config.lookahead_s, math.inf)[3]
        side = state.side if k == hint_row else (0.0, 0.0, 0.0)
        mode, vx, vy, vz = resolve_row(
            p[0], p[1], p[2], v_d[0], v_d[1], v_d[2], pix, piy, piz, vix, viy, viz, reserve,
            config.lookahead_s, config.speed_min_mps, config.speed_max_mps, config.side_hold_rad, *side,
        )
        rows.append((mode, distance, t_in, [vx, vy, vz], reserve))
    return rows


def _conflict_free(v: list[float], p: list[float], threats, rows, config: AvoidanceConfig) -> bool:
    """``v`` enters no track's reserve within the look-ahead (the reserves of ``rows``)."""
    for (track, _), row in zip(threats, rows):
        (pix, piy, piz), (vix, viy, viz) = track.position, track.velocity
        if detect_row(pix - p[0], piy - p[1], piz - p[2], v[0] - vix, v[1] - viy, v[2] - viz,
                      row[4], config.lookahead_s, math.inf)[0]:
            return False
    return True


def _union(p: list[float], v_d: list[float], threats, rows, config: AvoidanceConfig) -> tuple[int, list[float]]:
    """The minimum-deviation velocity outside every track's cone at once (``kernels.multi``).

    The same reserves as the single resolutions, hysteresis included.
    """
    k = len(threats)
    out_v, active = np.empty(3), np.zeros(k, np.bool_)
    mode = many_row(np.array(p, dtype=np.float64), np.array(v_d, dtype=np.float64),
                    np.array([t.position for t, _ in threats]), np.array([t.velocity for t, _ in threats]),
                    np.array([row[4] for row in rows]), k, config.lookahead_s, config.speed_min_mps,
                    config.speed_max_mps, config.side_hold_rad, out_v, active)
    return int(mode), out_v.tolist()


def _most_urgent(rows) -> int | None:
    """Index of the row to fly: an emergency (nearest first), else the earliest reserve entry; ties to the first."""
    emergency = [k for k, row in enumerate(rows) if row[0] == MODE_EMERGENCY]
    if emergency:
        return min(emergency, key=lambda k: rows[k][1])
    active = [k for k, row in enumerate(rows) if row[0] != MODE_NONE]
    if active:
        return min(active, key=lambda k: rows[k][2])
    return None


def step(state: AvoidanceState, own: VehicleState, tracks: Tracks, assessment: ConflictAssessment,
         config: AvoidanceConfig):
    """One tick: the command for ``own`` given the latest tracks and their assessment."""
    stamp = own.header.stamp_ns
    dt = config.dt_s if state.last_stamp_ns < 0 else (stamp - state.last_stamp_ns) * 1e-9
    if not dt >= 0.0:  # the one guidance parameter that is not constant
        raise ValueError("dt_s must be >= 0")
    p, v = own.position, own.velocity
    pv = np.array([p, v, state.leg_start or p], dtype=np.float64)
    route = route_desired_velocity(
        pv[0:1], pv[1:2], config.waypoints, len(config.route), state.wp_index, pv[2:3],
        config.cruise_speed_mps, config.route_lookahead_m, config.waypoint_acceptance_m,
    )
    v_d = route.v_desired[0].tolist()
    v_cmd, threat_id, mode, clear_s = v_d, None, state.mode, 0.0
    side_flown = state.side

    threats = _assessed_tracks(tracks, assessment)
    rows = _resolutions(state, p, v_d, threats, config)
    chosen = _most_urgent(rows)
    if chosen is not None:
        res_mode, v_cmd = rows[chosen][0], rows[chosen][3]
        if len(rows) > 1 and res_mode != MODE_EMERGENCY and not _conflict_free(v_cmd, p, threats, rows, config):
            res_mode, v_cmd = _union(p, v_d, threats, rows, config)
        threat = threats[chosen][0]
        threat_id = threat.track_id
        mode = EMERGENCY if res_mode == MODE_EMERGENCY else AVOID
        side_flown = [c - ci for c, ci in zip(v_cmd, threat.velocity)]
    else:
        if state.mode in (AVOID, EMERGENCY):
            clear_s = state.clear_s + dt
            mode = RETURN if clear_s >= config.hold_s else AVOID
        if mode in (RETURN, NOMINAL) and route.cross_track_m[0] < config.rejoin_cross_track_m:
            mode = NOMINAL

    roll, q, speed_cmd = guidance_row(*v, *v_cmd, state.roll_cmd_rad, dt, *config.guidance_params)
    speed_cmd = min(max(speed_cmd, config.speed_min_mps), config.speed_max_mps)
    lead_s = config.route_lookahead_m / max(_norm(*v_cmd), 1.0)
    extra = {} if threat_id is None else {"threat_track_id": threat_id}
    out = AvoidanceCommand(
        header=Header(stamp_ns=stamp, seq=state.seq, source="avoidance"),
        vehicle=own.vehicle, mode=mode, velocity=list(v_cmd),
        roll_cmd_rad=roll, pitch_rate_cmd_radps=q, speed_cmd_mps=speed_cmd,
        deviation_mps=_norm(*(c - d for c, d in zip(v_cmd, v_d))),
        waypoint=[pi + c * lead_s for pi, c in zip(p, v_cmd)], **extra,
    )
    new_state = AvoidanceState(
        mode=mode, roll_cmd_rad=roll, wp_index=int(route.wp_index[0]),
        leg_start=route.leg_start[0].tolist(), clear_s=clear_s, last_stamp_ns=stamp,
        seq=state.seq + 1, threat=threat_id or state.threat, side=side_flown,
    )
    return new_state, out
