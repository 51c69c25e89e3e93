"""`--firmware px4`: PX4's custom_mode encoding, its DO_SET_MODE, the setpoint before OFFBOARD, the HEARTBEAT
decoded for the pilot's last word, the refusal of a PX4 plane, and the test autopilot's PX4 OFFBOARD rules."""

import dataclasses
import subprocess
import sys
import threading
import time
from pathlib import Path

import msgspec
import pytest
from pymavlink import mavutil

from uav_aca.services.mavlink import autopilot, codec, edge, link
from uav_aca.services.mavlink.codec import mavlink
from uav_aca.services.mavlink.edge import EdgeConfig, EdgeState
from test_mavlink_edge import CONFIG, FRAME, command, from_, gpi
from test_mavlink_up import free_udp_port

PX4 = dataclasses.replace(CONFIG, firmware="px4")
S_50 = 50_000_000
"""One tick."""
SCENARIOS = Path(__file__).resolve().parent.parent / "deploy" / "scenarios"


def test_px4_custom_mode_round_trip_and_px4_custom_mode_h_numbers():
    for main in range(1, 9):
        for sub in range(0, 9):
            custom = codec.px4_custom_mode(main, sub)
            assert codec.px4_main_sub(custom) == (main, sub)
            assert custom == main * 65536 + sub * 16777216  # bytes 2 and 3 of px4_custom_mode.h's union
    assert codec.px4_main_sub(codec.px4_custom_mode(4, 4) | 0xFFFF) == (4, 4)  # the reserved low bytes
    # px4_custom_mode.h: OFFBOARD main 6; AUTO main 4 with MISSION 4, LOITER 3, RTL 5; POSCTL 3.
    assert codec.PX4_COPTER_MODES == {"guided": 6 << 16, "auto": (4 << 16) | (4 << 24),
                                      "loiter": (4 << 16) | (3 << 24), "rtl": (4 << 16) | (5 << 24),
                                      "position": 3 << 16}
    labels = {name: codec.mode_label(custom, codec.PX4_COPTER_MODES, "px4")
              for name, custom in codec.PX4_COPTER_MODES.items()}
    assert labels == {"guided": "OFFBOARD", "auto": "MISSION", "loiter": "LOITER", "rtl": "RTL", "position": "POSCTL"}
    # pymavlink's own table agrees on what DO_SET_MODE carries.
    for name, px4_name in (("guided", "OFFBOARD"), ("auto", "MISSION"), ("loiter", "LOITER"), ("rtl", "RTL")):
        _, main, sub = mavutil.px4_map[px4_name]
        assert codec.px4_main_sub(codec.PX4_COPTER_MODES[name]) == (main, sub)


def test_px4_set_mode_heartbeat_and_their_decoding():
    for name in codec.PX4_COPTER_MODES:
        cmd = from_(codec.set_mode(name, 1, 1, codec.PX4_COPTER_MODES, "px4"))
        main, sub = codec.px4_main_sub(codec.PX4_COPTER_MODES[name])
        assert (cmd.command, cmd.param1, cmd.param2, cmd.param3) == (
            mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub)
        assert codec.commanded_mode(cmd, codec.PX4_COPTER_MODES, "px4") == name
        hb = from_(codec.px4_heartbeat(name))
        assert hb.autopilot == mavlink.MAV_AUTOPILOT_PX4 and hb.custom_mode == codec.PX4_COPTER_MODES[name]
        assert codec.mode_name(hb.custom_mode, codec.PX4_COPTER_MODES, "px4") == name
        assert mavutil.mode_string_v10(hb) == codec.mode_label(hb.custom_mode, codec.PX4_COPTER_MODES, "px4")
    # An ArduCopter GUIDED (param2 4, param3 0) is PX4's AUTO with no sub mode: none of the edge's modes.
    ardu = from_(codec.set_mode("guided", 1, 1))
    assert codec.commanded_mode(ardu, codec.PX4_COPTER_MODES, "px4") is None
    assert codec.commanded_mode(ardu, codec.COPTER_MODES) == "guided"
    no_flag = mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 0, 6, 0, 0, 0, 0, 0)
    assert codec.commanded_mode(no_flag, codec.PX4_COPTER_MODES, "px4") is None
    assert codec.mode_name(codec.COPTER_MODES["guided"], codec.PX4_COPTER_MODES, "px4") is None


def px4_run(state, *msgs):
    mav = []
    for m in msgs:
        state, _, out = edge.receive(state, m, PX4, 0)
        mav += out
    return state, mav


def test_px4_setpoint_goes_before_offboard_and_the_mission_streams_the_own_velocity():
    state, _ = px4_run(EdgeState(), from_(codec.px4_heartbeat("auto")), gpi(5000))
    # In AUTO.MISSION the timer streams the own velocity (PX4's offboard signal), ArduPilot's does not.
    state, mav = edge.timer(state, PX4, 1)
    setpoints = [m for m in mav if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    assert len(setpoints) == 1 and codec.setpoint_velocity(setpoints[0]) == pytest.approx([15.0, 0.0, 0.0], abs=0.02)
    assert [m.get_type() for m in edge.timer(state, PX4, 50_000_000)[1]] == []  # not before the period
    ardu, _, _ = edge.receive(EdgeState(), from_(codec.copter_heartbeat("auto")), CONFIG, 0)
    ardu, _, _ = edge.receive(ardu, gpi(5000), CONFIG, 0)
    assert [m.get_type() for m in edge.timer(ardu, CONFIG, 1)[1]] == ["HEARTBEAT"]
    # Entering avoidance: the setpoint, then OFFBOARD (main 6 in param2, sub 0 in param3), then the text.
    state, mav = edge.command(state, command(0, "avoid"), PX4)
    assert [m.get_type() for m in mav] == ["SET_POSITION_TARGET_LOCAL_NED", "COMMAND_LONG", "STATUSTEXT"]
    assert (mav[1].param2, mav[1].param3) == (mavutil.PX4_CUSTOM_MAIN_MODE_OFFBOARD, 0)
    assert mav[2].text == "DAA: avoiding icao-a1b2c3, OFFBOARD" and state.mode == "guided"
    # ArduPilot's order is unchanged: GUIDED, the text, the setpoint.
    _, mav = edge.command(ardu, command(0, "avoid"), CONFIG)
    assert [m.get_type() for m in mav] == ["COMMAND_LONG", "STATUSTEXT", "SET_POSITION_TARGET_LOCAL_NED"]
    # Rejoined: AUTO.MISSION (main 4, sub 4).
    state, mav = edge.command(state, command(S_50, "nominal"), PX4)
    assert [(m.param2, m.param3) for m in mav if m.get_type() == "COMMAND_LONG"] == [(4, 4)]
    assert mav[-1].text == "DAA: route rejoined, MISSION" and state.mode == "mission"


def test_px4_heartbeat_decoded_for_the_pilots_last_word_and_the_stale_link_loiters():
    state, _ = px4_run(EdgeState(), from_(codec.px4_heartbeat("auto")), gpi(5000))
    state, _ = edge.command(state, command(0, "avoid"), PX4)
    state, mav = px4_run(state, from_(codec.px4_heartbeat("auto")))  # on its way, lost or refused: asked again
    assert state.mode == "guided" and not state.guided_seen
    assert [(m.get_type(), m.param2, m.param3) for m in mav] == [("COMMAND_LONG", 6, 0)]  # OFFBOARD, the PX4 way
    # OFFBOARD as PX4 says it, with its reserved low bytes set: seen.
    state, _ = px4_run(state, from_(codec._autopilot_heartbeat(
        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, codec.PX4_COPTER_MODES["guided"] | 0x00FF)))
    assert state.guided_seen
    state, mav = px4_run(state, from_(codec.px4_heartbeat("position")))  # the pilot's POSCTL
    assert state.mode == "overridden" and [m.text for m in mav] == ["DAA: POSCTL taken over, standing by"]
    assert edge.command(state, command(0, "avoid"), PX4)[1] == []
    state, _ = px4_run(state, from_(codec.px4_heartbeat("auto")))  # back in AUTO.MISSION
    assert state.mode == "mission"
    state, mav = edge.timer(state, PX4, 10 * S_50 * 20)  # no GLOBAL_POSITION_INT for 10 s: AUTO.LOITER
    modes = [(m.param2, m.param3) for m in mav if m.get_type() == "COMMAND_LONG"]
    assert modes == [(4, 3)] and "DAA: MAVLink stale, LOITER" in [m.text for m in mav if m.get_type() == "STATUSTEXT"]


def test_px4_plane_is_refused_by_the_config_and_the_command_lines():
    with pytest.raises(ValueError, match="vehicle type 'plane' on px4"):
        dataclasses.replace(PX4, vehicle_type="plane")
    with pytest.raises(ValueError, match="firmware 'inav'"):
        dataclasses.replace(CONFIG, firmware="inav")
    scenario = str(SCENARIOS / "paper_geodetic.toml")
    for argv in (["up", scenario, "--mavlink", "udpin:127.0.0.1:9"], ["autopilot", scenario],
                 ["service", "mavlink", "--scenario", scenario, "--endpoint", "udpin:127.0.0.1:9"]):
        done = subprocess.run([sys.executable, "-m", "uav_aca.services.cli", *argv, "--firmware", "px4",
                               "--vehicle-type", "plane"], capture_output=True, text=True, timeout=60)
        lines = done.stderr.strip().splitlines()
        assert done.returncode == 2 and len(lines) == 1, done.stderr
        assert "vehicle type 'plane' on px4: the edge commands only copter there" in lines[0]


def test_old_edge_config_metadata_decodes_as_ardupilot():
    old = msgspec.json.decode(msgspec.json.encode(CONFIG), type=dict)
    del old["firmware"]  # what a recording made before --firmware holds
    assert msgspec.json.decode(msgspec.json.encode(old), type=EdgeConfig) == CONFIG
    assert msgspec.json.decode(msgspec.json.encode(PX4), type=EdgeConfig).firmware == "px4"


@pytest.mark.timeout(60)
def test_px4_autopilot_refuses_offboard_without_setpoints_and_leaves_it_when_they_stop():
    port = free_udp_port()
    config = autopilot.AutopilotConfig(
        frame=FRAME, position=[0.0, 0.0, 100.0], velocity=[5.0, 0.0, 0.0], waypoint=[900.0, 0.0, 100.0],
        intruder_position=[5000.0, 0.0, 100.0], intruder_velocity=[0.0, 0.0, 0.0], duration_s=6.0, speed=2.0,
        firmware="px4")
    ours = link.connect(f"udpin:127.0.0.1:{port}", link.COMPANION)
    theirs = link.connect(f"udpout:127.0.0.1:{port}", link.AUTOPILOT)
    result = {}
    flying = threading.Thread(target=lambda: result.setdefault("flight", autopilot.fly(theirs, config, wait_s=20)))
    flying.start()
    try:
        offboard = codec.set_mode("guided", 1, link.AUTOPILOT, codec.PX4_COPTER_MODES, "px4")
        acks = []

        def pump(seconds, *sent):
            end = time.monotonic() + seconds
            for m in sent:
                ours.mav.send(m)
            while time.monotonic() < end:
                ours.mav.send(codec.heartbeat())
                msg = ours.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.1)
                if msg is not None:
                    acks.append(msg.result)

        pump(1.0)  # heard: its clock starts
        pump(0.5, offboard)  # no setpoint yet: refused
        # A setpoint, then OFFBOARD: taken; then 0.5 s of streaming, then silence (> 1 s of its time).
        setpoint = codec.velocity_setpoint([0.0, 5.0, 0.0], 0, 1, link.AUTOPILOT)
        pump(0.0, setpoint, offboard)
        for _ in range(5):
            pump(0.1, setpoint)
        flying.join(timeout=30)
    finally:
        ours.close()
        theirs.close()
    flight = result["flight"]
    assert acks[:2] == [mavlink.MAV_RESULT_DENIED, mavlink.MAV_RESULT_ACCEPTED]
    assert [m for _, m in flight.modes_refused] == ["guided"]
    assert [m for _, m in flight.modes] == ["guided", "loiter"]
    entered, left = flight.modes[0][0], flight.modes[1][0]
    last = max(flight.setpoint_times_s)
    assert left - last == pytest.approx(autopilot.OFFBOARD_LOSS_S, abs=0.11) and last - entered > 0.5


@pytest.mark.timeout(120)
def test_paper_encounter_on_a_px4_copter_offboard_then_auto_mission(tmp_path):
    from test_mavlink_up import fly_up, link_figures

    from uav_aca.services.mavlink.replay import replay_link

    started = time.monotonic()
    record = tmp_path / "px4.mcap"
    flight, status, log = fly_up(tmp_path, 40.0, "--record", str(record), firmware="px4")
    print(f"PX4 modes {flight.modes}, refused {flight.modes_refused}, texts {flight.statustexts}")
    assert flight.heard_companion and status == 0
    # Resolved (unequipped 31.6 m), OFFBOARD taken at the first request, AUTO.MISSION once rejoined.
    assert flight.min_separation_m > 150.0
    assert [mode for _, mode in flight.modes] == ["guided", "auto"] and flight.modes_refused == []
    texts = [text for _, text in flight.statustexts]
    assert texts == ["DAA: avoiding icao-a1b2c3, OFFBOARD", "DAA: route rejoined, MISSION"]
    assert flight.cross_track_end_m < 15.0
    # The offboard signal streamed before OFFBOARD was asked for, and never starved in it.
    entered, left = flight.modes[0][0], flight.modes[1][0]
    before = [t for t in flight.setpoints_outside_s if t < entered]
    assert before and entered - max(before) <= autopilot.OFFBOARD_READY_S
    rate, gap, p50, p99 = link_figures(flight, entered, left)
    print(f"PX4: min separation {flight.min_separation_m:.1f} m; OFFBOARD {entered:.2f}-{left:.2f} s; setpoints "
          f"{rate:.1f} Hz in OFFBOARD (largest gap {gap:.2f} s), {len(before)} before it "
          f"({len(flight.setpoints_outside_s)} outside it); GLOBAL_POSITION_INT -> setpoint {p50:.1f} ms p50, "
          f"{p99:.1f} ms p99 ({len(flight.latencies_ms)}); test {time.monotonic() - started:.1f} s")
    assert rate >= 5.0 and gap < autopilot.OFFBOARD_LOSS_S / 2
    assert p99 < 500.0
    # Recorded with its firmware, and replayed through the core frame for frame.
    result = replay_link(record)
    assert result.identical, result.first_difference
