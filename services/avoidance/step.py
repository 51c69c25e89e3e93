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

With several tracks the most urgent is resolved (emergency first, then the
earliest reserve entry); the union of all cones is the multi-intruder issue.
"""

from __future__ import annotations

import math

import msgspec
import numpy as np

from schemas import AvoidanceCommand, ConflictAssessment, Header, Scenario, Tracks, VehicleState
from services.kernels.guidance import guidance_commands
from services.kernels.resolution import MODE_EMERGENCY, MODE_NONE, detect_and_resolve
from services.kernels.route import planned_path, route_desired_velocity

NOMINAL, AVOID, EMERGENCY, RETURN = "nominal", "avoid", "emergency", "return"


class AvoidanceConfig(msgspec.Struct, frozen=True, kw_only=True):
    """Everything the step needs about one equipped vehicle, in SI units."""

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


def _assessed_tracks(tracks: Tracks, assessment: ConflictAssessment):
    """Positions, velocities, reserves and ids of every assessed track.

    Every track counts, not only those the assessment flags: the assessment
    judges the current velocity, the avoidance the desired one.
    """
    reserve_by_id = {a.track_id: a.reserve_m for a in assessment.assessments}
    rows = [t for t in tracks.tracks if t.track_id in reserve_by_id]
    if not rows:
        return None
    return (np.array([t.position for t in rows]), np.array([t.velocity for t in rows]),
            np.array([reserve_by_id[t.track_id] for t in rows]), [t.track_id for t in rows])


def _most_urgent(det, res, distance):
    """Index of the row to fly: an emergency (nearest first), else the earliest reserve entry."""
    mode = res.mode
    emergency = np.flatnonzero(mode == MODE_EMERGENCY)
    if emergency.size:
        return int(emergency[np.argmin(distance[emergency])])
    active = np.flatnonzero(mode != MODE_NONE)
    if active.size:
        return int(active[np.argmin(det.t_in_s[active])])
    return None


def step(state: AvoidanceState, own: VehicleState, tracks: Tracks, assessment: ConflictAssessment,
         config: AvoidanceConfig):
    """One tick: the command for ``own`` given the latest tracks and their assessment."""
    stamp = own.header.stamp_ns
    dt = config.dt_s if state.last_stamp_ns < 0 else (stamp - state.last_stamp_ns) * 1e-9
    p = np.asarray(own.position, dtype=np.float64)
    v = np.asarray(own.velocity, dtype=np.float64)
    leg_start = state.leg_start or own.position
    wps = np.asarray(config.route, dtype=np.float64).reshape(1, -1, 3)
    route = route_desired_velocity(
        p, v, wps, np.array([wps.shape[1]]), np.array([state.wp_index]), np.asarray(leg_start, dtype=np.float64),
        config.cruise_speed_mps, config.route_lookahead_m, config.waypoint_acceptance_m,
    )
    v_d = route.v_desired[0]
    v_cmd, threat_id, mode, clear_s = v_d, None, state.mode, 0.0
    side_flown = state.side

    threats = _assessed_tracks(tracks, assessment)
    chosen = None
    if threats is not None:
        p_i, v_i, reserve, ids = threats
        distance = np.linalg.norm(p_i - p, axis=1)
        if state.mode in (AVOID, EMERGENCY):
            reserve = np.maximum(reserve, np.minimum(reserve * (1.0 + config.exit_margin), distance))
        n = len(ids)
        side = np.zeros((n, 3))
        if state.threat in ids:
            side[ids.index(state.threat)] = state.side
        det, res = detect_and_resolve(
            np.broadcast_to(p, (n, 3)), np.broadcast_to(v_d, (n, 3)), p_i, v_i, reserve,
            config.lookahead_s, reserve, np.inf, config.speed_min_mps, config.speed_max_mps,
            special_tol_rad=config.side_hold_rad, side_hint=side,
        )
        chosen = _most_urgent(det, res, distance)
        if chosen is not None:
            v_cmd, threat_id = res.velocity[chosen].copy(), ids[chosen]
            mode = EMERGENCY if res.mode[chosen] == MODE_EMERGENCY else AVOID
            side_flown = [float(c) for c in v_cmd - v_i[chosen]]
    if chosen is None:
        if state.mode in (AVOID, EMERGENCY):
            clear_s = state.clear_s + dt
            mode = RETURN if clear_s >= config.hold_s else AVOID
        if mode in (RETURN, NOMINAL) and route.cross_track_m[0] < config.rejoin_cross_track_m:
            mode = NOMINAL

    cmd = guidance_commands(
        v, v_cmd, state.roll_cmd_rad, dt, config.tau_s, config.roll_max_rad, config.pitch_rate_max_radps,
        config.heading_deadband_rad, config.path_deadband_rad,
    )
    roll, q, speed_cmd = float(cmd.roll_cmd_rad[0]), float(cmd.pitch_rate_cmd_radps[0]), float(cmd.speed_cmd_mps[0])
    speed_cmd = min(max(speed_cmd, config.speed_min_mps), config.speed_max_mps)
    lead_s = config.route_lookahead_m / max(float(np.linalg.norm(v_cmd)), 1.0)
    extra = {} if threat_id is None else {"threat_track_id": threat_id}
    out = AvoidanceCommand(
        header=Header(stamp_ns=stamp, seq=state.seq, source="avoidance"),
        vehicle=own.vehicle, mode=mode, velocity=[float(c) for c in v_cmd],
        roll_cmd_rad=roll, pitch_rate_cmd_radps=q, speed_cmd_mps=speed_cmd,
        deviation_mps=float(np.linalg.norm(v_cmd - v_d)),
        waypoint=[float(c) for c in p + v_cmd * lead_s], **extra,
    )
    new_state = AvoidanceState(
        mode=mode, roll_cmd_rad=roll, wp_index=int(route.wp_index[0]),
        leg_start=[float(c) for c in route.leg_start[0]], clear_s=clear_s, last_stamp_ns=stamp,
        seq=state.seq + 1, threat=threat_id or state.threat, side=side_flown,
    )
    return new_state, out
