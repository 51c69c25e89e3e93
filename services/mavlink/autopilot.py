"""A small MAVLink autopilot for tests: an ArduCopter-like or ArduPlane-like vehicle and the ADS-B traffic
it hears.

It speaks MAVLink 2 (``common``) on a pymavlink link, as system 1, component MAV_COMP_ID_AUTOPILOT1.

:class:`Copter` flies a first-order velocity tracker, ``dv/dt = (v_cmd - v) / tau`` with the acceleration
limited to ``accel_max_mps2`` (what a multirotor's position controller looks like from outside; the
project's point-mass model is a fixed wing's): in AUTO ``v_cmd`` is the cruise speed straight at its one
waypoint (its mission), in GUIDED the latest velocity setpoint (zero after 3 s without one, as
ArduCopter's GUIDED velocity timeout), in LOITER zero.

:class:`Plane` flies the project's point-mass model (``kernels.dynamics.point_mass_row``, the scenario's
limits and lags), which takes a bank, a pitch rate and a speed: in GUIDED the latest SET_ATTITUDE_TARGET's
roll and body pitch rate and the airspeed of the latest DO_CHANGE_SPEED; in AUTO its mission, the
scenario's route, by the project's own route and guidance kernels (``route_row`` carrot chasing,
``guidance_row``, the avoidance service's parameters), as ArduPlane's L1/TECS would; 3 s without a target
in GUIDED, wings level on its heading; LOITER, a circle at the bank limit. Its HEARTBEAT says
MAV_TYPE_FIXED_WING and ArduPlane's custom modes.

``firmware = "px4"`` (a copter only) makes the copter a PX4-like one: its HEARTBEAT says MAV_AUTOPILOT_PX4
and PX4's custom_mode (``(main << 16) | (sub << 24)``), it takes DO_SET_MODE with the main mode in param2
and the sub mode in param3, OFFBOARD for GUIDED, AUTO.MISSION for AUTO, AUTO.LOITER for LOITER. As PX4, it
takes velocity setpoints in any mode (they feed its offboard signal) and flies them in OFFBOARD only; it
refuses OFFBOARD (COMMAND_ACK DENIED, its mode kept) when no setpoint came in the last
:data:`OFFBOARD_READY_S`, and leaves OFFBOARD for AUTO.LOITER when none came for :data:`OFFBOARD_LOSS_S`
(PX4's COM_OF_LOSS_T, default 1 s; its failsafe is COM_OBL_RC_ACT's, whose default, Position mode, needs
the RC this autopilot does not have: it holds, AUTO.LOITER, as PX4's Hold failsafe does).

It publishes what a real one does, at a real one's rates, on its own simulated clock (``speed`` times the
wall clock): HEARTBEAT at 1 Hz with its custom mode, GLOBAL_POSITION_INT and ATTITUDE every physics step
(20 Hz), and ADSB_VEHICLE of one intruder flying straight at 2 Hz (airborne position squitters come
twice a second), as an autopilot forwards them from its ADS-B receiver (ArduPlane's and ArduCopter's
telemetry rates are the SRn_* parameters a companion asks for: 20 Hz of position and attitude is one). It starts its clock once it
hears a companion's HEARTBEAT, and records what it receives (modes, setpoints, COLLISION, STATUSTEXT)
and the wall time from each GLOBAL_POSITION_INT to the first setpoint that answers it (the setpoint's
``time_boot_ms``), each message timed as it arrives and acted on at the next physics step.
"""

from __future__ import annotations

import math
import random
import time
from dataclasses import dataclass, field

import numpy as np

from uav_aca.services.avoidance.step import AvoidanceConfig
from uav_aca.services.kernels import decision
from uav_aca.services.kernels.angles import velocity_from_row
from uav_aca.services.kernels.dynamics import point_mass_row
from uav_aca.services.kernels.guidance import guidance_row
from uav_aca.services.kernels.route import route_row
from uav_aca.services.mavlink import codec
from uav_aca.services.mavlink.codec import Frame, mavlink
from uav_aca.services.sim.step import SimConfig

GUIDED_TIMEOUT_S = 3.0
OFFBOARD_READY_S = 0.5
"""PX4-like: OFFBOARD is taken only with a setpoint this recent (PX4 wants them above 2 Hz)."""
OFFBOARD_LOSS_S = 1.0
"""PX4-like: OFFBOARD is left for AUTO.LOITER after this long without a setpoint (COM_OF_LOSS_T's default)."""
BOOT_MS = 73_000
"""The autopilot's ``time_boot_ms`` at its mission's start: it booted a while before."""


def track_velocity(v: np.ndarray, v_cmd: np.ndarray, dt: float, tau_s: float, accel_max: float) -> np.ndarray:
    """One step of the copter's velocity loop: first order toward ``v_cmd``, acceleration capped."""
    a = (v_cmd - v) / tau_s
    norm = float(np.linalg.norm(a))
    if norm > accel_max:
        a *= accel_max / norm
    return v + a * dt


@dataclass
class AutopilotConfig:
    frame: Frame
    position: list
    velocity: list
    waypoint: list
    intruder_position: list
    intruder_velocity: list
    icao: int = 0xA1B2C3
    duration_s: float = 30.0
    dt_s: float = 0.05
    speed: float = 1.0
    """Simulated seconds per wall second."""
    tau_s: float = 1.0
    accel_max_mps2: float = 6.0
    silent_s: tuple[float, float] | None = None
    """Link lost: between these simulated times nothing is sent (the vehicle flies on)."""
    noise: bool = False
    """Every simulated second, garbage bytes and a HEARTBEAT and a position from a second system id."""
    vehicle_type: str = "copter"
    """``copter`` (:class:`Copter`) or ``plane`` (:class:`Plane`)."""
    firmware: str = "ardupilot"
    """``ardupilot`` or ``px4`` (a copter only): whose modes and mode rules it has."""
    guidance: AvoidanceConfig | None = None
    """A plane's: its route and the route and guidance kernels' parameters (the avoidance service's)."""
    model_params: tuple = ()
    """A plane's: the constant arguments of ``point_mass_row`` (the sim's)."""


def config_from_scenario(scenario, vehicle: str | None = None, *, vehicle_type: str = "copter",
                         **options) -> AutopilotConfig:
    """The autopilot of ``scenario``'s equipped ``vehicle`` (default: its only one), its mission that vehicle's
    last waypoint (a plane's: its route), its ADS-B traffic the first vehicle that is not equipped;
    ``options`` for the rest."""
    own = next(v for v in scenario.vehicles if v.equipped and vehicle in (None, v.id))
    intruder = next(v for v in scenario.vehicles if not v.equipped)
    plane = {}
    if vehicle_type == "plane":
        plane = dict(guidance=AvoidanceConfig.from_scenario(scenario, own.id),
                     model_params=SimConfig.from_scenario(scenario).model_params)
    return AutopilotConfig(frame=Frame(origin=scenario.origin), position=list(own.position),
                           velocity=list(own.velocity), waypoint=list(own.route[-1]),
                           intruder_position=list(intruder.position), intruder_velocity=list(intruder.velocity),
                           duration_s=scenario.duration_s, dt_s=scenario.dt_s, vehicle_type=vehicle_type,
                           **plane, **options)


class Copter:
    """The copter's velocity loop (module docstring), its setpoints and its modes."""

    setpoint_type = "SET_POSITION_TARGET_LOCAL_NED"

    def __init__(self, config: AutopilotConfig):
        self.config = config
        self.modes = codec.modes_of(config.firmware, "copter")
        self.p, self.v = np.array(config.position, float), np.array(config.velocity, float)
        self.waypoint = np.array(config.waypoint, float)
        self.cruise = float(np.linalg.norm(self.v))
        self.target, self.target_t = None, -math.inf
        self.max_roll_rad, self.max_pitch_rate_radps = 0.0, 0.0  # flies level

    def heartbeat(self, mode: str):
        return codec.px4_heartbeat(mode) if self.config.firmware == "px4" else codec.copter_heartbeat(mode)

    def setpoint(self, msg, t: float) -> bool:
        """Take a velocity-only setpoint; taken or not."""
        target = codec.setpoint_velocity(msg)
        if target is not None:
            self.target, self.target_t = np.array(target), t
        return target is not None

    def command(self, msg, mode: str) -> bool:
        """A COMMAND_LONG other than DO_SET_MODE: none taken."""
        return False

    def attitude(self) -> tuple[float, float, float]:
        return 0.0, 0.0, math.atan2(self.v[0], self.v[1])

    def step(self, mode: str, t: float) -> None:
        c = self.config
        if mode == "guided" and self.target is not None and t - self.target_t <= GUIDED_TIMEOUT_S:
            v_cmd = self.target
        elif mode == "auto":
            to_go = self.waypoint - self.p
            v_cmd = self.cruise * to_go / max(float(np.linalg.norm(to_go)), 1e-9)
        else:
            v_cmd = np.zeros(3)
        v_next = track_velocity(self.v, v_cmd, c.dt_s, c.tau_s, c.accel_max_mps2)
        self.p, self.v = self.p + 0.5 * (self.v + v_next) * c.dt_s, v_next


class Plane:
    """The plane's point-mass model flown from attitude targets or its own route guidance (module docstring)."""

    modes = codec.PLANE_MODES
    setpoint_type = "SET_ATTITUDE_TARGET"

    def __init__(self, config: AutopilotConfig):
        codec.modes_of(config.firmware, "plane")  # ArduPlane's only
        self.config, g = config, config.guidance
        self.p, v = np.array(config.position, float), np.array(config.velocity, float)
        self.speed = float(np.linalg.norm(v))
        self.heading, self.gamma = math.atan2(v[0], v[1]), math.atan2(v[2], math.hypot(v[0], v[1]))
        self.roll, self.roll_cmd = 0.0, 0.0
        self.waypoints, self.wp, self.leg_start = g.waypoints, 0, self.p.copy()
        prm = g.kernel_params
        self.route_params = (prm[decision.P_CRUISE], prm[decision.P_ROUTE_LOOKAHEAD], prm[decision.P_ACCEPTANCE],
                             prm[decision.P_MIN_LEG])
        self.guidance_params = tuple(prm[[decision.P_TAU, decision.P_ROLL_MAX, decision.P_ROLL_RATE,
                                          decision.P_Q_MAX, decision.P_HEADING_DB, decision.P_PATH_DB,
                                          decision.P_HOLD_SPEED]])
        self.target, self.target_t, self.guided_speed = None, -math.inf, None
        self.max_roll_rad, self.max_pitch_rate_radps = 0.0, 0.0
        # The kernels' first calls from here load (or compile) them: before the clock starts, not mid-flight,
        # where the pause would hold the link's messages unread and show as their latency.
        route_row(*self.p, *v, self.waypoints, len(self.waypoints), 0, *self.p, *self.route_params)
        guidance_row(*v, *v, 0.0, config.dt_s, *self.guidance_params)
        point_mass_row(*self.p, self.speed, self.heading, self.gamma, 0.0, 0.0, 0.0, self.speed, *config.model_params)

    @property
    def v(self) -> np.ndarray:
        return np.array(velocity_from_row(self.speed, self.heading, self.gamma))

    def heartbeat(self, mode: str):
        return codec.plane_heartbeat(mode)

    def setpoint(self, msg, t: float) -> bool:
        """Take an attitude target (:data:`codec.ATTITUDE_PITCH_RATE`); taken or not."""
        target = codec.target_attitude(msg)
        if target is not None:
            self.target, self.target_t = target, t
        return target is not None

    def command(self, msg, mode: str) -> bool:
        """DO_CHANGE_SPEED (airspeed, m/s): the speed flown in GUIDED. Taken or not."""
        if msg.command != mavlink.MAV_CMD_DO_CHANGE_SPEED or msg.param1 != 0 or not math.isfinite(msg.param2):
            return False
        self.guided_speed = float(msg.param2) if mode == "guided" else None
        return True

    def attitude(self) -> tuple[float, float, float]:
        return self.roll, self.gamma, self.heading

    def step(self, mode: str, t: float) -> None:
        c, v = self.config, self.v
        cruise = self.route_params[0]
        if mode != "guided":
            self.guided_speed = None
        if mode == "guided" and self.target is not None and t - self.target_t <= GUIDED_TIMEOUT_S:
            roll_cmd, q_cmd = self.target[0], self.target[3]
            speed_cmd = cruise if self.guided_speed is None else self.guided_speed
        else:
            if mode == "auto":
                vd = route_row(*self.p, *v, self.waypoints, len(self.waypoints), self.wp, *self.leg_start,
                               *self.route_params)
                v_cmd, self.wp, self.leg_start = vd[:3], vd[3], np.array(vd[4:7])
            elif mode == "loiter":  # a right-hand circle: the commanded velocity a quarter turn right
                v_cmd = (v[1], -v[0], 0.0)
            else:  # wings level on the heading
                v_cmd = (v[0], v[1], 0.0)
            roll_cmd, q_cmd, speed_cmd = guidance_row(*v, *v_cmd, self.roll_cmd, c.dt_s, *self.guidance_params)
        self.roll_cmd = roll_cmd
        gamma = self.gamma
        px, py, pz, self.speed, self.heading, self.gamma, self.roll = point_mass_row(
            *self.p, self.speed, self.heading, self.gamma, self.roll, roll_cmd, q_cmd, speed_cmd, *c.model_params)
        self.p = np.array([px, py, pz])
        self.max_roll_rad = max(self.max_roll_rad, abs(self.roll))
        self.max_pitch_rate_radps = max(self.max_pitch_rate_radps, abs(self.gamma - gamma) / c.dt_s)


@dataclass
class Flight:
    """What the autopilot saw: the separation, the modes it was put in, and what came over the link."""

    min_separation_m: float = math.inf
    modes: list = field(default_factory=list)
    """(simulated time s, mode name) of every mode change, from ``auto``."""
    collisions: list = field(default_factory=list)
    statustexts: list = field(default_factory=list)
    setpoint_times_s: list = field(default_factory=list)
    """Simulated time of every setpoint (velocity or attitude target) received in GUIDED (PX4: OFFBOARD)."""
    setpoints_outside_s: list = field(default_factory=list)
    """PX4-like: simulated time of every setpoint received outside OFFBOARD (its offboard signal)."""
    modes_refused: list = field(default_factory=list)
    """(simulated time s, mode name) of every DO_SET_MODE refused (PX4-like: OFFBOARD without setpoints)."""
    setpoints_refused: int = 0
    """Setpoints of the right message the vehicle could not fly (another type mask, a NaN, ...)."""
    latencies_ms: list = field(default_factory=list)
    companion_heartbeats_wall_s: list = field(default_factory=list)
    """Wall time (perf_counter) of every companion HEARTBEAT during the flight."""
    commands: list = field(default_factory=list)
    """(simulated time s, command, param2, taken) of every COMMAND_LONG other than DO_SET_MODE."""
    cross_track_end_m: float = math.nan
    max_roll_rad: float = 0.0
    """A plane's largest bank flown."""
    max_pitch_rate_radps: float = 0.0
    """A plane's largest flight-path rate flown."""
    heard_companion: bool = False


def fly(conn, config: AutopilotConfig, *, wait_s: float = 120.0) -> Flight:
    """Fly ``config`` on the open pymavlink connection ``conn``; what it saw."""
    flight = Flight()
    craft = Plane(config) if config.vehicle_type == "plane" else Copter(config)
    q, u = np.array(config.intruder_position, float), np.array(config.intruder_velocity, float)
    start, waypoint = craft.p.copy(), np.array(config.waypoint, float)
    leg = (waypoint - start) / np.linalg.norm(waypoint - start)
    mode = "auto"
    px4 = config.firmware == "px4"
    setpoint_t = -math.inf
    sent_wall: dict[int, float] = {}
    answered: set[int] = set()
    deadline = time.monotonic() + wait_s
    while not flight.heard_companion and time.monotonic() < deadline:
        conn.mav.send(craft.heartbeat(mode))
        msg = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.2)
        flight.heard_companion = msg is not None and msg.type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER
    if not flight.heard_companion:
        return flight
    rng = random.Random(0)
    steps = round(config.duration_s / config.dt_s)
    wall0 = time.perf_counter()
    inbox: list = []
    for k in range(steps + 1):
        t = k * config.dt_s
        boot_ms = BOOT_MS + round(t * 1000)
        while (msg := conn.recv_match(blocking=False)) is not None:
            inbox.append((time.perf_counter(), msg))
        for received, msg in inbox:
            kind = msg.get_type()
            if kind == craft.setpoint_type and mode == "guided":
                taken = craft.setpoint(msg, t)
                setpoint_t = t if taken else setpoint_t
                flight.setpoints_refused += not taken
                flight.setpoint_times_s.append(t)
                if msg.time_boot_ms in sent_wall and msg.time_boot_ms not in answered:
                    answered.add(msg.time_boot_ms)
                    flight.latencies_ms.append((received - sent_wall[msg.time_boot_ms]) * 1e3)
            elif kind == craft.setpoint_type and px4:  # PX4 takes them in any mode: its offboard signal
                setpoint_t = t if craft.setpoint(msg, t) else setpoint_t
                flight.setpoints_outside_s.append(t)
            elif kind == "COMMAND_LONG" and msg.command == mavlink.MAV_CMD_DO_SET_MODE:
                new = codec.commanded_mode(msg, craft.modes, config.firmware)
                ok = new is not None and not (px4 and new == "guided" and t - setpoint_t > OFFBOARD_READY_S)
                if ok and new != mode:
                    mode = new
                    flight.modes.append((t, mode))
                elif not ok:
                    flight.modes_refused.append((t, new))
                conn.mav.send(mavlink.MAVLink_command_ack_message(
                    mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_RESULT_ACCEPTED if ok else mavlink.MAV_RESULT_DENIED))
            elif kind == "COMMAND_LONG":
                ok = craft.command(msg, mode)
                flight.commands.append((t, msg.command, msg.param2, ok))
                conn.mav.send(mavlink.MAVLink_command_ack_message(
                    msg.command, mavlink.MAV_RESULT_ACCEPTED if ok else mavlink.MAV_RESULT_UNSUPPORTED))
            elif kind == "HEARTBEAT" and msg.type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER:
                flight.companion_heartbeats_wall_s.append(received)
            elif kind == "COLLISION":
                flight.collisions.append((t, msg.id, msg.threat_level, msg.action))
            elif kind == "STATUSTEXT":
                flight.statustexts.append((t, msg.text))
        if px4 and mode == "guided" and t - setpoint_t > OFFBOARD_LOSS_S:  # PX4's offboard loss failsafe
            mode = "loiter"
            flight.modes.append((t, mode))
        flight.min_separation_m = min(flight.min_separation_m, float(np.linalg.norm(q - craft.p)))
        if config.silent_s is None or not config.silent_s[0] <= t < config.silent_s[1]:
            _send_state(conn, config, craft, q, u, t, boot_ms, mode, sent_wall)
            if config.noise and k % round(1.0 / config.dt_s) == 0:
                _send_noise(conn, config, craft, boot_ms, rng)
        craft.step(mode, t)
        q = q + u * config.dt_s
        inbox = []  # until the next step, what comes in is timed as it comes (the latency), and acted on then
        while (pause := wall0 + (t + config.dt_s) / config.speed - time.perf_counter()) > 0:
            if (msg := conn.recv_match(blocking=True, timeout=pause)) is not None:
                inbox.append((time.perf_counter(), msg))
    off = (craft.p - start) - np.dot(craft.p - start, leg) * leg
    flight.cross_track_end_m = float(np.linalg.norm(off))
    flight.max_roll_rad, flight.max_pitch_rate_radps = craft.max_roll_rad, craft.max_pitch_rate_radps
    return flight


def _send_state(conn, config, craft, q, u, t, boot_ms, mode, sent_wall) -> None:
    steps_per_s = round(1.0 / config.dt_s)
    k = round(t / config.dt_s)
    if k % steps_per_s == 0:
        conn.mav.send(craft.heartbeat(mode))
    sent_wall[boot_ms] = time.perf_counter()
    conn.mav.send(codec.global_position_int(craft.p.tolist(), craft.v.tolist(), config.frame, boot_ms))
    conn.mav.send(mavlink.MAVLink_attitude_message(boot_ms, *craft.attitude(), 0.0, 0.0, 0.0))
    if k % (steps_per_s // 2) == 0:
        conn.mav.send(codec.adsb_vehicle(config.icao, q.tolist(), u.tolist(), config.frame, callsign="INTRUDR"))


def _send_noise(conn, config, craft, boot_ms, rng) -> None:
    """Garbage bytes, then a second system's HEARTBEAT and a position that is not this vehicle's."""
    conn.write(bytes(rng.randrange(256) for _ in range(40)))
    other = mavlink.MAVLink(None, srcSystem=2, srcComponent=mavlink.MAV_COMP_ID_AUTOPILOT1)
    conn.write(craft.heartbeat("auto").pack(other))
    conn.write(codec.global_position_int((craft.p + 500.0).tolist(), craft.v.tolist(), config.frame,
                                         boot_ms).pack(other))
