"""The MAVLink edge's pure core, message by message: what it publishes, what it sends, what it ignores."""

import math
from pathlib import Path

import pytest

from uav_aca.schemas import Assessment, AvoidanceCommand, ConflictAssessment, Header
from uav_aca.schemas.geodetic import Geodetic
from uav_aca.services.mavlink import codec, edge
from uav_aca.services.mavlink.codec import Frame, mavlink
from uav_aca.services.mavlink.edge import EdgeConfig, EdgeState

FRAME = Frame(origin=Geodetic(lat_deg=52.0, lon_deg=5.0, alt_m=0.0))
CONFIG = EdgeConfig(vehicle="uav2", frame=FRAME, dt_ns=50_000_000, end_ns=1_000_000_000)
S = 1_000_000_000


def near(x):
    """Within the codec's quantisation (1e-7 deg is 1.1 cm)."""
    return pytest.approx(x, abs=0.02)


def from_(msg, system=1, component=mavlink.MAV_COMP_ID_AUTOPILOT1):
    """``msg`` as received: packed and decoded, so it carries its sender."""
    link = mavlink.MAVLink(None, srcSystem=system, srcComponent=component)
    return link.decode(bytearray(msg.pack(link)))


def heartbeat(**kw):
    return from_(codec.copter_heartbeat("auto"), **kw)


def gpi(boot_ms, east=0.0, **kw):
    return from_(codec.global_position_int([east, 0.0, 100.0], [15.0, 0.0, 0.0], FRAME, boot_ms), **kw)


def run(state, *msgs, now=0):
    bus, mav = [], []
    for m in msgs:
        state, b, a = edge.receive(state, m, CONFIG, now)
        bus += b
        mav += a
    return state, bus, mav


def command(stamp_ns, mode, velocity=(0.0, 15.0, 0.0)):
    return AvoidanceCommand(header=Header(stamp_ns=stamp_ns, seq=0, source="avoidance"), vehicle="uav2", mode=mode,
                            velocity=list(velocity), roll_cmd_rad=0.0, pitch_rate_cmd_radps=0.0, speed_cmd_mps=15.0,
                            threat_track_id="icao-a1b2c3")


def test_stamps_come_from_time_boot_ms_on_the_tick_grid():
    state, bus, _ = run(EdgeState(), heartbeat(), gpi(70_000), gpi(70_100, east=1.5), gpi(70_149), gpi(70_120))
    truths = [m for slot, m in bus if slot.topic == "truth"]
    # t = 0 at the first state; 100 ms -> tick 2; 149 ms -> tick 3 (rounded); 120 ms again tick 2: ignored.
    assert [t.header.stamp_ns for t in truths] == [0, 100_000_000, 150_000_000]
    assert truths[1].position[0] == near(1.5) and truths[1].header.source == "sim"
    assert state.ignored[edge.OLD_TICK] == 1


def test_adsb_joins_the_next_own_state_and_flags_are_honoured():
    report = codec.adsb_vehicle(0xA1B2C3, [500.0, 30.0, 110.0], [-25.0, 0.0, 0.0], FRAME)
    invalid = codec.adsb_vehicle(0x00BEEF, [500.0, 30.0, 110.0], [-25.0, 0.0, 0.0], FRAME, flags=0)
    state, bus, _ = run(EdgeState(), heartbeat(), gpi(1000), from_(report), from_(invalid), gpi(1050), gpi(1100))
    scans = [m for slot, m in bus if slot.topic == "detections"]
    assert [s.scan for s in scans] == [False, True, False]
    det = scans[1].detections[0]
    assert det.target_id == "icao-a1b2c3" and det.position == near([500.0, 30.0, 110.0])
    assert scans[1].header.source == "perception" and scans[1].observer_position == near([0.0, 0.0, 100.0])
    assert state.ignored["ADSB_VEHICLE: `flags` lack VALID_COORDS and VALID_ALTITUDE"] == 1
    # A receiver of its own on the autopilot's system (MAV_COMP_ID_ADSB) is heard too.
    state, bus, _ = run(state, from_(report, component=mavlink.MAV_COMP_ID_ADSB), gpi(1150))
    assert bus[-1][1].detections[0].target_id == "icao-a1b2c3"


def test_garbage_other_systems_and_components_are_ignored_and_counted():
    bad = mavlink.MAVLink_bad_data(bytearray(b"\x00\x01"), "junk")
    state, bus, _ = run(EdgeState(), gpi(0), heartbeat(), bad, heartbeat(system=2), gpi(50, system=2),
                        gpi(100, component=mavlink.MAV_COMP_ID_CAMERA))
    assert bus == [] and state.system == 1
    assert state.ignored == {edge.BEFORE_AUTOPILOT: 1, edge.GARBAGE: 1, edge.IGNORED_SYSTEM: 2,
                             edge.IGNORED_COMPONENT: 1}


def test_avoidance_switches_to_guided_with_setpoints_and_back_to_auto():
    state, _, _ = run(EdgeState(), heartbeat(), gpi(5000))
    state, mav = edge.command(state, command(0, "avoid"), CONFIG)
    kinds = [m.get_type() for m in mav]
    assert kinds == ["COMMAND_LONG", "STATUSTEXT", "SET_POSITION_TARGET_LOCAL_NED"]
    assert mav[0].param2 == codec.COPTER_MODES["guided"] and mav[2].time_boot_ms == 5000
    assert (mav[2].vx, mav[2].vy) == (15.0, 0.0)  # north 15 m/s: the ENU [0, 15, 0]
    state, mav = edge.command(state, command(0, "return"), CONFIG)
    assert [m.get_type() for m in mav] == ["SET_POSITION_TARGET_LOCAL_NED"] and state.mode == "guided"
    state, mav = edge.command(state, command(0, "contingency"), CONFIG)  # flown while the stack has the vehicle
    assert [m.get_type() for m in mav] == ["SET_POSITION_TARGET_LOCAL_NED"] and state.mode == "guided"
    state, mav = edge.command(state, command(0, "nominal"), CONFIG)
    assert [m.get_type() for m in mav] == ["COMMAND_LONG", "STATUSTEXT"] and mav[0].param2 == codec.COPTER_MODES["auto"]
    assert state.mode == "mission"
    assert edge.command(state, command(0, "contingency"), CONFIG) == (state, [])  # the mission is the fallback
    state, mav = edge.command(state, command(0, "avoid", velocity=(math.nan, 0.0, 0.0)), CONFIG)
    assert mav == [] and state.mode == "mission"


def test_timer_heartbeat_at_1_hz_setpoint_resent_and_stale_link():
    state, _, _ = run(EdgeState(), heartbeat(), gpi(5000), now=0)
    state, mav = edge.timer(state, CONFIG, 0)
    assert [m.get_type() for m in mav] == ["HEARTBEAT"]
    state, _ = edge.command(state, command(0, "avoid"), CONFIG)
    state = edge.sent_setpoint(state, [codec.velocity_setpoint([0, 1, 0], 0, 1, 1)], 0)
    state, mav = edge.timer(state, CONFIG, S // 20)
    assert mav == []  # 50 ms: neither a heartbeat nor a setpoint is due
    state, mav = edge.timer(state, CONFIG, S // 10)
    assert [m.get_type() for m in mav] == ["SET_POSITION_TARGET_LOCAL_NED"]
    state, mav = edge.timer(state, CONFIG, 2 * S + 1)  # no GLOBAL_POSITION_INT for 2 s
    assert [m.get_type() for m in mav] == ["HEARTBEAT", "COMMAND_LONG", "STATUSTEXT"]
    assert mav[1].param2 == codec.COPTER_MODES["loiter"] and state.mode == "contingency"
    assert edge.command(state, command(0, "avoid"), CONFIG)[1] == []  # no setpoints over a stale link
    state, _, mav = edge.receive(state, gpi(5100), CONFIG, 3 * S)
    assert [m.get_type() for m in mav] == ["STATUSTEXT", "COMMAND_LONG"] and state.mode == "mission"


def test_collision_per_threatening_track_on_change_and_every_second():
    report = codec.adsb_vehicle(0xA1B2C3, [500.0, 30.0, 110.0], [-25.0, 0.0, 0.0], FRAME)
    state, _, _ = run(EdgeState(), heartbeat(), gpi(0), from_(report), gpi(50))

    def assess(level, now):
        a = Assessment(track_id="icao-a1b2c3", conflict=level >= 2, t_cpa_s=12.5, d_cpa_m=31.6, threat_level=level,
                       reserve_m=170.0)
        other = Assessment(track_id="T9", conflict=True, t_cpa_s=1.0, d_cpa_m=1.0, threat_level=2, reserve_m=170.0)
        msg = ConflictAssessment(header=Header(stamp_ns=0, seq=0, source="conflict"), vehicle="uav2",
                                 assessments=[a, other])
        return edge.assessment(state, msg, CONFIG, now)

    state, mav = assess(2, 0)
    assert [(m.id, m.threat_level) for m in mav] == [(0xA1B2C3, mavlink.MAV_COLLISION_THREAT_LEVEL_HIGH)]
    assert mav[0].horizontal_minimum_delta == near(30.0) and mav[0].altitude_minimum_delta == near(10.0)
    assert assess(2, S // 2)[1] == []  # the same level within the second
    state, mav = assess(2, S)
    assert len(mav) == 1
    state, mav = assess(0, S + 1)  # cleared: one last NONE, then nothing
    assert [m.threat_level for m in mav] == [mavlink.MAV_COLLISION_THREAT_LEVEL_NONE]
    assert assess(0, 3 * S)[1] == []


def test_done_at_the_scenario_duration_in_the_autopilots_time():
    state, _, _ = run(EdgeState(), heartbeat(), gpi(0), gpi(970))
    assert not edge.done(state, CONFIG)
    state, _, _ = run(state, gpi(1000))
    assert edge.done(state, CONFIG)


def test_up_mavlink_refuses_a_scenario_it_cannot_fly_before_starting_anything():
    from uav_aca.services.launch import LaunchError, up_mavlink

    scenarios = Path(__file__).parent.parent / "deploy" / "scenarios"
    with pytest.raises(LaunchError, match="has no `origin`"):
        up_mavlink(str(scenarios / "paper.toml"), "udpin:127.0.0.1:9")
    with pytest.raises(LaunchError, match="'uav1' is not an equipped vehicle"):
        up_mavlink(str(scenarios / "paper_geodetic.toml"), "udpin:127.0.0.1:9", vehicle="uav1")
    with pytest.raises(LaunchError, match="2 equipped vehicles"):
        up_mavlink(str(scenarios / "two_equipped.toml"), "udpin:127.0.0.1:9")


def test_the_pilot_taking_over_is_never_overruled():
    state, _, _ = run(EdgeState(), heartbeat(), gpi(5000))
    state, _ = edge.command(state, command(0, "avoid"), CONFIG)
    # Still AUTO: the request is on its way, or lost, or refused: asked again at each HEARTBEAT until taken.
    for _ in range(2):
        state, _, mav = run(state, heartbeat())
        assert state.mode == "guided" and [(m.get_type(), m.command, m.param2) for m in mav] == [
            ("COMMAND_LONG", mavlink.MAV_CMD_DO_SET_MODE, codec.COPTER_MODES["guided"])]
    state, _, _ = run(state, from_(codec.copter_heartbeat("guided")))
    state, _, mav = run(state, from_(codec.copter_heartbeat("loiter")))  # the pilot's switch
    assert state.mode == "overridden" and [m.text for m in mav] == ["DAA: LOITER taken over, standing by"]
    assert edge.command(state, command(0, "avoid"), CONFIG)[1] == []
    assert edge.command(state, command(0, "nominal"), CONFIG)[1] == []
    assert edge.timer(state, CONFIG, 0)[1][0].get_type() == "HEARTBEAT" and len(edge.timer(state, CONFIG, 0)[1]) == 1
    state, _, _ = run(state, heartbeat())  # back in AUTO: the edge may avoid again
    state, mav = edge.command(state, command(0, "avoid"), CONFIG)
    assert state.mode == "guided" and mav[0].param2 == codec.COPTER_MODES["guided"]
