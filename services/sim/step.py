"""World simulator core: every vehicle's truth, advanced one tick at a time.

Pure: ``init(scenario) -> (state, truths)`` then
``step(state, commands, config) -> (state, truths)``. Equipped vehicles
answer their avoidance commands through the point-mass model, or, with
``dynamics = "jsbsim"``, through JSBSim (and each truth says which
command it flew: ``command_crc32``); the
non-cooperative ones fly straight at their initial velocity except during
their manoeuvres (``services.kernels.manoeuvre``, exact), a pursuit
steering toward the first equipped vehicle's truth of the tick. Time is the tick
count times ``dt`` in integer nanoseconds, never the wall clock.

The one exception to purity is honest about itself: a JSBSim vehicle's
flight model is C++ state, which no msgspec value can hold, so the state
carries a handle to it (:class:`services.sim.jsbsim_fdm.JsbsimVehicle`)
that every later state shares. Such a state is stepped once (the handle
refuses any other tick); the run stays deterministic (the same commands
fly the same truths, bit for bit), and replay starts from the recorded
truths, so it never needs the handle.
"""

from __future__ import annotations

import math
from functools import cached_property

import msgspec
import numpy as np

from uav_aca.schemas import AvoidanceCommand, Header, Scenario, VehicleState, crc32_of
from uav_aca.services.kernels.angles import heading_flight_path, heading_flight_path_row, velocity_from_row
from uav_aca.services.kernels.dynamics import point_mass_row, point_mass_step
from uav_aca.services.kernels.manoeuvre import intruder_step, manoeuvre_tables
from uav_aca.services.sim.jsbsim_fdm import JsbsimVehicle

MIN_TURN_SPEED_MPS = 0.1
"""Guard of V cos γ in the point-mass turn rate (the model's default)."""


class SimConfig(msgspec.Struct, frozen=True, kw_only=True, dict=True):
    """Vehicle ids in scenario order, which are equipped, the model limits (SI) and the manoeuvres.

    ``dynamics`` holds each vehicle's flight model (``VehicleSpec.dynamics``;
    empty: every one the point mass). ``manoeuvres`` holds, per vehicle in scenario order (or empty: none at
    all), rows ``[start_s, duration_s, turn_rate_radps, vertical_accel_mps2,
    along_track_accel_mps2, pursue_rate_radps]``.

    The limits are checked once, at construction, by a dry run of the
    public :func:`point_mass_step`; the step then calls its row function
    per equipped vehicle, which does not check again.
    """

    vehicles: list[str]
    equipped: list[bool]
    dt_ns: int
    roll_tau_s: float
    speed_tau_s: float
    roll_max_rad: float
    flight_path_max_rad: float
    speed_min_mps: float
    speed_max_mps: float
    manoeuvres: list[list[list[float]]] = []
    dynamics: list[str] = []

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
            manoeuvres=[
                [[m.start_s, m.duration_s, math.radians(m.turn_rate_dps), m.vertical_accel_mps2,
                  m.along_track_accel_mps2, math.radians(m.pursue_turn_rate_dps)] for m in v.manoeuvres]
                for v in scenario.vehicles
            ] if any(v.manoeuvres for v in scenario.vehicles) else [],
            dynamics=[v.dynamics for v in scenario.vehicles] if any(v.dynamics != "point_mass"
                                                                     for v in scenario.vehicles) else [],
        )

    def __post_init__(self) -> None:
        if self.manoeuvres:
            if len(self.manoeuvres) != len(self.vehicles):
                raise ValueError(f"manoeuvres: expected one list per vehicle ({len(self.vehicles)}), "
                                 f"got {len(self.manoeuvres)}")
            if any(self.manoeuvres[k] for k in self.equipped_rows):
                raise ValueError("manoeuvres: only non-cooperative vehicles manoeuvre")
            if not self.equipped_rows and any(len(row) > 5 and row[5] > 0.0 for rows in self.manoeuvres for row in rows):
                raise ValueError("manoeuvres: a pursuit needs an equipped vehicle to pursue")
        if self.dynamics:
            if len(self.dynamics) != len(self.vehicles):
                raise ValueError(f"dynamics: expected one per vehicle ({len(self.vehicles)}), got {len(self.dynamics)}")
            if any(d != "point_mass" for d, e in zip(self.dynamics, self.equipped) if not e):
                raise ValueError("dynamics: only equipped vehicles fly a flight model")
        self.intruder_manoeuvres  # noqa: B018 -- builds and checks the tables once
        point_mass_step(np.zeros((1, 3)), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, *self.model_params[:-1],
                        min_turn_speed_mps=self.model_params[-1])

    @cached_property
    def model_params(self) -> tuple[float, ...]:
        """The constant arguments of :func:`point_mass_row` from ``dt``, in its order."""
        return (self.dt_ns * 1e-9, self.roll_tau_s, self.speed_tau_s, self.roll_max_rad, self.flight_path_max_rad,
                self.speed_min_mps, self.speed_max_mps, MIN_TURN_SPEED_MPS)

    @cached_property
    def equipped_rows(self) -> list[int]:
        return [k for k, e in enumerate(self.equipped) if e]

    @cached_property
    def jsbsim_rows(self) -> list[int]:
        return [k for k, d in enumerate(self.dynamics) if d == "jsbsim"]

    @cached_property
    def free_rows(self) -> np.ndarray:
        """Rows of the non-cooperative vehicles, an index array."""
        return np.flatnonzero(~np.array(self.equipped, dtype=bool))

    @cached_property
    def intruder_manoeuvres(self) -> tuple[np.ndarray, np.ndarray]:
        """``(table, offsets)`` of :func:`manoeuvre_tables` over the non-cooperative rows, in their order."""
        rows = self.manoeuvres or [[] for _ in self.vehicles]
        return manoeuvre_tables(rows[k] for k in self.free_rows.tolist())


class SimState(msgspec.Struct, frozen=True, kw_only=True):
    """Tick and the arrays of every vehicle (rows in scenario order).

    ``speed``/``heading``/``gamma``/``roll`` describe the point-mass state of
    the equipped rows (a JSBSim row: its ENU velocity's and its bank); unequipped rows have the speed, heading and flight-path
    angle of their ``velocity`` and zero roll.
    """

    tick: int
    position: np.ndarray
    velocity: np.ndarray
    speed: np.ndarray
    heading: np.ndarray
    gamma: np.ndarray
    roll: np.ndarray
    sent_crc32: list[int] = []
    """``crc32_of`` each truth sent at this tick, in scenario order."""
    fdm: dict[int, JsbsimVehicle] = {}
    """The JSBSim vehicles by row, shared by every state of the run (see the module docstring)."""


def own_truth_crc32(state: SimState, config: SimConfig, vehicle: str) -> int:
    """``crc32_of`` the truth of ``vehicle`` the sim sent at ``state``'s tick: what a command for the tick
    must answer (``AvoidanceCommand.answers_crc32``)."""
    return state.sent_crc32[config.vehicles.index(vehicle)]


def _sent(state: SimState, truths: list[VehicleState]) -> tuple[SimState, list[VehicleState]]:
    """``state`` knowing the identity of the truths it sends."""
    return msgspec.structs.replace(state, sent_crc32=[crc32_of(t) for t in truths]), truths


def _place(position, velocity, speed, heading, gamma, roll, k: int, flown) -> None:
    """Row ``k`` of the arrays (lists for the angles) from a flight model's ENU position, velocity and bank."""
    p, v, phi = flown
    position[k], velocity[k] = p, v
    speed[k] = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    heading[k], gamma[k] = heading_flight_path_row(*v)
    roll[k] = phi


def _truths(state: SimState, config: SimConfig, flown: dict[str, int] | None = None) -> list[VehicleState]:
    stamp = state.tick * config.dt_ns
    flown = flown or {}
    position, velocity = state.position.tolist(), state.velocity.tolist()
    heading, gamma, roll = state.heading.tolist(), state.gamma.tolist(), state.roll.tolist()
    return [
        VehicleState(
            header=Header(stamp_ns=stamp, seq=state.tick, source="sim"),
            vehicle=vid,
            position=position[k],
            velocity=velocity[k],
            speed_mps=math.sqrt(velocity[k][0] ** 2 + velocity[k][1] ** 2 + velocity[k][2] ** 2),
            heading_rad=heading[k],
            flight_path_rad=gamma[k],
            roll_rad=roll[k],
            equipped=config.equipped[k],
            command_crc32=flown.get(vid, -1),
        )
        for k, vid in enumerate(config.vehicles)
    ]


def init(scenario: Scenario, config: SimConfig):
    """The state at tick 0 and its truth messages."""
    position = np.array([v.position for v in scenario.vehicles], dtype=np.float64)
    velocity = np.array([v.velocity for v in scenario.vehicles], dtype=np.float64)
    heading, gamma = heading_flight_path(velocity)
    speed, roll = np.linalg.norm(velocity, axis=1), np.zeros(len(position))
    origin = scenario.origin or None
    fdm = {k: JsbsimVehicle(position[k].tolist(), velocity[k].tolist(), scenario.limits, scenario.dt_s, origin)
           for k in config.jsbsim_rows}
    for k, vehicle in fdm.items():  # the truth is the trimmed aircraft's, within mm of the file's
        _place(position, velocity, speed, heading, gamma, roll, k, vehicle.state())
    state = SimState(tick=0, position=position, velocity=velocity, speed=speed, heading=heading, gamma=gamma,
                     roll=roll, fdm=fdm)
    return _sent(state, _truths(state, config))


def step(state: SimState, commands: dict[str, AvoidanceCommand], config: SimConfig):
    """Advance one tick. An equipped vehicle without a command holds wings level, pitch and speed.

    Equipped vehicles go one by one through the point-mass row function
    (a few per scenario: batch arrays would cost more than the model), or
    their JSBSim aircraft.
    """
    position = state.position.copy()
    velocity = state.velocity.copy()
    speed, heading, gamma, roll = state.speed, state.heading, state.gamma, state.roll
    free = config.free_rows
    if free.size:
        table, offsets = config.intruder_manoeuvres
        own = config.equipped_rows[0] if config.equipped_rows else None
        pursued = (state.position[own], state.velocity[own]) if own is not None else (np.zeros(3), np.zeros(3))
        position[free], velocity[free] = intruder_step(state.position[free], state.velocity[free], state.tick,
                                                       config.dt_ns, table, offsets, *pursued)
        if table.shape[0]:
            speed, heading, gamma = speed.copy(), heading.copy(), gamma.copy()
            speed[free] = np.linalg.norm(velocity[free], axis=1)
            heading[free], gamma[free] = heading_flight_path(velocity[free])
    speed, heading = speed.tolist(), heading.tolist()
    gamma, roll = gamma.tolist(), roll.tolist()
    for k in config.equipped_rows:
        cmd = commands.get(config.vehicles[k])
        if k in state.fdm:
            flown = state.fdm[k].fly(state.tick, None if cmd is None else (
                float(cmd.roll_cmd_rad), float(cmd.pitch_rate_cmd_radps), float(cmd.speed_cmd_mps)))
            _place(position, velocity, speed, heading, gamma, roll, k, flown)
            continue
        if cmd is None:
            roll_cmd, q_cmd, v_cmd = 0.0, 0.0, speed[k]
        else:
            roll_cmd, q_cmd, v_cmd = cmd.roll_cmd_rad, cmd.pitch_rate_cmd_radps, cmd.speed_cmd_mps
        px, py, pz, speed[k], heading[k], gamma[k], roll[k] = point_mass_row(
            *state.position[k].tolist(), speed[k], heading[k], gamma[k], roll[k], float(roll_cmd), float(q_cmd),
            float(v_cmd), *config.model_params,
        )
        position[k] = px, py, pz
        velocity[k] = velocity_from_row(speed[k], heading[k], gamma[k])
    new = SimState(tick=state.tick + 1, position=position, velocity=velocity, speed=np.array(speed),
                   heading=np.array(heading), gamma=np.array(gamma), roll=np.array(roll), fdm=state.fdm)
    return _sent(new, _truths(new, config, {v: crc32_of(c) for v, c in commands.items() if c is not None}))
