"""`aca up`: the whole stack as separate OS processes over Zenoh.

Starts a Zenoh router (Zenoh's own router mode, in a process of its own)
unless an endpoint is given, then one process per service instance of the
graph, collects the truths and commands from the bus exactly as the
in-process run does, writes the same report, and stops everything it
started. Any service that dies, or a run that stops making progress, fails
the launch loudly (exit 1, with the tail of the culprit's log).
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from schemas import load_scenario
from services.graph import WORLD, instances
from services.runtime.zenoh_bus import ZenohBus, zenoh_config
from services.simulate import Collector, Flight

STARTUP_TIMEOUT_S = 180.0
STOP_TIMEOUT_S = 10.0
SETTLE_S = 0.5


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def loopback_endpoint() -> str:
    """A Zenoh endpoint on a free loopback port."""
    return f"tcp/127.0.0.1:{free_port()}"


def peer_config(router: str):
    """Peer mode on a loopback port of its own, connected to ``router``.

    Peers learn each other's endpoints from the router (gossip) and then
    talk directly: one network leg per hop instead of two through the
    router. Multicast scouting stays off.
    """
    return zenoh_config(mode="peer", connect=[router], listen=[loopback_endpoint()])


def wait_for_port(port: int, deadline: float) -> None:
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.05)
    raise TimeoutError(f"router on port {port} did not come up")


def start_router(log_dir: Path, children: list) -> str:
    """A router process of our own on a free loopback port, appended to ``children``; its endpoint once it listens."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    children.append(spawn("router", aca("router", "--listen", endpoint), log_dir))
    wait_for_port(port, time.monotonic() + 30.0)
    return endpoint


def aca(*args: str) -> list[str]:
    """The command line of an `aca` verb in a child process (the same interpreter)."""
    return [sys.executable, "-m", "services.cli", *args]


@dataclass
class Child:
    name: str
    proc: subprocess.Popen
    log: Path

    def tail(self, lines: int = 15) -> str:
        try:
            return "\n".join(self.log.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return ""


class LaunchError(RuntimeError):
    pass


def spawn(name: str, argv: list[str], log_dir: Path) -> Child:
    log = log_dir / f"{name}.log"
    with open(log, "wb") as f:
        proc = subprocess.Popen(argv, stdout=f, stderr=subprocess.STDOUT, start_new_session=True)
    return Child(name, proc, log)


def stop_all(children: list[Child], last: str | None = "recorder") -> None:
    """SIGTERM every child (``last`` once the others are gone), then SIGKILL what is still there."""
    first = [c for c in children if c.name != last]
    _terminate(first)
    time.sleep(0.3 if len(first) < len(children) else 0.0)  # the last messages reach the recorder
    _terminate([c for c in children if c.name == last])


def _terminate(children: list[Child]) -> None:
    for c in children:
        if c.proc.poll() is None:
            c.proc.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + STOP_TIMEOUT_S
    for c in children:
        try:
            c.proc.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            os.killpg(c.proc.pid, signal.SIGKILL)
            c.proc.wait()


def up(scenario_path: str, *, connect: str | None = None, namespace: str = "aca", realtime: bool = False,
       out: Path | None = None, record: str | Path | None = None, stall_timeout_s: float = 30.0,
       log=sys.stderr) -> Flight:
    """Run the scenario across processes to its last tick; the collected Flight (LaunchError on failure)."""
    scenario = load_scenario(Path(scenario_path))
    log_dir = Path(out) / "logs" if out else Path(tempfile.mkdtemp(prefix="aca-up-"))
    log_dir.mkdir(parents=True, exist_ok=True)
    children: list[Child] = []
    bus = None
    try:
        if connect is None:
            connect = start_router(log_dir, children)
        bus = ZenohBus(peer_config(connect))
        flight = Flight(scenario)
        Collector(flight, bus, namespace)
        recorder = None
        if record:
            recorder = spawn("recorder", aca("service", "recorder", "--out", str(record), "--scenario",
                                             str(scenario_path), "--connect", connect, "--listen",
                                             loopback_endpoint(), "--namespace", namespace), log_dir)
        for service, vehicle in instances(scenario):
            argv = aca("service", service, "--scenario", str(scenario_path), "--connect", connect,
                       "--listen", loopback_endpoint(), "--namespace", namespace)
            if vehicle != WORLD:
                argv += ["--vehicle", vehicle]
            if realtime:
                argv.append("--realtime")
            if service == "sim" and record:
                argv.append("--wait-recorder")
            children.append(spawn(f"{service}-{vehicle}", argv, log_dir))
        if recorder is not None:
            children.append(recorder)  # stopped last, once the services have said everything
        print(f"aca up: {len(children)} processes, namespace {namespace!r}, router {connect}, logs in {log_dir}",
              file=log)
        started = time.monotonic()
        progress, last_count = time.monotonic(), 0
        while True:
            with bus.lock:
                done = flight.complete()
                count = len(flight.truths)
            if done:
                time.sleep(SETTLE_S)  # the last tick's scenes reach the recorder before anyone stops
                return flight
            time.sleep(0.1)
            for c in children:
                code = c.proc.poll()
                if code is not None and not (c.name.startswith("sim-") and code == 0):
                    raise LaunchError(f"{c.name} exited with status {code} before the end of the run:\n{c.tail()}")
            now = time.monotonic()
            if count != last_count:
                progress, last_count = now, count
            elif last_count == 0 and now - started > STARTUP_TIMEOUT_S:
                raise LaunchError(f"no truth after {STARTUP_TIMEOUT_S:.0f} s: services did not come up")
            elif last_count and now - progress > stall_timeout_s:
                raise LaunchError(f"no progress for {stall_timeout_s:.0f} s at {last_count} truth messages")
    finally:
        stop_all(children)
        if bus is not None:
            bus.close()
