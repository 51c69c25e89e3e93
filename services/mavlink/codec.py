"""MAVLink fields <-> the stack's ENU/SI messages: every scale, sign and frame of the edge, in one place.

Pure functions, no I/O. MAVLink 2, dialect ``common`` (:data:`mavlink`), chosen here, never from the
user's environment. Decoding takes pymavlink message objects (or anything with their attributes);
encoding returns them, ready for ``connection.mav.send``.

Scales and frames (MAVLink ``common.xml``):

=====================  ==========================================  ==============================
message                field                                       here
=====================  ==========================================  ==============================
GLOBAL_POSITION_INT    lat, lon: 1e-7 deg; alt: mm MSL;            ENU m from the scenario origin
                       vx, vy, vz: cm/s north, east, DOWN; hdg cdeg  ENU m/s [east, north, up]
ATTITUDE               roll, pitch, yaw: rad (FRD body, NED)       roll_rad (positive right wing down)
ADSB_VEHICLE           lat, lon 1e-7 deg; altitude mm;             Detection ``adsb``, absolute ENU
                       heading cdeg from north; hor_velocity cm/s;
                       ver_velocity cm/s, positive UP; tslc s
SET_POSITION_TARGET_   vx, vy, vz m/s north, east, down,           from the command's ENU velocity
LOCAL_NED              MAV_FRAME_LOCAL_NED, velocity-only mask
SET_ATTITUDE_TARGET    q [w, x, y, z]: NED from FRD body, ZYX      roll: the bank command; pitch:
                       Euler (yaw, pitch, roll); body_pitch_rate   flight path + q tau; yaw: the
                       rad/s; type_mask ATTITUDE_PITCH_RATE (69)   heading; the pitch-rate command
COMMAND_LONG           DO_CHANGE_SPEED: param1 0 (airspeed),       the command's speed, m/s
                       param2 m/s, param3 -1 (throttle as is)
COLLISION              time_to_minimum_delta s, altitude_ and      from the assessment and track
                       horizontal_minimum_delta m
COMMAND_LONG           DO_SET_MODE: param1 CUSTOM_MODE_ENABLED;    :func:`set_mode`; ArduPilot:
                       param2 ArduPilot's custom mode, or PX4's    :data:`COPTER_MODES`,
                       main mode and param3 its sub mode           :data:`PLANE_MODES`; PX4:
                                                                   :data:`PX4_COPTER_MODES`
HEARTBEAT              custom_mode: ArduPilot's number; PX4's      :func:`mode_name`,
                       ``(main << 16) | (sub << 24)``              :func:`mode_label`
=====================  ==========================================  ==============================

Altitudes: the scenario origin's ``alt_m`` is a height above the WGS84 ellipsoid; GLOBAL_POSITION_INT's
``alt`` and a pressure (QNH) ADS-B altitude are above mean sea level, so the ellipsoidal height is
``alt + geoid_undulation_m`` (:class:`Frame`, default 0: state it for the flying site); a geometric
(GNSS) ADS-B altitude is taken as ellipsoidal already. NED velocities are taken in the ENU frame of the
origin: over the few kilometres of an encounter the two tangent planes differ by under 2 mrad.

Angles: the stack's heading (clockwise from north), flight path (positive up) and roll (positive right
wing down) are NED's Euler yaw, pitch and roll as they are, since NED yaw turns from north toward east
and NED pitch raises the nose: no sign changes, only the quaternion (:func:`quaternion_from_euler`).
"""

from __future__ import annotations

import math

from msgspec import UNSET, Struct
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from uav_aca.schemas import Detection, Header, VehicleState
from uav_aca.schemas.geodetic import Geodetic, enu_from_geodetic, geodetic_from_enu

__all__ = [
    "ADSB", "ATTITUDE_PITCH_RATE", "COPTER_MODES", "FIRMWARES", "MODES", "PLANE_MODES", "PX4_COPTER_MODES",
    "VELOCITY_ONLY", "attitude_target",
    "change_speed", "euler_from_quaternion", "plane_heartbeat", "quaternion_from_euler", "target_attitude",
    "Frame", "Rejected", "adsb_detection", "adsb_vehicle", "collision", "copter_heartbeat",
    "commanded_mode", "global_position_int", "heartbeat", "icao_of", "mavlink", "mode_label", "mode_name",
    "modes_of", "own_state", "px4_custom_mode", "px4_heartbeat", "px4_main_sub", "set_mode", "setpoint_velocity",
    "statustext", "threat_level", "track_id", "velocity_setpoint",
]

ADSB = "adsb"

VELOCITY_ONLY = (mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
                 | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
                 | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE
                 | mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)
"""SET_POSITION_TARGET_LOCAL_NED type mask: fly vx, vy, vz; ignore position, acceleration, yaw (3527)."""

COPTER_MODES = {"guided": 4, "auto": 3, "loiter": 5, "rtl": 6, "brake": 17}
"""ArduCopter custom modes (``mode_mapping_acm``): what MAV_CMD_DO_SET_MODE's param2 and HEARTBEAT's
custom_mode carry."""

PLANE_MODES = {"guided": 15, "auto": 10, "loiter": 12, "rtl": 11, "circle": 1}
"""ArduPlane custom modes (pymavlink's ``mode_mapping_apm``): GUIDED 15, AUTO 10, LOITER 12."""


def px4_custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    """HEARTBEAT's custom_mode of a PX4 main and sub mode (``px4_custom_mode.h``: a union whose bytes 2 and
    3 are the main and the sub mode, so ``(main << 16) | (sub << 24)``; pymavlink's ``interpret_px4_mode``
    decodes it so)."""
    return (main_mode << 16) | (sub_mode << 24)


def px4_main_sub(custom_mode: int) -> tuple[int, int]:
    """(main mode, sub mode) of a PX4 HEARTBEAT's custom_mode (:func:`px4_custom_mode`'s inverse; byte 0
    and 1 are reserved, ignored)."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


PX4_COPTER_MODES = {
    "guided": px4_custom_mode(mavutil.PX4_CUSTOM_MAIN_MODE_OFFBOARD),
    "auto": px4_custom_mode(mavutil.PX4_CUSTOM_MAIN_MODE_AUTO, mavutil.PX4_CUSTOM_SUB_MODE_AUTO_MISSION),
    "loiter": px4_custom_mode(mavutil.PX4_CUSTOM_MAIN_MODE_AUTO, mavutil.PX4_CUSTOM_SUB_MODE_AUTO_LOITER),
    "rtl": px4_custom_mode(mavutil.PX4_CUSTOM_MAIN_MODE_AUTO, mavutil.PX4_CUSTOM_SUB_MODE_AUTO_RTL),
    "position": px4_custom_mode(mavutil.PX4_CUSTOM_MAIN_MODE_POSCTL),
}
"""PX4 multicopter modes as HEARTBEAT's custom_mode, by the edge's names (pymavlink's ``PX4_CUSTOM_*``
constants: main OFFBOARD 6; AUTO 4 with sub MISSION 4, LOITER 3, RTL 5; POSCTL 3, the pilot's stick mode).
``guided`` is OFFBOARD, ``auto`` AUTO.MISSION, ``loiter`` AUTO.LOITER."""

FIRMWARES = {"ardupilot": {"copter": COPTER_MODES, "plane": PLANE_MODES}, "px4": {"copter": PX4_COPTER_MODES}}
"""The custom modes of each ``--firmware`` and ``--vehicle-type`` the edge commands. PX4's fixed wing is
not among them: its OFFBOARD takes attitude setpoints, but its modes and its handling of this edge's type
mask are not implemented nor tried here."""

MODES = FIRMWARES["ardupilot"]
"""ArduPilot's custom modes of each ``--vehicle-type``."""


def modes_of(firmware: str, vehicle_type: str) -> dict:
    """The custom modes of ``firmware`` for ``vehicle_type`` (:data:`FIRMWARES`); ValueError, one line, for a
    pair the edge does not command."""
    if firmware not in FIRMWARES:
        raise ValueError(f"firmware {firmware!r}: not one of {sorted(FIRMWARES)}")
    if vehicle_type not in FIRMWARES[firmware]:
        raise ValueError(f"vehicle type {vehicle_type!r} on {firmware}: the edge commands only "
                         f"{', '.join(sorted(FIRMWARES[firmware]))} there")
    return FIRMWARES[firmware][vehicle_type]


def mode_label(custom_mode: int, modes: dict, firmware: str = "ardupilot") -> str:
    """The name an operator knows a HEARTBEAT's custom_mode by: ArduPilot's mode name (the number when it is
    none of ``modes``), PX4's ``OFFBOARD``, ``MISSION``, ``LOITER``, ``POSCTL``, ... (pymavlink's
    ``interpret_px4_mode``, from the main and sub mode)."""
    if firmware == "px4":
        return mavutil.interpret_px4_mode(0, custom_mode)
    return (mode_name(custom_mode, modes, firmware) or str(custom_mode)).upper()


def mode_name(custom_mode: int, modes: dict, firmware: str = "ardupilot") -> str | None:
    """The name in ``modes`` of a HEARTBEAT's custom_mode, or None (PX4's: by its main and sub mode, the
    reserved low bytes ignored)."""
    if firmware == "px4":
        custom_mode = px4_custom_mode(*px4_main_sub(custom_mode))
    return next((n for n, m in modes.items() if m == custom_mode), None)


ATTITUDE_PITCH_RATE = (mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                       | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
                       | mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE)
"""SET_ATTITUDE_TARGET type mask (69): fly the attitude and the body pitch rate; ignore the roll and yaw
rates (the guidance law commands a bank angle, not a roll rate, and its turns are coordinated) and the
throttle (the law commands a speed, which a throttle needs an engine model to become: it goes as
DO_CHANGE_SPEED to the autopilot's own speed loop, TECS on ArduPlane)."""

_ADSB_POSITION = mavlink.ADSB_FLAGS_VALID_COORDS | mavlink.ADSB_FLAGS_VALID_ALTITUDE
_ADSB_VELOCITY = mavlink.ADSB_FLAGS_VALID_HEADING | mavlink.ADSB_FLAGS_VALID_VELOCITY


class Frame(Struct, frozen=True, kw_only=True):
    """Where the scenario's ENU frame is on the Earth, and how MSL altitudes reach the ellipsoid."""

    origin: Geodetic
    geoid_undulation_m: float = 0.0
    """Height of the geoid (MSL) above the WGS84 ellipsoid at the site, m."""


class Rejected(ValueError):
    """A MAVLink message the edge does not use: its reason names the message and the field."""


# --- in: the own vehicle ---------------------------------------------------------------------------------

def _enu(lat_e7: int, lon_e7: int, height_m: float, frame: Frame) -> list[float]:
    e, n, u = enu_from_geodetic(lat_e7 * 1e-7, lon_e7 * 1e-7, height_m, frame.origin)
    return [float(e), float(n), float(u)]


def _finite(msg, fields: tuple[str, ...], name: str) -> None:
    for f in fields:
        v = getattr(msg, f)
        if not isinstance(v, (int, float)) or not math.isfinite(v):
            raise Rejected(f"{name}: `{f}` is not a finite number")


def own_state(gpi, frame: Frame, *, vehicle: str, stamp_ns: int, seq: int, roll_rad: float = 0.0) -> VehicleState:
    """The own vehicle's state from GLOBAL_POSITION_INT (``roll_rad`` from the latest ATTITUDE)."""
    _finite(gpi, ("lat", "lon", "alt", "vx", "vy", "vz"), "GLOBAL_POSITION_INT")
    if not (abs(gpi.lat) <= 900_000_000 and abs(gpi.lon) <= 1_800_000_000):
        raise Rejected("GLOBAL_POSITION_INT: `lat`/`lon` beyond +-90/180 deg")
    position = _enu(gpi.lat, gpi.lon, gpi.alt * 1e-3 + frame.geoid_undulation_m, frame)
    velocity = [gpi.vy * 1e-2, gpi.vx * 1e-2, -gpi.vz * 1e-2]
    horizontal = math.hypot(velocity[0], velocity[1])
    return VehicleState(
        header=Header(stamp_ns=stamp_ns, seq=seq, source="sim"), vehicle=vehicle, position=position,
        velocity=velocity, speed_mps=math.hypot(horizontal, velocity[2]),
        heading_rad=math.atan2(velocity[0], velocity[1]), flight_path_rad=math.atan2(velocity[2], horizontal),
        roll_rad=float(roll_rad) if math.isfinite(roll_rad) else 0.0, equipped=True)


def global_position_int(position, velocity, frame: Frame, time_boot_ms: int):
    """GLOBAL_POSITION_INT of an ENU state, as an autopilot sends it (the test autopilot's; ``relative_alt``
    above the origin)."""
    lat, lon, h = geodetic_from_enu(*position, frame.origin)
    ve, vn, vu = velocity
    hdg = round(math.degrees(math.atan2(ve, vn)) * 100) % 36000
    return mavlink.MAVLink_global_position_int_message(
        time_boot_ms, round(float(lat) * 1e7), round(float(lon) * 1e7),
        round((float(h) - frame.geoid_undulation_m) * 1e3), round(position[2] * 1e3),
        round(vn * 100), round(ve * 100), round(-vu * 100), hdg)


# --- in: traffic ------------------------------------------------------------------------------------------

def track_id(icao: int) -> str:
    """The track id of an ICAO address: ``icao-`` and six hex digits."""
    return f"icao-{icao:06x}"


def icao_of(track: str) -> int | None:
    """The ICAO address of a :func:`track_id`, or None for a track that did not come from ADS-B."""
    if not track.startswith("icao-"):
        return None
    try:
        return int(track[5:], 16)
    except ValueError:
        return None


def adsb_detection(report, frame: Frame, *, position_std_m: float, velocity_std_mps: float,
                   max_tslc_s: float) -> Detection:
    """A cooperative detection from ADSB_VEHICLE, with the ADS-B sensor's noise figures
    (:class:`schemas.Adsb`: the report is already noisy; the figures tell the tracker how much).

    ``flags`` are honoured: without VALID_COORDS and VALID_ALTITUDE there is no position (rejected);
    without VALID_HEADING and VALID_VELOCITY the detection carries no velocity. A report older than
    ``max_tslc_s`` is rejected; a younger one's position sigma grows by the distance flown since
    (``hor_velocity * tslc``), since its age is only known to the second.
    """
    _finite(report, ("ICAO_address", "lat", "lon", "altitude", "heading", "hor_velocity", "ver_velocity",
                     "tslc", "flags"), "ADSB_VEHICLE")
    if report.flags & _ADSB_POSITION != _ADSB_POSITION:
        raise Rejected("ADSB_VEHICLE: `flags` lack VALID_COORDS and VALID_ALTITUDE")
    if report.tslc > max_tslc_s:
        raise Rejected("ADSB_VEHICLE: `tslc` beyond the oldest report taken")
    if not (abs(report.lat) <= 900_000_000 and abs(report.lon) <= 1_800_000_000):
        raise Rejected("ADSB_VEHICLE: `lat`/`lon` beyond +-90/180 deg")
    geometric = report.altitude_type == mavlink.ADSB_ALTITUDE_TYPE_GEOMETRIC
    height = report.altitude * 1e-3 + (0.0 if geometric else frame.geoid_undulation_m)
    speed = report.hor_velocity * 1e-2
    velocity = UNSET
    if report.flags & _ADSB_VELOCITY == _ADSB_VELOCITY:
        heading = math.radians(report.heading * 1e-2)
        velocity = [speed * math.sin(heading), speed * math.cos(heading), report.ver_velocity * 1e-2]
    return Detection(sensor=ADSB, target_id=track_id(report.ICAO_address),
                     position=_enu(report.lat, report.lon, height, frame), velocity=velocity,
                     position_std_m=math.hypot(position_std_m, speed * report.tslc),
                     velocity_std_mps=velocity_std_mps)


def adsb_vehicle(icao: int, position, velocity, frame: Frame, *, callsign: str = "", tslc: int = 0,
                 flags: int = _ADSB_POSITION | _ADSB_VELOCITY):
    """ADSB_VEHICLE of an ENU state (geometric altitude), as an autopilot forwards it from its receiver."""
    lat, lon, h = geodetic_from_enu(*position, frame.origin)
    ve, vn, vu = velocity
    return mavlink.MAVLink_adsb_vehicle_message(
        icao, round(float(lat) * 1e7), round(float(lon) * 1e7), mavlink.ADSB_ALTITUDE_TYPE_GEOMETRIC,
        round(float(h) * 1e3), round(math.degrees(math.atan2(ve, vn)) * 100) % 36000,
        round(math.hypot(ve, vn) * 100), round(vu * 100), callsign.encode()[:9],
        mavlink.ADSB_EMITTER_TYPE_LIGHT, tslc, flags, 0)


# --- out --------------------------------------------------------------------------------------------------

def velocity_setpoint(velocity_enu, time_boot_ms: int, target_system: int, target_component: int):
    """SET_POSITION_TARGET_LOCAL_NED flying the ENU velocity (velocity-only, MAV_FRAME_LOCAL_NED)."""
    ve, vn, vu = velocity_enu
    return mavlink.MAVLink_set_position_target_local_ned_message(
        time_boot_ms, target_system, target_component, mavlink.MAV_FRAME_LOCAL_NED, VELOCITY_ONLY,
        0.0, 0.0, 0.0, vn, ve, -vu, 0.0, 0.0, 0.0, 0.0, 0.0)


def setpoint_velocity(setpoint) -> list[float] | None:
    """The ENU velocity a velocity-only SET_POSITION_TARGET_LOCAL_NED asks for (the autopilot's side), or None."""
    if setpoint.coordinate_frame != mavlink.MAV_FRAME_LOCAL_NED or setpoint.type_mask != VELOCITY_ONLY:
        return None
    v = [setpoint.vy, setpoint.vx, -setpoint.vz]
    return v if all(math.isfinite(x) for x in v) else None


def quaternion_from_euler(roll_rad: float, pitch_rad: float, yaw_rad: float) -> list[float]:
    """[w, x, y, z] of the rotation NED from FRD body by ZYX Euler angles (yaw, then pitch, then roll)."""
    cr, sr = math.cos(0.5 * roll_rad), math.sin(0.5 * roll_rad)
    cp, sp = math.cos(0.5 * pitch_rad), math.sin(0.5 * pitch_rad)
    cy, sy = math.cos(0.5 * yaw_rad), math.sin(0.5 * yaw_rad)
    return [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy]


def euler_from_quaternion(q) -> tuple[float, float, float]:
    """(roll, pitch, yaw) rad of a unit [w, x, y, z] (:func:`quaternion_from_euler`'s inverse; pitch in
    [-pi/2, pi/2], roll and yaw in (-pi, pi])."""
    w, x, y, z = q
    sin_pitch = max(-1.0, min(1.0, 2.0 * (w * y - z * x)))
    return (math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y)), math.asin(sin_pitch),
            math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


def attitude_target(roll_rad: float, pitch_rad: float, heading_rad: float, pitch_rate_radps: float,
                    time_boot_ms: int, target_system: int, target_component: int):
    """SET_ATTITUDE_TARGET: bank ``roll_rad``, pitch ``pitch_rad``, yaw the heading (clockwise from north,
    NED's yaw), body pitch rate ``pitch_rate_radps`` (:data:`ATTITUDE_PITCH_RATE`: no throttle)."""
    return mavlink.MAVLink_set_attitude_target_message(
        time_boot_ms, target_system, target_component, ATTITUDE_PITCH_RATE,
        quaternion_from_euler(roll_rad, pitch_rad, heading_rad), 0.0, pitch_rate_radps, 0.0, 0.0)


def target_attitude(target) -> tuple[float, float, float, float] | None:
    """(roll, pitch, heading, pitch rate) an :func:`attitude_target` asks for (the autopilot's side), or None
    for another type mask, a quaternion that is not a unit one (1e-3), or a number that is not finite."""
    q = [float(c) for c in target.q]
    if target.type_mask != ATTITUDE_PITCH_RATE or not all(map(math.isfinite, [*q, target.body_pitch_rate])):
        return None
    if abs(math.fsum(c * c for c in q) - 1.0) > 1e-3:
        return None
    return (*euler_from_quaternion(q), float(target.body_pitch_rate))


def change_speed(speed_mps: float, target_system: int, target_component: int):
    """COMMAND_LONG MAV_CMD_DO_CHANGE_SPEED: airspeed (param1 0) ``speed_mps``, throttle unchanged (-1)."""
    return mavlink.MAVLink_command_long_message(
        target_system, target_component, mavlink.MAV_CMD_DO_CHANGE_SPEED, 0, 0, speed_mps, -1, 0, 0, 0, 0)


def threat_level(level: int) -> int:
    """MAV_COLLISION_THREAT_LEVEL of an assessment's: clear -> NONE, proximate -> LOW, conflict or
    emergency -> HIGH."""
    return (mavlink.MAV_COLLISION_THREAT_LEVEL_NONE, mavlink.MAV_COLLISION_THREAT_LEVEL_LOW,
            mavlink.MAV_COLLISION_THREAT_LEVEL_HIGH, mavlink.MAV_COLLISION_THREAT_LEVEL_HIGH)[level]


def collision(icao: int, assessment, own_position, own_velocity, track_position, track_velocity, avoiding: bool):
    """COLLISION for one threatening ADS-B track: the time to closest approach and the horizontal and
    vertical miss there (straight-line extrapolation from the own state and the track)."""
    t = assessment.t_cpa_s
    miss = [(tp + tv * t) - (op + ov * t) for tp, tv, op, ov in
            zip(track_position, track_velocity, own_position, own_velocity)]
    action = mavlink.MAV_COLLISION_ACTION_MOVE_PERPENDICULAR if avoiding else mavlink.MAV_COLLISION_ACTION_REPORT
    return mavlink.MAVLink_collision_message(
        mavlink.MAV_COLLISION_SRC_ADSB, icao, action, threat_level(assessment.threat_level), t,
        abs(miss[2]), math.hypot(miss[0], miss[1]))


def heartbeat():
    """The companion computer's HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER, no autopilot of its own)."""
    return mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID,
                                             0, 0, mavlink.MAV_STATE_ACTIVE, 3)


def _autopilot_heartbeat(mav_type: int, autopilot: int, custom_mode: int):
    return mavlink.MAVLink_heartbeat_message(mav_type, autopilot, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                             custom_mode, mavlink.MAV_STATE_ACTIVE, 3)


def copter_heartbeat(mode: str):
    """An ArduCopter's HEARTBEAT in custom mode ``mode`` (:data:`COPTER_MODES`): the test autopilot's."""
    return _autopilot_heartbeat(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, COPTER_MODES[mode])


def plane_heartbeat(mode: str):
    """An ArduPlane's HEARTBEAT (MAV_TYPE_FIXED_WING) in custom mode ``mode`` (:data:`PLANE_MODES`)."""
    return _autopilot_heartbeat(mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, PLANE_MODES[mode])


def px4_heartbeat(mode: str):
    """A PX4 multicopter's HEARTBEAT (MAV_AUTOPILOT_PX4) in ``mode`` (:data:`PX4_COPTER_MODES`, encoded)."""
    return _autopilot_heartbeat(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, PX4_COPTER_MODES[mode])


def statustext(text: str, severity: int = mavlink.MAV_SEVERITY_NOTICE):
    """STATUSTEXT: at most 50 bytes of ``text`` (MAVLink's limit; longer is cut)."""
    return mavlink.MAVLink_statustext_message(severity, text.encode()[:50])


def set_mode(mode: str, target_system: int, target_component: int, modes: dict = COPTER_MODES,
             firmware: str = "ardupilot"):
    """COMMAND_LONG MAV_CMD_DO_SET_MODE to ``modes[mode]`` (:data:`FIRMWARES`), base mode CUSTOM_MODE_ENABLED:
    ArduPilot's custom mode in param2; PX4's main mode in param2 and sub mode in param3 (PX4's commander
    takes it so, as pymavlink's ``set_mode_px4`` sends it)."""
    main, sub = px4_main_sub(modes[mode]) if firmware == "px4" else (modes[mode], 0)
    return mavlink.MAVLink_command_long_message(
        target_system, target_component, mavlink.MAV_CMD_DO_SET_MODE, 0,
        mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub, 0, 0, 0, 0)


def commanded_mode(cmd, modes: dict, firmware: str = "ardupilot") -> str | None:
    """The name of ``modes`` a DO_SET_MODE (:func:`set_mode`) asks for, the autopilot's side; None for
    another one (no CUSTOM_MODE_ENABLED, a mode not among ``modes``, a number that is not finite)."""
    params = (cmd.param1, cmd.param2, cmd.param3)
    if not all(map(math.isfinite, params)) or not round(cmd.param1) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return None
    custom = px4_custom_mode(round(cmd.param2), round(cmd.param3)) if firmware == "px4" else round(cmd.param2)
    return next((n for n, m in modes.items() if m == custom), None)
