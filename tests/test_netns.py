"""Two hosts on one machine: the vehicle's stack, a ground recorder, and the link between them cut.

Two network namespaces joined by a veth pair (root only; CI runs as root).
The vehicle: a Zenoh router with ``deploy/zenoh/router.json5`` (its radio
interface named as that file expects) and `aca up --realtime` on loopback,
recording onboard. The ground: `aca service recorder` with
``deploy/zenoh/ground-client.json5``, reaching the router across the link.
In mid-flight the link goes down for 3 s: the onboard loop must not miss a
tick and there must be no loss of separation; the ground recording must
resume and `aca inspect` must show the hole. ``deploy/hosts.md`` is the
same layout on real hosts.
"""

import json
import subprocess
import sys
import time
import uuid
from pathlib import Path

import msgspec
import pytest
from mcap.reader import make_reader

from uav_aca.schemas import Header, Health, VehicleState, key, load_scenario
from uav_aca.services.inspect import inspect
from uav_aca.services.launch import aca, spawn, stop_all
from uav_aca.services.recorder.writer import RecordingWriter
from uav_aca.services.simulate import fly

ROOT = Path(__file__).resolve().parents[1]
IP = "/usr/sbin/ip"
VEHICLE, GROUND = "10.77.0.1", "10.77.0.2"
RADIO = "radio0"
"""The vehicle's end of the link, named as the router config's ground-link rule expects."""
DT_NS = 200_000_000
"""5 Hz: a deadline far above the loop's few milliseconds even on a busy two-core machine."""
SETTLE_NS = 2_000_000_000
"""The first ticks of a real-time run are the services loading their kernels at their first steps."""
CUT_AT_NS, CUT_S = 4_000_000_000, 3.0

SCENARIO = """
name = "link-cut"
duration_s = 12.0
dt_s = 0.2
seed = 11
[separation]
minimum_m = 150.0
lookahead_s = 60.0
[[vehicles]]
id = "uav2"
equipped = true
position = [0.0, 0.0, 1000.0]
velocity = [40.0, 0.0, 0.0]
route = [[8000.0, 0.0, 1000.0]]
[[vehicles]]
id = "uav1"
equipped = false
position = [800.0, 30.0, 1010.0]
velocity = [-40.0, 0.0, 0.0]
"""
"""Head-on, 31.6 m apart at t = 10 s unless uav2 avoids: it is avoiding when the link goes down."""

WATCH = r"""
import sys, threading
from uav_aca.schemas import key, stamp_of
from uav_aca.services.runtime.serve import install_stop_handlers
from uav_aca.services.runtime.zenoh_bus import ZenohBus, zenoh_config
router, namespace, vehicle = sys.argv[1:]
stop = threading.Event()
install_stop_handlers(stop)
bus = ZenohBus(zenoh_config(mode="client", connect=[router]))
bus.subscribe(key("truth", vehicle, namespace), lambda k, p: print(stamp_of(p)[0], flush=True))
while not stop.wait(0.2):
    pass
bus.close()
"""
"""Onboard, prints the stamp of every truth of ``vehicle``: the test's view of the flight's clock."""


def ip(*args):
    subprocess.run([IP, *args], check=True, capture_output=True)


def in_ns(ns, argv):
    return [IP, "netns", "exec", ns, *argv]


def wait_for_line(path, text, timeout_s):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if path.exists() and text in path.read_text(errors="replace"):
            return
        time.sleep(0.05)
    raise TimeoutError(f"{path.name}: no {text!r} after {timeout_s} s:\n{path.read_text(errors='replace')[-2000:]}")


def clock_ns(watch_log):
    lines = watch_log.read_text().split()
    return int(lines[-1]) if lines else -1


def wait_clock(watch_log, stamp_ns, proc, timeout_s):
    deadline = time.monotonic() + timeout_s
    while clock_ns(watch_log) < stamp_ns:
        assert proc.poll() is None and time.monotonic() < deadline, "the flight did not get there"
        time.sleep(0.01)
    return clock_ns(watch_log)


def receipts(path, suffix):
    """Stamp -> receipt (wall ns) of the first message on the channel ending in ``suffix``."""
    out = {}
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages():
            if channel.topic.endswith(suffix):
                out.setdefault(message.log_time, message.publish_time)
    return out


@pytest.mark.timeout(180)
def test_cutting_the_ground_link_leaves_the_onboard_loop_alone(tmp_path):
    tag = uuid.uuid4().hex[:8]
    vehicle_ns, ground_ns = f"aca-veh-{tag}", f"aca-gnd-{tag}"
    namespace = f"test/{tag}"
    scenario_path = tmp_path / "link-cut.toml"
    scenario_path.write_text(SCENARIO)
    fly(load_scenario(scenario_path))  # every kernel compiled before the real-time services need it
    onboard, ground = tmp_path / "onboard.mcap", tmp_path / "ground.mcap"
    children = []
    try:
        ip("netns", "add", vehicle_ns)
        ip("netns", "add", ground_ns)
        ip("link", "add", f"av{tag}", "type", "veth", "peer", "name", f"ag{tag}")
        ip("link", "set", f"av{tag}", "netns", vehicle_ns)
        ip("link", "set", f"ag{tag}", "netns", ground_ns)
        ip("-n", vehicle_ns, "link", "set", f"av{tag}", "name", RADIO)
        for ns, dev, addr in ((vehicle_ns, RADIO, VEHICLE), (ground_ns, f"ag{tag}", GROUND)):
            ip("-n", ns, "addr", "add", f"{addr}/30", "dev", dev)
            ip("-n", ns, "link", "set", dev, "up")
            ip("-n", ns, "link", "set", "lo", "up")

        router = spawn("router", in_ns(vehicle_ns, aca("router", "--zenoh", str(ROOT / "deploy/zenoh/router.json5"))),
                       tmp_path)
        children.append(router)
        wait_for_line(router.log, "listening on", 30)
        recorder = spawn("ground", in_ns(ground_ns, aca(
            "service", "recorder", "--zenoh", str(ROOT / "deploy/zenoh/ground-client.json5"), "--connect",
            f"tcp/{VEHICLE}:7447", "--out", str(ground), "--scenario", str(scenario_path), "--namespace", namespace)),
            tmp_path)
        children.append(recorder)
        wait_for_line(recorder.log, "recording", 30)
        watch = spawn("watch", in_ns(vehicle_ns, [sys.executable, "-c", WATCH, "tcp/127.0.0.1:7447", namespace,
                                                  "uav2"]), tmp_path)
        children.append(watch)
        up = spawn("up", in_ns(vehicle_ns, aca("up", str(scenario_path), "--realtime", "--connect",
                                               "tcp/127.0.0.1:7447", "--namespace", namespace, "--out",
                                               str(tmp_path / "onboard"), "--record", str(onboard))), tmp_path)
        children.append(up)

        cut_ns = wait_clock(watch.log, CUT_AT_NS, up.proc, 120)
        ip("-n", vehicle_ns, "link", "set", RADIO, "down")
        cut_wall = time.time_ns()
        time.sleep(CUT_S)
        restoring_wall = time.time_ns()  # before the link is up: nothing after the cut can cross before this
        ip("-n", vehicle_ns, "link", "set", RADIO, "up")
        restored_wall, restored_ns = time.time_ns(), clock_ns(watch.log)
        assert up.proc.wait(timeout=60) == 0, up.tail(30)
    finally:
        stop_all(children, last="ground")
        for ns in (vehicle_ns, ground_ns):
            subprocess.run([IP, "netns", "del", ns], capture_output=True)  # the veth pair goes with them
    assert not json.loads((tmp_path / "onboard" / "summary.json").read_text())["loss_of_separation"]

    # Onboard: every tick's command came before the next tick was due, and the sim kept time.
    truth, command = receipts(onboard, "/uav2/truth/state"), receipts(onboard, "/uav2/avoidance/command")
    ticks = sorted(s for s in truth if SETTLE_NS <= s < max(truth))
    assert ticks[0] < cut_ns and ticks[-1] > restored_ns + 2_000_000_000
    late = {s * 1e-9: (command[s] - truth[s]) * 1e-6 if s in command else None for s in ticks
            if s not in command or command[s] - truth[s] >= DT_NS}
    assert not late, f"missed ticks (t s: command latency ms): {late}"
    intervals = [(truth[b] - truth[a]) * 1e-6 for a, b in zip(ticks, ticks[1:])]
    assert max(intervals) < 2 * DT_NS * 1e-6, max(intervals)

    # Ground: silent while the link was down, then recording again to the last tick. What the link
    # and the router's queue held arrives late; what the router dropped meanwhile (deploy/zenoh/router.json5)
    # is a gap in log time, inside the cut.
    info = inspect(ground)
    assert len(info["silences"]) == 1, info["silences"]
    silence = info["silences"][0]
    # The recorder stamps a receipt in its callback, after its queue: what crossed the link just before
    # the cut may be stamped a few milliseconds after it (1.8 ms seen on a loaded CI machine), never a tick.
    assert silence["start_ns"] < cut_wall + DT_NS, (silence, cut_wall)
    assert restoring_wall < silence["end_ns"] <= restored_wall + 5_000_000_000, (silence, restoring_wall)
    assert all(cut_ns - 1_000_000_000 <= g["start_ns"] < g["end_ns"] <= restored_ns + 5_000_000_000
               for g in info["gaps"]), (info["gaps"], cut_ns, restored_ns)
    assert max(receipts(ground, "/uav2/truth/state")) == max(truth)
    shown = subprocess.run(aca("inspect", str(ground)), capture_output=True, text=True, cwd=ROOT).stdout
    assert "silences longer than 1 s with no data received: 1" in shown, shown
    assert f"({silence['duration_s']:.3f} s)" in shown
    print(json.dumps({"cut_at_s": cut_ns * 1e-9, "restored_at_s": restored_ns * 1e-9,
                      "silence_s": silence["duration_s"], "gaps_s": [g["duration_s"] for g in info["gaps"]],
                      "missed_ticks": len(late), "max_command_latency_ms":
                          max((command[s] - truth[s]) * 1e-6 for s in ticks),
                      "max_tick_interval_ms": max(intervals)}))


def test_inspect_reports_gaps_in_log_time_and_silences_in_receipt_time(tmp_path):
    path = tmp_path / "gappy.mcap"
    t0 = 1_800_000_000 * 10**9
    with open(path, "wb") as f:
        writer = RecordingWriter(f, "aca")
        writer.start()
        for tick in [*range(0, 10), *range(17, 20), *range(26, 40)]:  # 1.6 and 1.4 s of scenario time lost
            state = VehicleState(header=Header(stamp_ns=tick * DT_NS, seq=tick, source="sim"), vehicle="uav2",
                                 position=[0.0, 0.0, 0.0], velocity=[1.0, 0.0, 0.0], speed_mps=1.0, heading_rad=0.0,
                                 flight_path_rad=0.0, roll_rad=0.0)
            late = 3 * 10**9 if tick >= 30 else 0  # from tick 30 on, held up 3 s on the way
            writer.write(key("truth", "uav2", "aca"), msgspec.json.encode(state), t0 + tick * DT_NS + late)
            writer.write(key("health", "world", "aca", service="recorder"), msgspec.json.encode(Health(
                header=Header(stamp_ns=0, seq=tick, source="recorder"), service="recorder", vehicle="world",
                inputs=0, outputs=0, rejects=0)), t0 + tick * DT_NS + 1)  # beats go on: not what the link carried
        writer.write(key("truth", "uav2", "aca"), b"not json", t0 + 50 * DT_NS)  # no stamp: in no gap
        writer.finish()
    info = inspect(path)
    assert [(g["start_ns"], g["end_ns"]) for g in info["gaps"]] == [(9 * DT_NS, 17 * DT_NS), (19 * DT_NS, 26 * DT_NS)]
    assert [(s["start_ns"] - t0, s["end_ns"] - t0) for s in info["silences"]] == [
        (9 * DT_NS, 17 * DT_NS), (19 * DT_NS, 26 * DT_NS), (29 * DT_NS, 30 * DT_NS + 3 * 10**9)]
    assert info["unstamped"] == 1 and inspect(path, gap_s=1.5)["gaps"] == info["gaps"][:1]
