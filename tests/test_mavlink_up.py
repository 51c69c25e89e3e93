"""`aca up --mavlink` against the test autopilot on loopback UDP: the paper encounter flown by a copter whose
intruder is ADS-B traffic, end to end across processes (the edge, estimation, conflict, avoidance, Zenoh)."""

import json
import re
import socket
import subprocess
import sys
from pathlib import Path

import jsonschema
import pytest
from mcap.reader import make_reader

from uav_aca.schemas import load_scenario
from uav_aca.services.inspect import inspect
from uav_aca.services.mavlink import autopilot, link
from uav_aca.services.mavlink.replay import replay_link
from uav_aca.services.runtime.serve import percentile

# The paper's geometry (deploy/scenarios/paper.toml: near head-on, the intruder 30 m to the side and 10 m
# above, S = 150 m) at copter speeds, placed at paper_geodetic.toml's origin: the copter cruises at 15 m/s,
# the intruder, a light aircraft, at 40 m/s; the unequipped closest approach is 31.6 m at t = 12.7 s. A
# 50 m carrot (a copter's, not the fixed wing's 500 m) brings it back on its leg within the 40 s. The
# autopilot runs faster than real time, and a live node's clock runs on the wall clock between stamps: a
# lead of 100 ticks (5 s) keeps a burst of the autopilot's stamps from running ahead of it.
COPTER_PAPER = """
name = "paper_copter"
duration_s = {duration}
dt_s = 0.05
seed = 11
stamp_lead_ticks = 100

[origin]
lat_deg = 52.4603
lon_deg = 5.5272
alt_m = 40.0

[separation]
minimum_m = 150.0
lookahead_s = 60.0

[limits]
speed_min_mps = 0.0
speed_max_mps = 20.0

[sensors]
kind = "adsb"

[guidance]
route_lookahead_m = 50.0

[[vehicles]]
id = "uav2"
equipped = true
position = [0.0, 0.0, 100.0]
velocity = [15.0, 0.0, 0.0]
route = [[900.0, 0.0, 100.0]]

[[vehicles]]
id = "uav1"
equipped = false
position = [700.0, 30.0, 110.0]
velocity = [-40.0, 0.0, 0.0]
"""
SPEED = 2.0
"""Simulated seconds per wall second of the autopilot."""


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def fly_up(tmp_path: Path, duration_s: float, *up_options: str, scenario: str = COPTER_PAPER,
           vehicle_type: str = "copter", firmware: str = "ardupilot", speed: float = SPEED, **options):
    """`aca up --mavlink udpin:...` in a process of its own, the autopilot here; (flight, exit status, edge log).

    ``scenario``: the TOML, ``{duration}`` standing for ``duration_s``."""
    path = tmp_path / f"paper_{vehicle_type}.toml"
    path.write_text(scenario.replace("{duration}", str(duration_s)))
    port = free_udp_port()
    up = subprocess.Popen([sys.executable, "-m", "uav_aca.services.cli", "up", str(path), "--mavlink",
                           f"udpin:127.0.0.1:{port}", "--vehicle-type", vehicle_type, "--firmware", firmware,
                           "--out", str(tmp_path / "out"), *up_options])
    conn = link.connect(f"udpout:127.0.0.1:{port}", link.AUTOPILOT)
    try:
        flight = autopilot.fly(conn, autopilot.config_from_scenario(load_scenario(path), speed=speed,
                                                                     vehicle_type=vehicle_type, firmware=firmware,
                                                                     **options))
        status = up.wait(timeout=60)
    finally:
        conn.close()
        if up.poll() is None:
            up.kill()
            up.wait()
    return flight, status, (tmp_path / "out" / "logs" / "mavlink-uav2.log").read_text()


def link_figures(flight, entered_s: float, left_s: float):
    """The setpoints between two mode changes (autopilot time): (rate Hz, largest gap s), and the latency
    MAVLink in -> setpoint out, (p50, p99) ms of wall time."""
    times = [t for t in flight.setpoint_times_s if entered_s <= t < left_s]
    gaps = [b - a for a, b in zip(times, times[1:])]
    return (len(times) / (left_s - entered_s), max(gaps),
            percentile(flight.latencies_ms, 0.5), percentile(flight.latencies_ms, 0.99))


def companion_heartbeat_hz(flight) -> float:
    beats = flight.companion_heartbeats_wall_s
    return (len(beats) - 1) / (beats[-1] - beats[0])


@pytest.mark.timeout(240)
def test_paper_encounter_over_mavlink_resolved_with_garbage_and_a_second_system(tmp_path):
    flight, status, log = fly_up(tmp_path, 40.0, noise=True)
    assert flight.heard_companion and status == 0
    # Resolved: no loss of separation (unequipped 31.6 m), GUIDED on entering avoidance, AUTO once rejoined.
    assert flight.min_separation_m > 150.0
    assert [mode for _, mode in flight.modes] == ["guided", "auto"]
    assert flight.cross_track_end_m < 15.0
    texts = [text for _, text in flight.statustexts]
    assert texts == ["DAA: avoiding icao-a1b2c3, GUIDED", "DAA: route rejoined, AUTO"]
    assert flight.collisions and {c[1] for c in flight.collisions} == {0xA1B2C3}
    assert max(c[2] for c in flight.collisions) == 2  # MAV_COLLISION_THREAT_LEVEL_HIGH
    # The setpoints: one per own state in GUIDED (20 Hz of autopilot time), never a gap PX4 would drop.
    guided_from, guided_to = flight.modes[0][0], flight.modes[1][0]
    rate, gap, p50, p99 = link_figures(flight, guided_from, guided_to)
    heartbeat_hz = companion_heartbeat_hz(flight)
    print(f"min separation {flight.min_separation_m:.1f} m; GUIDED {guided_from:.2f}-{guided_to:.2f} s; setpoints "
          f"{rate:.1f} Hz, largest gap {gap:.2f} s; GLOBAL_POSITION_INT -> setpoint {p50:.1f} ms p50, "
          f"{p99:.1f} ms p99 (wall, {len(flight.latencies_ms)} setpoints); COLLISION {len(flight.collisions)}; "
          f"companion HEARTBEAT {heartbeat_hz:.2f} Hz (wall)")
    assert rate >= 5.0 and gap < 0.5
    assert 0.8 < heartbeat_hz < 1.2
    assert p99 < 500.0
    # Garbage and the second system were ignored and counted, never flown.
    counts = re.findall(r"ignored (\{.*\})", log)[-1]
    assert "a second system id" in counts and "bytes that are no MAVLink message" in counts


@pytest.mark.timeout(180)
def test_link_lost_mid_avoidance_contingency_then_back_recorded_and_replayed(tmp_path):
    # Stale after 0.5 s of the edge's (wall) clock: 1 s of the autopilot's at 2x.
    record = tmp_path / "run.mcap"
    flight, status, log = fly_up(tmp_path, 14.0, "--stale-after", "0.5", "--record", str(record),
                                 silent_s=(6.0, 11.0))
    assert status == 0
    modes = [mode for _, mode in flight.modes]
    assert modes[:3] == ["guided", "loiter", "auto"]  # avoiding when the link went silent at 6 s; back at 11 s
    lost, back = (next(t for t, mode in flight.modes if mode == m) for m in ("loiter", "auto"))
    assert 6.0 + 0.5 * SPEED * 0.8 <= lost < 11.0 <= back
    texts = [text for _, text in flight.statustexts]
    assert "DAA: MAVLink stale, LOITER" in texts and "DAA: MAVLink back, handing over to the mission" in texts
    # The recording: the bus and the link, decoded and raw; replayed through the edge's core, every frame
    # out and every bus message it published made again, byte for byte (the stale link's timer calls too).
    channels = {c["topic"]: c["messages"] for c in inspect(record)["channels"]}
    assert channels["mavlink/in/GLOBAL_POSITION_INT"] >= 14.0 / 0.05 - 5.0 / 0.05
    # The run's 4 mode requests, and at most 2 more: a GUIDED that the HEARTBEAT already on its way did not show
    # yet is asked again.
    assert 4 <= channels["mavlink/out/COMMAND_LONG"] <= 6 and channels["aca/uav2/truth/state"] > 100
    assert channels["mavlink/out/SET_POSITION_TARGET_LOCAL_NED"] == len(flight.setpoint_times_s)
    with open(record, "rb") as f:  # every message of the real run valid against its channel's schema
        reader = make_reader(f)
        validators = {i: jsonschema.Draft202012Validator(json.loads(s.data))
                      for i, s in reader.get_summary().schemas.items()}
        for schema, _, message in reader.iter_messages():
            validators[schema.id].validate(json.loads(message.data))
    result = replay_link(record)
    print(f"replay: {result}")
    assert result.identical, result.first_difference
    assert result.frames_out == sum(n for t, n in channels.items() if t.startswith("mavlink/out/"))
    assert result.bus_messages == channels["aca/uav2/truth/state"] + channels["aca/uav2/perception/detections"]
