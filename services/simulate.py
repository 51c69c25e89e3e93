"""`aca simulate`: the closed loop flown in-process, message for message.

Each tick the sim publishes every truth state; for each equipped vehicle the
other vehicles' truths stand in for perception and estimation (perfect
tracks, zero covariance), the conflict step assesses them and the avoidance
step commands; the sim answers the commands at the next tick. The same pure
steps run as separate processes over Zenoh in the distributed stack.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from schemas import AvoidanceCommand, ConflictAssessment, Header, Scenario, Track, Tracks, VehicleState
from services.avoidance import step as avoidance
from services.conflict import step as conflict
from services.sim import step as sim

ZERO_COVARIANCE = [0.0] * 36


def truth_tracks(own: VehicleState, truths: list[VehicleState]) -> Tracks:
    """Perfect perception: every other vehicle as a confirmed track of zero covariance."""
    return Tracks(
        header=Header(stamp_ns=own.header.stamp_ns, seq=own.header.seq, source="truth"),
        vehicle=own.vehicle,
        tracks=[
            Track(track_id=t.vehicle, status="confirmed", position=t.position, velocity=t.velocity,
                  covariance=ZERO_COVARIANCE)
            for t in truths if t.vehicle != own.vehicle
        ],
    )


@dataclass
class Flight:
    """Every message of a run, in publication order per kind."""

    scenario: Scenario
    truths: list[VehicleState] = field(default_factory=list)
    assessments: list[ConflictAssessment] = field(default_factory=list)
    commands: list[AvoidanceCommand] = field(default_factory=list)


def fly(scenario: Scenario) -> Flight:
    """Fly ``scenario`` to its end; deterministic: the same scenario gives the same messages."""
    sim_cfg = sim.SimConfig.from_scenario(scenario)
    conflict_cfg = conflict.ConflictConfig.from_scenario(scenario)
    equipped = [v.id for v in scenario.vehicles if v.equipped]
    avoid_cfg = {vid: avoidance.AvoidanceConfig.from_scenario(scenario, vid) for vid in equipped}
    avoid_state = {vid: avoidance.AvoidanceState() for vid in equipped}
    conflict_state = {vid: conflict.ConflictState() for vid in equipped}

    flight = Flight(scenario)
    state, truths = sim.init(scenario, sim_cfg)
    ticks = round(scenario.duration_s / scenario.dt_s)
    for tick in range(ticks + 1):
        flight.truths.extend(truths)
        if tick == ticks:
            break
        by_id = {t.vehicle: t for t in truths}
        commands = {}
        for vid in equipped:
            own = by_id[vid]
            tracks = truth_tracks(own, truths)
            conflict_state[vid], assessment = conflict.step(conflict_state[vid], own, tracks, conflict_cfg)
            avoid_state[vid], command = avoidance.step(avoid_state[vid], own, tracks, assessment, avoid_cfg[vid])
            flight.assessments.append(assessment)
            flight.commands.append(command)
            commands[vid] = command
        state, truths = sim.step(state, commands, sim_cfg)
    return flight
