"""A MAVLink tool nobody here wrote on the edge's link: MAVProxy (PyPI, headless) as the router between the
test autopilot and `aca up --mavlink`, as a ground station on a companion computer's link would be. Its own
telemetry log shows it received the traffic (ADSB_VEHICLE) and the edge's COLLISION; the rates it saw and
the setpoint latency through it are measured."""

import signal
import subprocess
import sys
from collections import Counter, defaultdict

import pytest

from uav_aca.schemas import load_scenario
from uav_aca.services.mavlink import autopilot, link
from uav_aca.services.runtime.serve import percentile

from test_mavlink_up import COPTER_PAPER, SPEED, free_udp_port


def read_tlog(path):
    """(type, source system, source component, wall time s, message) of every message in a telemetry log."""
    log = link.connect(str(path), link.COMPANION)
    out = []
    while (msg := log.recv_match()) is not None:
        out.append((msg.get_type(), msg.get_srcSystem(), msg.get_srcComponent(), msg._timestamp, msg))
    return out


@pytest.mark.timeout(180)
def test_mavproxy_on_the_link_receives_traffic_and_collision(tmp_path):
    scenario = tmp_path / "paper_copter.toml"
    scenario.write_text(COPTER_PAPER.format(duration=12.0))
    autopilot_port, edge_port = free_udp_port(), free_udp_port()
    tlog = tmp_path / "mavproxy.tlog"
    mavproxy = subprocess.Popen(
        [sys.executable, "-m", "MAVProxy.mavproxy", f"--master=udpin:127.0.0.1:{autopilot_port}",
         f"--out=udpout:127.0.0.1:{edge_port}", "--daemon", "--mav20", "--default-modules=adsb",
         f"--logfile={tlog}", f"--state-basedir={tmp_path}"],
        stdin=subprocess.DEVNULL, stdout=open(tmp_path / "mavproxy.out", "w"), stderr=subprocess.STDOUT)
    up = subprocess.Popen([sys.executable, "-m", "uav_aca.services.cli", "up", str(scenario), "--mavlink",
                           f"udpin:127.0.0.1:{edge_port}", "--out", str(tmp_path / "out")])
    conn = link.connect(f"udpout:127.0.0.1:{autopilot_port}", link.AUTOPILOT)
    try:
        flight = autopilot.fly(conn, autopilot.config_from_scenario(load_scenario(scenario), speed=SPEED))
        assert up.wait(timeout=60) == 0
    finally:
        conn.close()
        mavproxy.send_signal(signal.SIGTERM)  # a clean exit writes out its log
        for proc in (up, mavproxy):
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
    assert flight.heard_companion and flight.collisions  # through MAVProxy both ways
    assert [mode for _, mode in flight.modes][:1] == ["guided"]
    seen = read_tlog(tlog)
    kinds = Counter((kind, system, component) for kind, system, component, _, _ in seen)
    traffic = [m for kind, _, _, _, m in seen if kind == "ADSB_VEHICLE"]
    collisions = [m for kind, _, _, _, m in seen if kind == "COLLISION"]
    assert traffic and {m.ICAO_address for m in traffic} == {0xA1B2C3}
    assert collisions and {m.id for m in collisions} == {0xA1B2C3}
    assert kinds["COLLISION", 1, link.COMPANION] == len(collisions) >= len(flight.collisions)
    assert max(m.threat_level for m in collisions) == 2  # MAV_COLLISION_THREAT_LEVEL_HIGH
    # Rates MAVProxy saw (wall clock of its log; the autopilot runs at SPEED times real time).
    times = defaultdict(list)
    for kind, _, _, t, _ in seen:
        times[kind].append(t)
    rates = {kind: (len(ts) - 1) / (ts[-1] - ts[0]) for kind, ts in times.items() if len(ts) > 2}
    # The stack between MAVProxy's two sightings: GLOBAL_POSITION_INT from the autopilot to the first setpoint
    # answering it (its time_boot_ms), both stamped by MAVProxy; the autopilot's own measure is end to end.
    sent = {m.time_boot_ms: t for kind, _, _, t, m in seen if kind == "GLOBAL_POSITION_INT"}
    answered = {}
    for kind, _, _, t, m in seen:
        if kind == "SET_POSITION_TARGET_LOCAL_NED" and m.time_boot_ms in sent:
            answered.setdefault(m.time_boot_ms, (t - sent[m.time_boot_ms]) * 1e3)
    stack = sorted(answered.values())
    ends = flight.latencies_ms
    print(f"MAVProxy saw (msgs/s wall, autopilot at {SPEED}x): "
          + ", ".join(f"{k} {r:.1f}" for k, r in sorted(rates.items()))
          + f"; COLLISION {len(collisions)}, ADSB_VEHICLE {len(traffic)}; GLOBAL_POSITION_INT -> setpoint "
          f"between MAVProxy's sightings {percentile(stack, 0.5):.1f} ms p50 / {percentile(stack, 0.99):.1f} ms p99 "
          f"({len(stack)}), autopilot to autopilot through MAVProxy {percentile(ends, 0.5):.1f} ms p50 / "
          f"{percentile(ends, 0.99):.1f} ms p99 ({len(ends)}); HEARTBEAT by (system, component): "
          f"{ {(s, c): n for (k, s, c), n in kinds.items() if k == 'HEARTBEAT'} }")
    assert rates["ADSB_VEHICLE"] == pytest.approx(2.0 * SPEED, rel=0.3)
    assert rates["SET_POSITION_TARGET_LOCAL_NED"] >= 5.0
    assert stack and percentile(ends, 0.99) < 500.0
