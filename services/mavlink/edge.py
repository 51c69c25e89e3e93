"""The MAVLink edge service: an autopilot's vehicle stands in for the sim, its ADS-B receiver for perception.

Pure core, thin shell. The core (:func:`receive`, :func:`command`, :func:`assessment`, :func:`timer`)
takes one decoded MAVLink message or one bus message and returns the new state, the bus messages and the
MAVLink messages to send; the shell (:func:`serve_edge`) owns the pymavlink connection and the Zenoh node.

In: HEARTBEAT (the autopilot's system id is the first that says it is an autopilot; anything from another
system, or from another component than the autopilot's -- but ADSB_VEHICLE from an ADS-B receiver of its own,
MAV_COMP_ID_ADSB -- is ignored and counted), GLOBAL_POSITION_INT ->
``truth/state`` of the own vehicle, ATTITUDE -> its roll, ADSB_VEHICLE -> ``perception/detections``.
Out: HEARTBEAT at 1 Hz; in avoidance the command's velocity as SET_POSITION_TARGET_LOCAL_NED on every
command (one per own state, 20 Hz on a 0.05 s tick) and again at least every ``setpoint_period_s`` of the
shell's clock; MAV_CMD_DO_SET_MODE GUIDED on entering avoidance, AUTO once the route is rejoined (the
command's mode back to ``nominal``), each with a STATUSTEXT; COLLISION for every track at threat level 1
or more, when its level changes and at least every ``collision_period_s``.

Firmware (``--firmware``, :data:`codec.FIRMWARES`): ArduCopter takes the velocity setpoint in GUIDED
(custom mode 4) and flies its mission in AUTO (3), LOITER 5. PX4 (``--firmware px4``, copter only) takes
the same setpoint in OFFBOARD (main mode 6) and its mission in AUTO.MISSION (main 4, sub 4), AUTO.LOITER
(4, 3) for the stale link; DO_SET_MODE carries the main mode in param2 and the sub mode in param3, and
HEARTBEAT's custom_mode is decoded as PX4 encodes it (:func:`codec.mode_name`). PX4 refuses OFFBOARD
unless setpoints already stream (more than 2 Hz; v1.14's guide: for over 1 s), so on PX4 the edge
streams them from the first own state on: in the mission, every ``setpoint_period_s``, the vehicle's own
velocity (PX4 flies no setpoint outside OFFBOARD: they only keep its offboard signal live); on entering
avoidance, in this order, the command's setpoint, then DO_SET_MODE OFFBOARD, then the STATUSTEXT (on
ArduPilot: DO_SET_MODE GUIDED, STATUSTEXT, setpoint, and no setpoint in the mission); in OFFBOARD one per
command (20 Hz), and at least every ``setpoint_period_s`` (10 Hz) should the commands pause. A refused
OFFBOARD is not asked for again (the edge reads no COMMAND_ACK): the vehicle flies its mission on. PX4's
fixed wing takes attitude setpoints in OFFBOARD, but the edge does not command it: ``--firmware px4
--vehicle-type plane`` is refused.

``--vehicle-type plane`` (ArduPlane: GUIDED 15, AUTO 10, LOITER 12) flies the guidance law's own commands
instead: SET_ATTITUDE_TARGET (:data:`codec.ATTITUDE_PITCH_RATE`) with the bank command as the roll, the
pitch ``flight path + q tau`` (the path angle the law steers to: ``q = (gamma_c - gamma) / tau`` beyond
the dead-band, angle of attack left to the autopilot) and the heading as the yaw, the pitch-rate command
``q`` as the body pitch rate; the speed command as MAV_CMD_DO_CHANGE_SPEED (airspeed) on entering GUIDED
and whenever it moves by ``speed_step_mps``. ArduPlane takes SET_ATTITUDE_TARGET in GUIDED only
(``GCS_MAVLINK_Plane::handle_set_attitude_target``, read in ArduPilot's source: with the attitude not
ignored it flies the quaternion's Euler roll and pitch, the rate fields serve only as flags, the thrust
as its throttle unless THROTTLE_IGNORE, which hands the throttle to TECS and its airspeed target). The
release that began taking it and the timeout after which GUIDED stops flying a silent target are not
verified here. PX4 takes attitude setpoints in fixed-wing OFFBOARD (not tried here: its modes are not
the ones this edge commands). Firmware that takes neither is flown by MAV_CMD_GUIDED_CHANGE_HEADING,
DO_CHANGE_SPEED and DO_CHANGE_ALTITUDE (ArduPlane GUIDED); this edge does not send those.

Time: the stack's stamps are the autopilot's. The first GLOBAL_POSITION_INT's ``time_boot_ms`` is the
scenario's t = 0, and each own state is stamped on the scenario's tick grid, ``round((time_boot_ms -
first) / dt) * dt``; a state on a tick already published (or before it: the autopilot rebooted) is
ignored and counted. ADS-B reports carry no time: they join the detections of the next own state. The
link's own timing -- heartbeats, the setpoint re-send, the stale link -- is the shell's monotonic clock
(``now_ns``), since it is about the link, not the flight: no GLOBAL_POSITION_INT for ``stale_after_s``
puts the vehicle in the contingency mode (LOITER) with a STATUSTEXT; the next one ends it.

The pilot has the last word: once the autopilot's HEARTBEAT has said GUIDED, another mode while avoiding
(the pilot's switch, a failsafe) is never overruled: the edge says so in a STATUSTEXT and commands nothing
until the vehicle is back in AUTO.

The bus side runs live (``aca up --mavlink`` runs the pipeline in real time): the autopilot's clock, not a
sim, paces the run. The edge's messages carry the producers the registry names for their topics (the sim's
``truth``, perception's ``detections``): it stands in for both.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections import Counter
from dataclasses import dataclass, field, replace

from uav_aca.schemas import (
    MAX_DETECTIONS, THREAT_PROXIMATE, Adsb, AvoidanceCommand, ConflictAssessment, Detections, Header,
    Scenario, VehicleState,
)
from uav_aca.schemas.geodetic import Geodetic
from uav_aca.services.graph import Core, Outputs, Slot
from uav_aca.services.mavlink import codec
from uav_aca.services.mavlink.codec import Frame, Rejected, mavlink
from uav_aca.services.mavlink.link import AUTOPILOT, COMPANION, connect

AVOIDING = ("avoid", "emergency", "return")
"""Command modes flown in GUIDED; ``nominal`` hands the vehicle back to its mission."""
IGNORED_SYSTEM = "a second system id"
IGNORED_COMPONENT = "a component other than the autopilot's"
GARBAGE = "bytes that are no MAVLink message"
BEFORE_AUTOPILOT = "a message before the autopilot's HEARTBEAT"
SETPOINTS = ("SET_POSITION_TARGET_LOCAL_NED", "SET_ATTITUDE_TARGET")
OLD_TICK = "GLOBAL_POSITION_INT: `time_boot_ms` not after the last tick"


@dataclass(frozen=True)
class EdgeConfig:
    """One own vehicle behind one autopilot link (times in ns)."""

    vehicle: str
    frame: Frame
    dt_ns: int
    end_ns: int
    position_std_m: float = Adsb().position_std_m
    velocity_std_mps: float = Adsb().velocity_std_mps
    max_tslc_s: float = 2.0
    stale_after_ns: int = 2_000_000_000
    setpoint_period_ns: int = 100_000_000
    heartbeat_period_ns: int = 1_000_000_000
    collision_period_ns: int = 1_000_000_000
    contingency_mode: str = "loiter"
    vehicle_type: str = "copter"
    """``copter`` (velocity setpoints) or ``plane`` (attitude targets): :data:`codec.FIRMWARES`' keys."""
    firmware: str = "ardupilot"
    """``ardupilot`` or ``px4`` (copter only): whose modes the edge commands and decodes."""
    tau_s: float = 1.0
    """The guidance law's manoeuvre delay constant: the plane's pitch target leads its path by ``q tau``."""
    speed_step_mps: float = 0.5
    """The plane's DO_CHANGE_SPEED is sent again once the speed command has moved this far."""

    def __post_init__(self) -> None:
        codec.modes_of(self.firmware, self.vehicle_type)

    @property
    def modes(self) -> dict:
        return codec.modes_of(self.firmware, self.vehicle_type)

    def label(self, mode: str) -> str:
        """The firmware's own name of one of the edge's modes (GUIDED, OFFBOARD, ...), for its STATUSTEXTs."""
        return codec.mode_label(self.modes[mode], self.modes, self.firmware)

    def set_mode(self, mode: str, target_system: int):
        """DO_SET_MODE to ``mode`` the way the firmware takes it."""
        return codec.set_mode(mode, target_system, AUTOPILOT, self.modes, self.firmware)

    @classmethod
    def from_scenario(cls, scenario: Scenario, vehicle: str, *, stale_after_s: float = 2.0,
                      geoid_undulation_m: float = 0.0, vehicle_type: str = "copter",
                      firmware: str = "ardupilot") -> "EdgeConfig":
        """The scenario's origin places the frame; its ADS-B sensor's noise figures (or the defaults) are the
        detections'; the edge ends at the scenario's duration in the autopilot's time."""
        if not isinstance(scenario.origin, Geodetic):
            raise ValueError(f"scenario {scenario.name!r} has no `origin`: the edge needs one to place the autopilot")
        sensor = scenario.sensors if isinstance(scenario.sensors, Adsb) else Adsb()
        dt_ns = round(scenario.dt_s * 1e9)
        return cls(vehicle=vehicle, frame=Frame(origin=scenario.origin, geoid_undulation_m=geoid_undulation_m),
                   dt_ns=dt_ns, end_ns=round(scenario.duration_s / scenario.dt_s) * dt_ns,
                   position_std_m=sensor.position_std_m, velocity_std_mps=sensor.velocity_std_mps,
                   stale_after_ns=round(stale_after_s * 1e9), vehicle_type=vehicle_type,
                   firmware=firmware, tau_s=scenario.limits.tau_s)


@dataclass(frozen=True)
class EdgeState:
    """What the edge knows of the link and the flight."""

    system: int | None = None
    """The autopilot's system id, from its first HEARTBEAT."""
    boot0_ms: int | None = None
    """``time_boot_ms`` of the first own state: the scenario's t = 0."""
    tick: int = -1
    seq: int = 0
    roll_rad: float = 0.0
    own: VehicleState | None = None
    traffic: dict = field(default_factory=dict)
    """ADS-B detections since the last own state, by track id (the latest of each)."""
    reports: dict = field(default_factory=dict)
    """The latest detection of every ADS-B track, for COLLISION's miss distances."""
    mode: str = "mission"
    """``mission`` (AUTO), ``guided`` (flying the stack's setpoints), ``contingency`` (stale link) or
    ``overridden`` (the pilot took the vehicle out of GUIDED: the edge stands by until it is back in AUTO)."""
    guided_seen: bool = False
    """The autopilot's HEARTBEAT has said GUIDED since the edge asked for it."""
    velocity: list | None = None
    """The latest command's velocity while guided: what the setpoint re-send flies."""
    attitude: tuple | None = None
    """A plane's: the latest attitude target while guided (roll, pitch, heading, pitch rate), re-sent so."""
    speed_mps: float | None = None
    """A plane's: the airspeed of the last DO_CHANGE_SPEED while guided."""
    time_boot_ms: int = 0
    """The autopilot's time of the latest own state (setpoints carry it: the state they answer)."""
    seen_ns: int | None = None
    setpoint_ns: int = -(2 ** 62)
    heartbeat_ns: int = -(2 ** 62)
    collisions: dict = field(default_factory=dict)
    """Per track id, (threat level, shell time) of the last COLLISION sent."""
    ignored: Counter = field(default_factory=Counter)


Step = tuple[EdgeState, Outputs, list]


def _ignored(state: EdgeState, reason: str) -> EdgeState:
    counts = Counter(state.ignored)
    counts[reason] += 1
    return replace(state, ignored=counts)


def receive(state: EdgeState, msg, config: EdgeConfig, now_ns: int) -> Step:
    """One message from the link."""
    kind = msg.get_type()
    if kind == "BAD_DATA":
        return _ignored(state, GARBAGE), [], []
    system, component = msg.get_srcSystem(), msg.get_srcComponent()
    if state.system is None:
        if kind != "HEARTBEAT" or msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID or component != AUTOPILOT:
            return _ignored(state, BEFORE_AUTOPILOT), [], []
        state = replace(state, system=system)
    if system != state.system:
        return _ignored(state, IGNORED_SYSTEM), [], []
    if component != AUTOPILOT and not (kind == "ADSB_VEHICLE" and component == mavlink.MAV_COMP_ID_ADSB):
        return _ignored(state, IGNORED_COMPONENT), [], []
    try:
        if kind == "GLOBAL_POSITION_INT":
            return _own_state(state, msg, config, now_ns)
        if kind == "ADSB_VEHICLE":
            det = codec.adsb_detection(msg, config.frame, position_std_m=config.position_std_m,
                                       velocity_std_mps=config.velocity_std_mps, max_tslc_s=config.max_tslc_s)
            return replace(state, traffic={**state.traffic, det.target_id: det},
                           reports={**state.reports, det.target_id: det}), [], []
        if kind == "ATTITUDE" and math.isfinite(msg.roll):
            return replace(state, roll_rad=msg.roll), [], []
        if kind == "HEARTBEAT":
            return _autopilot_mode(state, msg.custom_mode, config)
    except Rejected as exc:
        return _ignored(state, str(exc)), [], []
    return state, [], []


def _autopilot_mode(state: EdgeState, custom_mode: int, config: EdgeConfig) -> Step:
    """Who flies: once the autopilot has said GUIDED (PX4: OFFBOARD), any other mode while the edge avoids is
    the pilot's (or a failsafe's) choice, never overruled; the edge stands by until the vehicle is back in
    AUTO (PX4: AUTO.MISSION). Until it has said so, the request was lost or refused (PX4 refuses OFFBOARD
    without a setpoint stream): the edge asks again at each HEARTBEAT (1 Hz), for a vehicle still flying its
    mission while the stack avoids is the one outcome the edge must not leave as it is."""
    mode = codec.mode_name(custom_mode, config.modes, config.firmware)
    if state.mode == "guided" and mode == "guided":
        return replace(state, guided_seen=True), [], []
    if state.mode == "guided" and not state.guided_seen:
        return state, [], [config.set_mode("guided", state.system)]
    if state.mode == "guided" and state.guided_seen:
        name = codec.mode_label(custom_mode, config.modes, config.firmware)
        return (replace(state, mode="overridden", velocity=None, attitude=None, speed_mps=None, guided_seen=False), [],
                [codec.statustext(f"DAA: {name} taken over, standing by", mavlink.MAV_SEVERITY_WARNING)])
    if state.mode == "overridden" and mode == "auto":
        return replace(state, mode="mission"), [], []
    return state, [], []


def _own_state(state: EdgeState, gpi, config: EdgeConfig, now_ns: int) -> Step:
    boot0 = gpi.time_boot_ms if state.boot0_ms is None else state.boot0_ms
    tick = round((gpi.time_boot_ms - boot0) * 1_000_000 / config.dt_ns)
    if tick <= state.tick:
        return _ignored(state, OLD_TICK), [], []
    stamp = tick * config.dt_ns
    own = codec.own_state(gpi, config.frame, vehicle=config.vehicle, stamp_ns=stamp, seq=state.seq,
                          roll_rad=state.roll_rad)
    scan = list(state.traffic.values())
    nearest = sorted(scan, key=lambda d: math.dist(d.position, own.position))[:MAX_DETECTIONS]
    detections = Detections(header=Header(stamp_ns=stamp, seq=state.seq, source="perception"),
                            vehicle=config.vehicle, detections=nearest, observer_position=own.position,
                            observer_velocity=own.velocity, scan=bool(nearest))
    mav = []
    if state.mode == "contingency":
        mav = [codec.statustext("DAA: MAVLink back, handing over to the mission"),
               config.set_mode("auto", state.system)]
    state = replace(state, boot0_ms=boot0, tick=tick, seq=state.seq + 1, own=own, traffic={},
                    time_boot_ms=gpi.time_boot_ms, seen_ns=now_ns,
                    mode="mission" if state.mode == "contingency" else state.mode)
    return state, [(Slot("truth", config.vehicle), own), (Slot("detections", config.vehicle), detections)], mav


def command(state: EdgeState, cmd: AvoidanceCommand, config: EdgeConfig) -> tuple[EdgeState, list]:
    """The stack's command: into GUIDED when it avoids, a setpoint now, back to AUTO when it is nominal."""
    if (state.boot0_ms is None or state.mode in ("contingency", "overridden")
            or not all(map(math.isfinite, (*cmd.velocity, cmd.roll_cmd_rad, cmd.pitch_rate_cmd_radps,
                                           cmd.speed_cmd_mps)))):
        return state, []
    target = (state.system, AUTOPILOT)
    entering = []
    # A contingency command (the stack's own inputs stale) is flown where the stack has the vehicle; in the
    # mission the autopilot's mission is the fallback.
    if cmd.mode in AVOIDING or (cmd.mode == "contingency" and state.mode == "guided"):
        if state.mode == "mission":
            threat = cmd.threat_track_id if isinstance(cmd.threat_track_id, str) else "traffic"
            entering = [config.set_mode("guided", state.system),
                        codec.statustext(f"DAA: avoiding {threat}, {config.label('guided')}")]
        # The setpoint answers the own state the command answers: its autopilot time (to the tick).
        boot_ms = state.boot0_ms + cmd.header.stamp_ns // 1_000_000
        if config.vehicle_type == "plane":
            state, setpoint = _plane_setpoint(state, cmd, config, boot_ms)
        else:
            setpoint = [codec.velocity_setpoint(cmd.velocity, boot_ms, *target)]
            state = replace(state, velocity=list(cmd.velocity))
        # PX4 refuses OFFBOARD unless setpoints already stream: the setpoint goes before the mode switch.
        mav = setpoint + entering if config.firmware == "px4" else entering + setpoint
        return replace(state, mode="guided"), mav
    if cmd.mode == "nominal" and state.mode == "guided":
        mav = [config.set_mode("auto", state.system), codec.statustext(f"DAA: route rejoined, {config.label('auto')}")]
        return replace(state, mode="mission", velocity=None, attitude=None, speed_mps=None, guided_seen=False), mav
    return state, []


def _plane_setpoint(state: EdgeState, cmd: AvoidanceCommand, config: EdgeConfig,
                    boot_ms: int) -> tuple[EdgeState, list]:
    """The attitude target of the command's bank and pitch rate, and its speed when it has moved."""
    target = (state.system, AUTOPILOT)
    q = cmd.pitch_rate_cmd_radps
    attitude = (cmd.roll_cmd_rad, state.own.flight_path_rad + q * config.tau_s, state.own.heading_rad, q)
    mav = [codec.attitude_target(*attitude, boot_ms, *target)]
    speed = state.speed_mps
    if speed is None or abs(cmd.speed_cmd_mps - speed) >= config.speed_step_mps:
        speed = cmd.speed_cmd_mps
        mav.append(codec.change_speed(speed, *target))
    return replace(state, attitude=attitude, speed_mps=speed), mav


def assessment(state: EdgeState, msg: ConflictAssessment, config: EdgeConfig, now_ns: int) -> tuple[EdgeState, list]:
    """A COLLISION per threatening ADS-B track: when its threat level changes, and every collision period."""
    if state.own is None or state.system is None:
        return state, []
    sent, mav = dict(state.collisions), []
    for a in msg.assessments:
        icao, report = codec.icao_of(a.track_id), state.reports.get(a.track_id)
        level = codec.threat_level(a.threat_level)
        last_level, last_ns = sent.get(a.track_id, (0, None))
        due = last_ns is None or now_ns - last_ns >= config.collision_period_ns or level != last_level
        if icao is None or report is None or not isinstance(report.velocity, list) or not due:
            continue
        if a.threat_level < THREAT_PROXIMATE and last_level == 0:
            continue
        mav.append(codec.collision(icao, a, state.own.position, state.own.velocity, report.position,
                                   report.velocity, avoiding=state.mode == "guided"))
        sent[a.track_id] = (level, now_ns)
    return replace(state, collisions=sent), mav


def timer(state: EdgeState, config: EdgeConfig, now_ns: int) -> tuple[EdgeState, list]:
    """The link's clock: the 1 Hz HEARTBEAT, the setpoint re-sent while guided, and the stale link."""
    mav = []
    if now_ns - state.heartbeat_ns >= config.heartbeat_period_ns:
        mav.append(codec.heartbeat())
        state = replace(state, heartbeat_ns=now_ns)
    if state.system is None:
        return state, mav
    target = (state.system, AUTOPILOT)
    if state.seen_ns is not None and now_ns - state.seen_ns > config.stale_after_ns and state.mode != "contingency":
        mav += [config.set_mode(config.contingency_mode, state.system),
                codec.statustext(f"DAA: MAVLink stale, {config.label(config.contingency_mode)}",
                                 mavlink.MAV_SEVERITY_WARNING)]
        return replace(state, mode="contingency", velocity=None, attitude=None, speed_mps=None, guided_seen=False), mav
    # PX4's offboard signal kept live in the mission too: the vehicle's own velocity, which it ignores there.
    streaming = state.mode == "guided" or (config.firmware == "px4" and state.mode == "mission"
                                           and state.own is not None)
    if streaming and now_ns - state.setpoint_ns >= config.setpoint_period_ns:
        if state.attitude is not None:
            mav.append(codec.attitude_target(*state.attitude, state.time_boot_ms, *target))
        else:
            velocity = state.velocity if state.mode == "guided" else state.own.velocity
            mav.append(codec.velocity_setpoint(velocity, state.time_boot_ms, *target))
        state = replace(state, setpoint_ns=now_ns)
    return state, mav


def sent_setpoint(state: EdgeState, mav: list, now_ns: int) -> EdgeState:
    """The re-send clock restarts with every setpoint sent."""
    if any(m.get_type() in SETPOINTS for m in mav):
        return replace(state, setpoint_ns=now_ns)
    return state


def done(state: EdgeState, config: EdgeConfig) -> bool:
    """The scenario's duration has been flown, in the autopilot's time."""
    return state.tick * config.dt_ns >= config.end_ns


# --- the shell ----------------------------------------------------------------------------------------------

def serve_edge(config: EdgeConfig, endpoint: str, bus, namespace: str, *, wait_for: set = frozenset(),
               stop: threading.Event | None = None, journal=None, log=sys.stderr) -> int:
    """Run the edge on ``endpoint`` and ``bus`` until the scenario's duration is flown or stopped.

    It opens the link once every service of ``wait_for`` has published its health (the stack is up), so
    the autopilot hears the companion's HEARTBEAT only then. ``journal``: a
    :class:`.recording.Journal` told of every call into the core and every frame, so the run replays.
    """
    from uav_aca.services.mavlink.recording import IN, OUT
    from uav_aca.services.runtime.node import Node
    from uav_aca.services.runtime.serve import HEALTH_PERIOD_S, wait_until_up

    stop = stop or threading.Event()
    v = config.vehicle
    shell = {"state": EdgeState()}
    core = Core("mavlink", v, (Slot("command", v), Slot("assessment", v)), ("truth", "detections"), None,
                step=lambda state, inputs: (state, []))  # not stepped by its node: the shell steps the core
    conn = None

    def stamp(state: EdgeState) -> int:
        return max(state.tick, 0) * config.dt_ns

    def send(mav: list, state: EdgeState, now: int) -> None:
        for m in mav:
            conn.mav.send(m)
            if journal is not None:
                journal.frame(OUT, m, now, stamp(state))

    def on_input(slot: Slot, msg) -> None:
        now = time.monotonic_ns()
        if journal is not None:
            journal.bus_input(slot.topic, msg, now, stamp(shell["state"]))
        if slot.topic == "command":
            state, mav = command(shell["state"], msg, config)
            state = sent_setpoint(state, mav, now)
        else:
            state, mav = assessment(shell["state"], msg, config, now)
        shell["state"] = state
        send(mav, state, now)

    node = Node(core, bus, namespace, join=False, on_input=on_input, log=log, live=True, announce=True)
    print(f"mavlink[{v}]: {endpoint}; in: {', '.join(node.input_keys)}", file=log, flush=True)
    next_health = 0.0
    try:
        bus.publish(*node.health_sample())
        if not wait_until_up(bus, namespace, set(wait_for), stop):
            return 0
        conn = connect(endpoint, COMPANION, autoreconnect=True)
        while not stop.is_set():
            msg = conn.recv_match(blocking=True, timeout=0.01)
            now = time.monotonic_ns()
            with bus.lock:
                state = shell["state"]
                if msg is not None:
                    state, outputs, mav = receive(state, msg, config, now)
                    if journal is not None:  # before the frames it answers, logged at the stack time it leads to
                        journal.frame(IN, msg, now, stamp(state))
                    for _, out in outputs:  # the node's clock: the stamps of the commands that may come
                        node.last_stamp = max(node.last_stamp, out.header.stamp_ns)
                    node.publish(outputs)
                    send(mav, state, now)
                state, mav = timer(state, config, now)
                if mav and journal is not None:
                    journal.timer(now, stamp(state))
                send(mav, state, now)
                shell["state"] = state
                finished = done(state, config)
            if time.monotonic() >= next_health or finished:
                next_health = time.monotonic() + HEALTH_PERIOD_S
                with bus.lock:
                    for reason, count in state.ignored.items():  # the link's ignored messages beside the bus's
                        node.rejects[f"mavlink: {reason}"] = count
                    sample = node.health_sample()
                bus.publish(*sample)
                print(f"mavlink[{v}]: t = {state.tick * config.dt_ns * 1e-9:.2f} s, mode {state.mode}, "
                      f"ignored {dict(state.ignored)}", file=log, flush=True)
            if finished:
                break
        return 0
    finally:
        if conn is not None:
            conn.close()
        bus.close()
