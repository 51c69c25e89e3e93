"""`aca up --mavlink --vehicle-type plane` against the test autopilot's plane on loopback UDP: the paper
encounter (deploy/scenarios/paper_geodetic.toml, paper.toml on the Earth) flown on the point-mass model from
the edge's attitude targets, its intruder ADS-B traffic, end to end across processes over Zenoh."""

import re
from pathlib import Path

import pytest
from test_mavlink_up import companion_heartbeat_hz, fly_up, link_figures

from uav_aca.services.inspect import inspect
from uav_aca.services.mavlink.replay import replay_link

# The paper encounter as it is (40 m/s head-on, 30 m to the side, 10 m above, S = 150 m: unequipped closest
# approach 31.6 m at 50 s), its intruder heard over ADS-B, for 100 s: in the sim the avoidance runs from 0.1 s
# to its rejoin at 83 s. Faster than real time, hence the 100-tick stamp lead (test_mavlink_up.py).
PAPER = (Path(__file__).parents[1] / "deploy" / "scenarios" / "paper_geodetic.toml").read_text()
PLANE_PAPER = (PAPER.replace("duration_s = 260.0", "duration_s = {duration}")
               .replace("seed = 11\n", "seed = 11\nstamp_lead_ticks = 100\n")
               .replace("[separation]", '[sensors]\nkind = "adsb"\n\n[separation]'))
SPEED = 3.0


@pytest.mark.timeout(240)
def test_paper_encounter_flown_by_a_plane_over_mavlink_with_garbage_and_a_second_system(tmp_path):
    assert "{duration}" in PLANE_PAPER and "stamp_lead_ticks" in PLANE_PAPER and 'kind = "adsb"' in PLANE_PAPER
    record = tmp_path / "plane.mcap"
    flight, status, log = fly_up(tmp_path, 100.0, "--record", str(record), scenario=PLANE_PAPER,
                                 vehicle_type="plane", speed=SPEED, noise=True)
    assert flight.heard_companion and status == 0
    # Resolved: no loss of separation, GUIDED (15) on entering avoidance, AUTO (10) once the route is rejoined.
    assert flight.min_separation_m > 150.0
    assert [mode for _, mode in flight.modes] == ["guided", "auto"]
    texts = [text for _, text in flight.statustexts]
    assert texts == ["DAA: avoiding icao-a1b2c3, GUIDED", "DAA: route rejoined, AUTO"]
    assert flight.collisions and {c[1] for c in flight.collisions} == {0xA1B2C3}
    # The bank and the pitch rate flown stay within the scenario's limits (30 deg, 6 deg/s); the speed
    # commanded by DO_CHANGE_SPEED, taken.
    assert 0.2 < flight.max_roll_rad <= 0.5236 and flight.max_pitch_rate_radps <= 0.1048
    speeds = [(t, p2) for t, cmd, p2, ok in flight.commands if ok]
    assert speeds and all(20.0 <= p2 <= 60.0 for _, p2 in speeds)
    assert flight.cross_track_end_m < 15.0
    guided_from, guided_to = flight.modes[0][0], flight.modes[1][0]
    rate, gap, p50, p99 = link_figures(flight, guided_from, guided_to)
    heartbeat_hz = companion_heartbeat_hz(flight)
    print(f"min separation {flight.min_separation_m:.1f} m; GUIDED {guided_from:.2f}-{guided_to:.2f} s; attitude "
          f"targets {rate:.1f} Hz, largest gap {gap:.2f} s; GLOBAL_POSITION_INT -> SET_ATTITUDE_TARGET "
          f"{p50:.1f} ms p50, {p99:.1f} ms p99 (wall, {len(flight.latencies_ms)} targets); COLLISION "
          f"{len(flight.collisions)}; DO_CHANGE_SPEED {len(speeds)}; bank {flight.max_roll_rad:.3f} rad, "
          f"path rate {flight.max_pitch_rate_radps:.4f} rad/s; cross-track at the end "
          f"{flight.cross_track_end_m:.1f} m; companion HEARTBEAT {heartbeat_hz:.2f} Hz (wall)")
    assert rate >= 5.0 and gap < 0.5
    assert 0.8 < heartbeat_hz < 1.2
    assert p99 < 500.0
    assert flight.setpoints_refused == 0
    # Garbage and a second system's HEARTBEAT and position every second: ignored and counted, never flown.
    counts = re.findall(r"ignored (\{.*\})", log)[-1]
    assert "a second system id" in counts and "bytes that are no MAVLink message" in counts
    # Recorded and replayed as a plane: the attitude targets and speed commands made again, byte for byte.
    channels = {c["topic"]: c["messages"] for c in inspect(record)["channels"]}
    assert channels["mavlink/out/SET_ATTITUDE_TARGET"] == len(flight.setpoint_times_s)
    result = replay_link(record)
    assert result.identical, result.first_difference
    assert result.frames_out == sum(n for t, n in channels.items() if t.startswith("mavlink/out/"))
