"""World simulator core: every vehicle's truth, advanced one tick at a time.

Pure: ``init(scenario) -> (state, truths)`` then
``step(state, commands, config) -> (state, truths)``. Equipped vehicles
answer their avoidance commands through the point-mass model; the
non-cooperative ones fly straight at their initial velocity. Time is the
tick count times ``dt`` in integer nanoseconds, never the wall clock.
"""

from __future__ import annotations

import math

import msgspec
import numpy as np

from schemas import AvoidanceCommand, Header, Scenario, VehicleState
from services.kernels.angles import heading_flight_path, velocity_from
from services.kernels.dynamics import point_mass_step, straight_step


class SimConfig(msgspec.Struct, frozen=True, kw_only=True):
    """Vehicle ids in scenario order, which are equipped, and the model limits (SI)."""

    vehicles: list[str]
    equipped: list[bool]
    dt_ns: int
    roll_tau_s: float
    speed_tau_s: float
    roll_max_rad: float
    flight_path_max_rad: float
    speed_min_mps: float
    speed_max_mps: float

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> "SimConfig":
        lim = scenario.limits
        return cls(
            vehicles=[v.id for v in scenario.vehicles],
            equipped=[v.equipped for v in scenario.vehicles],
            dt_ns=round(scenario.dt_s * 1e9),
            roll_tau_s=lim.roll_tau_s,
            speed_tau_s=lim.speed_tau_s,
            roll_max_rad=math.radians(lim.roll_max_deg),
            flight_path_max_rad=math.radians(lim.flight_path_max_deg),
            speed_min_mps=lim.speed_min_mps,
            speed_max_mps=lim.speed_max_mps,
        )


class SimState(msgspec.Struct, frozen=True, kw_only=True):
    """Tick and the arrays of every vehicle (rows in scenario order).

    ``speed``/``heading``/``gamma``/``roll`` describe the point-mass state of
    the equipped rows; unequipped rows keep their constant ``velocity``.
    """

    tick: int
    position: np.ndarray
    velocity: np.ndarray
    speed: np.ndarray
    heading: np.ndarray
    gamma: np.ndarray
    roll: np.ndarray


def _truths(state: SimState, config: SimConfig) -> list[VehicleState]:
    stamp = state.tick * config.dt_ns
    return [
        VehicleState(
            header=Header(stamp_ns=stamp, seq=state.tick, source="sim"),
            vehicle=vid,
            position=state.position[k].tolist(),
            velocity=state.velocity[k].tolist(),
            speed_mps=float(np.linalg.norm(state.velocity[k])),
            heading_rad=float(state.heading[k]),
            flight_path_rad=float(state.gamma[k]),
            roll_rad=float(state.roll[k]),
            equipped=config.equipped[k],
        )
        for k, vid in enumerate(config.vehicles)
    ]


def init(scenario: Scenario, config: SimConfig):
    """The state at tick 0 and its truth messages."""
    position = np.array([v.position for v in scenario.vehicles], dtype=np.float64)
    velocity = np.array([v.velocity for v in scenario.vehicles], dtype=np.float64)
    heading, gamma = heading_flight_path(velocity)
    state = SimState(
        tick=0, position=position, velocity=velocity, speed=np.linalg.norm(velocity, axis=1),
        heading=heading, gamma=gamma, roll=np.zeros(len(position)),
    )
    return state, _truths(state, config)


def step(state: SimState, commands: dict[str, AvoidanceCommand], config: SimConfig):
    """Advance one tick. An equipped vehicle without a command holds wings level, pitch and speed."""
    dt = config.dt_ns * 1e-9
    eq = np.array(config.equipped, dtype=bool)
    position, velocity = state.position.copy(), state.velocity.copy()
    speed, heading, gamma, roll = state.speed.copy(), state.heading.copy(), state.gamma.copy(), state.roll.copy()
    free = ~eq
    if free.any():
        position[free] = straight_step(state.position[free], state.velocity[free], dt)
    if eq.any():
        idx = np.flatnonzero(eq)
        roll_cmd = np.zeros(idx.size)
        q_cmd = np.zeros(idx.size)
        v_cmd = state.speed[idx].copy()
        for j, k in enumerate(idx):
            cmd = commands.get(config.vehicles[k])
            if cmd is not None:
                roll_cmd[j], q_cmd[j], v_cmd[j] = cmd.roll_cmd_rad, cmd.pitch_rate_cmd_radps, cmd.speed_cmd_mps
        pm = point_mass_step(
            state.position[idx], state.speed[idx], state.heading[idx], state.gamma[idx], state.roll[idx],
            roll_cmd, q_cmd, v_cmd, dt, config.roll_tau_s, config.speed_tau_s, config.roll_max_rad,
            config.flight_path_max_rad, config.speed_min_mps, config.speed_max_mps,
        )
        position[idx], speed[idx], heading[idx] = pm.position, pm.speed_mps, pm.heading_rad
        gamma[idx], roll[idx] = pm.flight_path_rad, pm.roll_rad
        velocity[idx] = velocity_from(pm.speed_mps, pm.heading_rad, pm.flight_path_rad)
    new = SimState(tick=state.tick + 1, position=position, velocity=velocity, speed=speed,
                   heading=heading, gamma=gamma, roll=roll)
    return new, _truths(new, config)
