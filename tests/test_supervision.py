"""Supervision: `aca up` restarts what dies, lockstep waits for it, and Zenoh sessions outlive a router restart.

The transport tests run a router in this process on a free loopback port;
the flight test is one short `aca up` of the paper encounter under a unique
namespace, with every restartable process killed with SIGKILL in turn.
Multicast scouting is off everywhere and every test has a timeout.
"""

import csv
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time

import msgspec
import pytest
import zenoh
from mcap.reader import make_reader

from uav_aca.schemas import SupervisorEvent, key, wildcard
from uav_aca.services.inspect import inspect
from uav_aca.services.launch import (LaunchError, RestartPolicy, Supervisor, loopback_endpoint, peer_config, spawn,
                             wait_for_port)
from uav_aca.services.runtime.zenoh_bus import ZenohBus, zenoh_config
from test_distributed import ROOT, aca, children_of, cmdline, namespace, scenario

DT_S = 0.05
"""The paper scenario's tick."""


def wait_until(predicate, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}")
        time.sleep(0.01)


# -- the supervisor alone ---------------------------------------------------------
def exits_with(code: int) -> list[str]:
    return [sys.executable, "-c", f"import sys; sys.exit({code})"]


class Events:
    """What a Supervisor publishes, decoded."""

    def __init__(self):
        self.keys: list[str] = []
        self.messages: list[SupervisorEvent] = []

    def __call__(self, k: str, payload: bytes) -> None:
        self.keys.append(k)
        self.messages.append(msgspec.json.decode(payload, type=SupervisorEvent))


def poll_for(sup: Supervisor, timeout_s: float = 30.0) -> None:
    """Poll ``sup`` as `aca up` does, for at most ``timeout_s`` (the tests expect it to raise first)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        sup.poll()
        time.sleep(0.01)


class Lines(list):
    """A log stream that keeps what is written to it."""

    def write(self, s: str) -> None:
        self.append(s)

    def flush(self) -> None:
        pass


@pytest.mark.timeout(60)
def test_supervisor_restarts_with_exponential_back_off_then_fails_loudly(tmp_path):
    policy = RestartPolicy(max_restarts=2, backoff_s=0.2)
    assert [policy.delay_s(n) for n in range(3)] == [0.2, 0.4, 0.8]
    children = [spawn("perception-uav2", exits_with(3), tmp_path)]
    events, lines = Events(), Lines()
    sup = Supervisor(children, events, "test/sup", policy, tmp_path, lambda: 1_500_000_000, log=lines)
    sup.watch(children[0], "perception", "uav2")
    first = children[0]
    with pytest.raises(LaunchError, match=r"perception-uav2 exited with status 3 before the end of the run "
                                          r"\(after 2 restarts\)"):
        poll_for(sup)
    assert [(e.event, e.exit_status, e.restarts, e.backoff_s) for e in events.messages] == [
        ("exited", 3, 1, 0.2), ("restarted", 0, 1, 0.0), ("exited", 3, 2, 0.4), ("restarted", 0, 2, 0.0),
        ("failed", 3, 2, 0.0)]
    assert set(events.keys) == {"test/sup/uav2/supervisor/perception"}
    assert all(e.header.stamp_ns == 1_500_000_000 and e.service == "perception" and e.vehicle == "uav2"
               for e in events.messages)
    assert [e.header.seq for e in events.messages] == [1, 2, 3, 4, 5]
    waited_s = [(b.wall_ns - a.wall_ns) * 1e-9 for a, b in zip(events.messages[0::2], events.messages[1::2])]
    assert waited_s[0] > 0.19 and waited_s[1] > 0.39  # the back-off, doubled (to the clock's resolution)
    assert children[0] is not first and children[0].proc.poll() == 3  # the restarted process took its place
    assert children[0].log.read_text().count("--- restarted by aca up ---") == 2
    assert any("restart 2 of 2 in 0.4 s" in line for line in lines)


@pytest.mark.timeout(60)
@pytest.mark.parametrize("service, code", [("sim", 1), ("recorder", -9), ("router", 0)])
def test_supervisor_without_a_restart_left_or_for_the_sim_or_recorder_fails_at_once(tmp_path, service, code):
    if code < 0:
        child = spawn(service, [sys.executable, "-c", "import time; time.sleep(60)"], tmp_path)
        child.proc.send_signal(-code)
    else:
        child = spawn(service, exits_with(code), tmp_path)
    events = Events()
    policy = RestartPolicy(max_restarts=0 if service == "router" else 3)
    sup = Supervisor([child], events, "test/sup", policy, tmp_path, lambda: 0, log=Lines())
    sup.watch(child, service)
    with pytest.raises(LaunchError, match=f"{service} exited with status {code} before the end of the run"):
        poll_for(sup)
    assert [(e.event, e.exit_status, e.vehicle) for e in events.messages] == [("failed", code, "world")]


@pytest.mark.timeout(60)
def test_supervisor_lets_the_sim_finish(tmp_path):
    child = spawn("sim", exits_with(0), tmp_path)
    events = Events()
    sup = Supervisor([child], events, "test/sup", RestartPolicy(), tmp_path, lambda: 0, log=Lines())
    sup.watch(child, "sim")
    child.proc.wait(timeout=30)
    assert sup.poll() is False and events.messages == []


# -- the transport ------------------------------------------------------------------
@pytest.fixture
def router():
    endpoint = loopback_endpoint()
    session = zenoh.open(zenoh_config(mode="router", listen=[endpoint]))
    yield endpoint
    session.close()


@pytest.mark.timeout(60)
def test_a_late_subscriber_starts_with_the_latest_sample_of_each_publisher(router):
    ns = namespace()
    a, b, c = (ZenohBus(peer_config(router)) for _ in range(3))
    try:
        for i in range(3):
            a.publish(key("truth", "uav1", ns), f"a{i}".encode())
            c.publish(key("truth", "uav2", ns), f"c{i}".encode())
        got = []
        b.subscribe(wildcard("truth", ns), lambda k, p: got.append((k.split("/")[-3], p)))
        wait_until(lambda: len(got) == 2, 10, "the history")
        assert sorted(got) == [("uav1", b"a2"), ("uav2", b"c2")]  # the last of each, once
        a.publish(key("truth", "uav1", ns), b"a3")
        wait_until(lambda: len(got) == 3, 10, "a live sample")
        assert got[-1] == ("uav1", b"a3")
        time.sleep(0.3)
        assert len(got) == 3
    finally:
        for bus in (a, b, c):
            bus.close()


@pytest.mark.timeout(60)
def test_client_sessions_reconnect_when_the_router_comes_back():
    endpoint = loopback_endpoint()
    port = int(endpoint.rsplit(":", 1)[1])
    ns = namespace()
    router = zenoh.open(zenoh_config(mode="router", listen=[endpoint]))
    pub = ZenohBus(zenoh_config(mode="client", connect=[endpoint]))
    sub = ZenohBus(zenoh_config(mode="client", connect=[endpoint]))
    try:
        got = []
        sub.subscribe(key("command", "uav2", ns), lambda k, p: got.append(p))
        wait_until(lambda: (pub.publish(key("command", "uav2", ns), b"before") or got), 10, "the first sample")
        router.close()
        time.sleep(3.5)  # Zenoh's default retries (1, 2, 4 s apart) would next try 7 s after the loss
        router = zenoh.open(zenoh_config(mode="router", listen=[endpoint]))
        wait_for_port(port, time.monotonic() + 10)
        back = time.monotonic()
        wait_until(lambda: (pub.publish(key("command", "uav2", ns), b"after") or b"after" in got), 10,
                   "a sample through the new router")
        assert time.monotonic() - back < 2.0  # retried at most 1 s apart
    finally:
        pub.close()
        sub.close()
        router.close()


# -- a flight ---------------------------------------------------------------------------
SCHEDULE = ((100, ("viz", "perception")), (300, ("router", "estimation")), (500, ("conflict",)),
            (800, ("avoidance",)))
"""Ticks (of 1400) and the processes killed there. The router goes with the estimation, so that the
sim waits and the estimation's restart needs the new router; the conflict's restart then needs the
sim, the estimation, the avoidance and the viz to have reconnected to that router (the new process
learns of its peers from it)."""


class Watcher:
    """A client session of the run's router: the latest tick, and the wall time of each first health."""

    def __init__(self, router: str, ns: str):
        self.bus = ZenohBus(zenoh_config(mode="client", connect=[router]))
        self.tick = -1
        self.first_health: dict[str, list[int]] = {}
        self.bus.subscribe(key("truth", "uav2", ns), self._truth)
        self.bus.subscribe(wildcard("health", ns), self._health)

    def _truth(self, _k: str, payload: bytes) -> None:
        self.tick = max(self.tick, round(json.loads(payload)["header"]["stamp_ns"] * 1e-9 / DT_S))

    def _health(self, _k: str, payload: bytes) -> None:
        h = json.loads(payload)
        if h["header"]["seq"] == 1:  # a process's first health message: its first output
            self.first_health.setdefault(h["service"], []).append(h["wall_ns"])

    def back_after(self, service: str, kill_ns: int) -> float | None:
        """Seconds from ``kill_ns`` to the first output of ``service``'s new process, if there is one yet."""
        after = [t for t in self.first_health.get(service, []) if t > kill_ns]
        return (after[0] - kill_ns) * 1e-9 if after else None


def listening(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def assert_flew_safely(proc, text: str, out, last_tick: int) -> None:
    """``aca up`` exited 0 leaving no child, without LoS, avoiding, every tick flown once with one command."""
    assert proc.returncode == 0, text[-3000:]
    for pid in children_of(proc.pid):
        pytest.fail(f"left a child behind: {cmdline(pid)}")
    summary = json.loads((out / "summary.json").read_text())
    assert not summary["loss_of_separation"], summary
    assert summary["vehicles"]["uav2"]["time_in_mode_s"]["avoid"] > 10
    with open(out / "trajectory.csv") as f:
        ticks = [round(float(r["t_s"]) / DT_S) for r in csv.DictReader(f) if r["vehicle"] == "uav2"]
    assert ticks == list(range(last_tick + 1))


def victim_pid(launcher: int, name: str) -> int:
    wanted = " router " if name == "router" else f" service {name} "
    pids = [p for p in children_of(launcher) if wanted in f" {cmdline(p)}"]
    assert len(pids) == 1, (name, [cmdline(p) for p in children_of(launcher)])
    return pids[0]


@pytest.mark.timeout(360)
def test_each_process_killed_mid_flight_is_restarted_and_the_flight_completes_safely(tmp_path):
    path = scenario(tmp_path, "paper", duration=70.0)
    out, rec, ns = tmp_path / "up", tmp_path / "run.mcap", namespace()
    proc = subprocess.Popen(aca("up", str(path), "--namespace", ns, "--out", str(out), "--record", str(rec)),
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    stderr: list[str] = []
    reader = threading.Thread(target=lambda: stderr.extend(proc.stderr), daemon=True)
    reader.start()
    watcher = None
    killed = {}  # name -> (kill wall ns, tick seen at the kill)
    latency_s = {}

    def running(predicate):
        def check():
            assert proc.poll() is None, "".join(stderr)[-3000:]
            return predicate()
        return check

    try:
        wait_until(running(lambda: any(" router tcp/" in line for line in stderr)), 120, "aca up to start")
        router = next(line for line in stderr if " router tcp/" in line).split(" router ")[1].split(",")[0]
        watcher = Watcher(router, ns)
        for tick, victims in SCHEDULE:
            wait_until(running(lambda: watcher.tick >= tick), 240, f"tick {tick}")
            for name in victims:
                pid = victim_pid(proc.pid, name)
                killed[name] = (time.time_ns(), watcher.tick)
                os.kill(pid, signal.SIGKILL)
            for name in victims:
                kill_ns = killed[name][0]
                if name == "router":  # its first output: it listens again
                    port = int(router.rsplit(":", 1)[1])
                    wait_until(lambda: not listening(port), 10, "the killed router to be gone")
                    wait_for_port(port, time.monotonic() + 60)
                    latency_s[name] = (time.time_ns() - kill_ns) * 1e-9
                else:
                    wait_until(running(lambda: watcher.back_after(name, kill_ns) is not None), 60, f"{name} back")
                    latency_s[name] = watcher.back_after(name, kill_ns)
        proc.wait(timeout=240)
        reader.join(timeout=10)
    finally:
        if watcher is not None:
            watcher.bus.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    print("restart latency, kill to first output of the new process (s):",
          {k: round(v, 2) for k, v in latency_s.items()})
    text = "".join(stderr)
    assert_flew_safely(proc, text, out, 1400)

    with open(rec, "rb") as f:
        events = [msgspec.json.decode(m.data, type=SupervisorEvent)
                  for _, c, m in make_reader(f).iter_messages() if "/supervisor/" in c.topic]
    for name, (_, tick) in killed.items():
        mine = [e for e in events if e.service == name]
        assert [(e.event, e.exit_status, e.restarts) for e in mine] == [("exited", -9, 1), ("restarted", 0, 1)]
        assert mine[0].vehicle == ("world" if name == "router" else "uav2")
        assert abs(mine[0].header.stamp_ns * 1e-9 - tick * DT_S) <= 1.0, (name, mine[0], tick)
        assert f"{'router' if name == 'router' else name + '-uav2'} exited with status -9" in text
    channels = {c["topic"] for c in inspect(rec)["channels"]}
    assert {key("supervisor", "world", ns, service="router"),
            key("supervisor", "uav2", ns, service="avoidance")} <= channels
