"""The plane's MAVLink: the attitude quaternion, type mask and modes in the codec, the edge's attitude targets."""

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from pymavlink import mavutil
from pymavlink.quaternion import Quaternion

from uav_aca.schemas import AvoidanceCommand, Header, load_scenario
from uav_aca.schemas.geodetic import Geodetic
from uav_aca.services.mavlink import autopilot, codec, edge
from uav_aca.services.mavlink.codec import Frame, mavlink
from uav_aca.services.mavlink.edge import EdgeConfig, EdgeState

FRAME = Frame(origin=Geodetic(lat_deg=52.0, lon_deg=5.0, alt_m=0.0))
CONFIG = EdgeConfig(vehicle="uav2", frame=FRAME, dt_ns=50_000_000, end_ns=10_000_000_000, vehicle_type="plane",
                    tau_s=2.0)
S = 1_000_000_000


def rotate(q, vector):
    """``vector`` (body) in NED by the unit quaternion [w, x, y, z]."""
    w, x, y, z = q
    px, py, pz = vector
    # v' = v + 2 w (u x v) + 2 u x (u x v), u = (x, y, z)
    cx, cy, cz = y * pz - z * py, z * px - x * pz, x * py - y * px
    ccx, ccy, ccz = y * cz - z * cy, z * cx - x * cz, x * cy - y * cx
    return [px + 2 * (w * cx + ccx), py + 2 * (w * cy + ccy), pz + 2 * (w * cz + ccz)]


def test_quaternion_heading_east_is_yaw_90_and_nose_east():
    q = codec.quaternion_from_euler(0.0, 0.0, math.radians(90.0))
    assert q == pytest.approx([math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)])
    assert rotate(q, [1.0, 0.0, 0.0]) == pytest.approx([0.0, 1.0, 0.0], abs=1e-12)  # nose: NED east


def test_quaternion_right_bank_drops_the_right_wing_and_pitch_raises_the_nose():
    # Right wing (body +y) down: NED +z. Nose up 10 deg heading north: NED -z component.
    q = codec.quaternion_from_euler(math.radians(30.0), 0.0, 0.0)
    assert rotate(q, [0.0, 1.0, 0.0]) == pytest.approx([0.0, math.cos(math.radians(30)), 0.5])
    q = codec.quaternion_from_euler(0.0, math.radians(10.0), 0.0)
    assert rotate(q, [1.0, 0.0, 0.0]) == pytest.approx([math.cos(math.radians(10)), 0.0, -math.sin(math.radians(10))])


angles = st.tuples(st.floats(-3.1, 3.1), st.floats(-1.5, 1.5), st.floats(-3.1, 3.1))


@settings(max_examples=80, deadline=None)
@given(angles)
def test_quaternion_round_trip_and_pymavlink_agree(rpy):
    q = codec.quaternion_from_euler(*rpy)
    assert math.fsum(c * c for c in q) == pytest.approx(1.0)
    assert codec.euler_from_quaternion(q) == pytest.approx(rpy, abs=1e-9)
    theirs = Quaternion(list(rpy)).q  # pymavlink's own (w, x, y, z), same sign convention w > 0 or not
    sign = 1.0 if theirs[0] * q[0] + sum(a * b for a, b in zip(theirs[1:], q[1:])) >= 0 else -1.0
    assert [sign * c for c in theirs] == pytest.approx(q, abs=1e-9)


def test_attitude_target_type_mask_and_fields():
    msg = codec.attitude_target(0.3, 0.05, math.radians(90.0), -0.02, 1234, 1, 1)
    # Ignored: body roll rate (bit 0), body yaw rate (bit 2), throttle (bit 6); flown: attitude, pitch rate.
    assert msg.type_mask == 0b1000101 == 69
    assert not msg.type_mask & mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
    assert not msg.type_mask & mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
    assert (msg.time_boot_ms, msg.body_pitch_rate, msg.body_roll_rate, msg.thrust) == (1234, -0.02, 0.0, 0.0)
    link = mavlink.MAVLink(None, srcSystem=1, srcComponent=mavlink.MAV_COMP_ID_ONBOARD_COMPUTER)
    raw = msg.pack(link)
    assert raw[0] == 0xFD
    back = link.decode(bytearray(raw))
    # float32 on the wire: within 1e-7 rad.
    assert codec.target_attitude(back) == pytest.approx((0.3, 0.05, math.radians(90.0), -0.02), abs=1e-6)


def test_target_attitude_refuses_other_masks_non_unit_quaternions_and_nan():
    msg = codec.attitude_target(0.3, 0.05, 0.0, 0.01, 0, 1, 1)
    msg.type_mask = codec.ATTITUDE_PITCH_RATE | mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
    assert codec.target_attitude(msg) is None
    msg = codec.attitude_target(0.3, 0.05, 0.0, 0.01, 0, 1, 1)
    msg.q = [2.0 * c for c in msg.q]
    assert codec.target_attitude(msg) is None
    msg = codec.attitude_target(0.3, 0.05, 0.0, math.nan, 0, 1, 1)
    assert codec.target_attitude(msg) is None


def test_plane_modes_heartbeat_and_change_speed():
    # ArduPlane's numbers as pymavlink maps them.
    for name, number in codec.PLANE_MODES.items():
        assert mavutil.mode_mapping_apm[number] == name.upper()
    hb = codec.plane_heartbeat("guided")
    assert (hb.type, hb.autopilot, hb.custom_mode) == (mavlink.MAV_TYPE_FIXED_WING,
                                                        mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 15)
    mode = codec.set_mode("auto", 1, 1, codec.PLANE_MODES)
    assert (mode.command, mode.param2) == (mavlink.MAV_CMD_DO_SET_MODE, 10)
    speed = codec.change_speed(38.5, 1, 1)
    assert (speed.command, speed.param1, speed.param2, speed.param3) == (mavlink.MAV_CMD_DO_CHANGE_SPEED, 0, 38.5, -1)


def test_unknown_vehicle_type_is_refused():
    with pytest.raises(ValueError, match="vehicle type 'boat'"):
        EdgeConfig(vehicle="uav2", frame=FRAME, dt_ns=1, end_ns=1, vehicle_type="boat")


# --- the edge ----------------------------------------------------------------------------------------------

def from_(msg, system=1, component=mavlink.MAV_COMP_ID_AUTOPILOT1):
    link = mavlink.MAVLink(None, srcSystem=system, srcComponent=component)
    return link.decode(bytearray(msg.pack(link)))


def flying(boot_ms=70_000):
    """The edge with the plane's HEARTBEAT and one own state: east at 40 m/s, climbing 2 m/s."""
    state = EdgeState()
    for msg in (codec.plane_heartbeat("auto"),
                codec.global_position_int([0.0, 0.0, 1000.0], [40.0, 0.0, 2.0], FRAME, boot_ms)):
        state, _, _ = edge.receive(state, from_(msg), CONFIG, 0)
    return state


def command(mode, roll=0.2, q=0.01, speed=40.0, stamp_ns=0):
    return AvoidanceCommand(header=Header(stamp_ns=stamp_ns, seq=0, source="avoidance"), vehicle="uav2", mode=mode,
                            velocity=[40.0, 5.0, 0.0], roll_cmd_rad=roll, pitch_rate_cmd_radps=q, speed_cmd_mps=speed,
                            threat_track_id="icao-a1b2c3")


def test_plane_avoidance_attitude_targets_speed_and_modes():
    state = flying()
    state, mav = edge.command(state, command("avoid", stamp_ns=100_000_000), CONFIG)
    assert [m.get_type() for m in mav] == ["COMMAND_LONG", "STATUSTEXT", "SET_ATTITUDE_TARGET", "COMMAND_LONG"]
    assert mav[0].param2 == 15  # GUIDED
    target = mav[2]
    assert target.time_boot_ms == 70_100  # the autopilot time of the state it answers
    gamma = math.atan2(2.0, 40.0)
    roll, pitch, yaw, q = codec.target_attitude(target)
    assert (roll, pitch, yaw, q) == pytest.approx((0.2, gamma + 0.01 * 2.0, math.radians(90.0), 0.01))
    assert (mav[3].command, mav[3].param2) == (mavlink.MAV_CMD_DO_CHANGE_SPEED, 40.0)
    # A speed within 0.5 m/s is not sent again; one that has moved is.
    state, mav = edge.command(state, command("avoid", speed=40.4), CONFIG)
    assert [m.get_type() for m in mav] == ["SET_ATTITUDE_TARGET"]
    state, mav = edge.command(state, command("avoid", speed=39.4), CONFIG)
    assert [m.get_type() for m in mav] == ["SET_ATTITUDE_TARGET", "COMMAND_LONG"] and mav[1].param2 == 39.4
    # The re-send is the attitude target, stamped with the latest state's time.
    state = edge.sent_setpoint(state, mav, 0)
    state, mav = edge.timer(state, CONFIG, S // 10)
    assert [m.get_type() for m in mav] == ["HEARTBEAT", "SET_ATTITUDE_TARGET"]
    assert mav[1].time_boot_ms == 70_000
    # Rejoined: AUTO (10), the speed forgotten.
    state, mav = edge.command(state, command("nominal"), CONFIG)
    assert mav[0].param2 == 10 and mav[1].text == "DAA: route rejoined, AUTO"
    assert state.attitude is None and state.speed_mps is None


def test_plane_override_and_stale_link_use_arduplane_modes():
    state, _ = edge.command(flying(), command("avoid"), CONFIG)
    state, _, _ = edge.receive(state, from_(codec.plane_heartbeat("guided")), CONFIG, 0)
    assert state.guided_seen
    state, _, mav = edge.receive(state, from_(codec.plane_heartbeat("rtl")), CONFIG, 0)
    assert state.mode == "overridden" and mav[0].text == "DAA: RTL taken over, standing by"
    state, _, _ = edge.receive(state, from_(codec.plane_heartbeat("auto")), CONFIG, 0)
    assert state.mode == "mission"
    state, mav = edge.timer(state, CONFIG, 3 * S)  # no GLOBAL_POSITION_INT for 2 s: LOITER (12)
    assert state.mode == "contingency" and [m.param2 for m in mav if m.get_type() == "COMMAND_LONG"] == [12]


def test_plane_command_with_a_nan_is_not_flown():
    state = flying()
    for bad in (command("avoid", roll=math.nan), command("avoid", q=math.inf), command("avoid", speed=math.nan)):
        assert edge.command(state, bad, CONFIG) == (state, [])


# --- the test autopilot's plane ------------------------------------------------------------------------------

PAPER = load_scenario(Path(__file__).parents[1] / "deploy" / "scenarios" / "paper_geodetic.toml")


def plane():
    return autopilot.Plane(autopilot.config_from_scenario(PAPER, vehicle_type="plane"))


def fly(craft, mode, seconds, t0=0.0, target=None):
    """``seconds`` of ``mode``; ``target`` (an attitude target) received at every step."""
    for k in range(round(seconds / 0.05)):
        if target is not None:
            assert craft.setpoint(target, t0 + k * 0.05)
        craft.step(mode, t0 + k * 0.05)


def test_plane_guided_flies_the_target_bank_then_levels_after_3_s_silent():
    craft = plane()
    target = codec.attitude_target(math.radians(20.0), 0.0, craft.heading, 0.0, 0, 1, 1)
    assert craft.setpoint(from_(target), 0.0)
    fly(craft, "guided", 2.9)
    # The 0.5 s roll lag settled to within exp(-2.9 / 0.5) = 0.3 %; a coordinated turn at 20 deg of bank and
    # 40 m/s: g tan(20 deg) / 40 = 0.0892 rad/s.
    assert craft.roll == pytest.approx(math.radians(20.0), rel=4e-3)
    heading = craft.heading
    craft.step("guided", 2.9)
    assert craft.heading - heading == pytest.approx(9.80665 * math.tan(math.radians(20.0)) / 40.0 * 0.05, rel=5e-3)
    fly(craft, "guided", 3.0, t0=3.05)  # silent for over 3 s: wings level
    assert abs(craft.roll) < math.radians(1.0)


def test_plane_guided_pitch_rate_and_speed_and_refusals():
    craft = plane()
    assert craft.command(from_(codec.change_speed(35.0, 1, 1)), "guided")
    climb = from_(codec.attitude_target(0.0, 0.05, craft.heading, 0.02, 0, 1, 1))
    fly(craft, "guided", 1.0, target=climb)
    assert craft.gamma == pytest.approx(0.02, rel=1e-6)  # q = 0.02 rad/s (float32) for 1 s
    level = from_(codec.attitude_target(0.0, 0.02, craft.heading, 0.0, 0, 1, 1))
    fly(craft, "guided", 9.0, t0=1.0, target=level)  # 10 s of the 3 s speed lag: 40 -> 35 + 5 exp(-10 / 3)
    assert craft.speed == pytest.approx(35.0 + 5.0 * math.exp(-10.0 / 3.0), rel=1e-9)
    nan = codec.attitude_target(0.0, 0.0, 0.0, 0.0, 0, 1, 1)
    nan.type_mask = 0
    assert not craft.setpoint(nan, 0.0)
    assert not craft.command(from_(codec.set_mode("auto", 1, 1, codec.PLANE_MODES)), "guided")


def test_plane_auto_rejoins_its_route_and_loiter_circles():
    craft = plane()
    craft.p = craft.p + np.array([0.0, 200.0, 0.0])  # 200 m north of the eastward leg
    fly(craft, "auto", 60.0)
    assert abs(craft.p[1]) < 5.0 and abs(craft.p[2] - 1000.0) < 1.0
    assert math.degrees(craft.heading) == pytest.approx(90.0, abs=1.0)
    fly(craft, "loiter", 30.0)
    assert craft.roll == pytest.approx(math.radians(30.0), abs=1e-6)  # the bank limit: a circle
