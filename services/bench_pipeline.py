"""``aca bench pipeline``: latency and lockstep rate of the distributed stack, beside its floor.

The pipeline: a router, the four service processes of one equipped vehicle
(perception, estimation, conflict, avoidance) on the paper's encounter, and
this process as the sim, stepping in lockstep. Latency is the wall time from
publishing a tick's truths to receiving that tick's command: five Zenoh
hops (sim → perception → estimation → conflict → avoidance → sim), each a
client → router → client leg.

The floor, measured in the same run on the same router: four bare relay
processes that forward bytes unchanged, in a chain of the same five hops,
driven one message at a time with the same truth payload. Its latency is
what the transport alone costs; its rate the most ticks per second any
lockstep chain of five hops could reach.
"""

from __future__ import annotations

import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path

import msgspec

from schemas import load_scenario, stamp_of
from services.graph import PIPELINE, make_core
from services.launch import aca, free_port, loopback_endpoint, peer_config, spawn, stop_all, wait_for_port
from services.runtime.node import Node
from services.runtime.serve import install_stop_handlers, wait_until_up
from services.runtime.zenoh_bus import ZenohBus

SCENARIO = Path(__file__).resolve().parents[1] / "deploy" / "scenarios" / "paper.toml"
RELAYS = 4


def _percentiles(samples_us: list[float]) -> dict:
    ordered = sorted(samples_us)
    return {"p50": ordered[len(ordered) // 2], "p99": ordered[min(len(ordered) - 1, int(0.99 * len(ordered)))]}


class _TimedBus:
    """The sim's bus, noting when each tick's truths go out and when its command comes back."""

    def __init__(self, bus: ZenohBus, namespace: str):
        self.bus, self.namespace = bus, namespace
        self.sent: dict[int, float] = {}
        self.latency_us: list[float] = []

    def publish(self, k: str, payload: bytes) -> None:
        self.bus.publish(k, payload)
        if "/truth/" in k:
            self.sent.setdefault(stamp_of(payload)[0], time.perf_counter())

    def subscribe(self, pattern, callback) -> None:
        def timed(k: str, payload: bytes) -> None:
            stamp = stamp_of(payload)[0]
            if stamp in self.sent:
                self.latency_us.append((time.perf_counter() - self.sent[stamp]) * 1e6)
            callback(k, payload)

        self.bus.subscribe(pattern, timed)

    def close(self) -> None:
        self.bus.close()


def _pipeline(endpoint: str, scenario_path: Path, ticks: int, log_dir: Path) -> dict:
    scenario = load_scenario(scenario_path)
    namespace = f"bench/{uuid.uuid4().hex[:8]}"
    vehicle = next(v.id for v in scenario.vehicles if v.equipped)
    children = [spawn(f"{s}-{vehicle}", aca("service", s, "--vehicle", vehicle, "--scenario", str(scenario_path),
                                            "--connect", endpoint, "--listen", loopback_endpoint(),
                                            "--namespace", namespace), log_dir)
                for s in PIPELINE]
    bus = ZenohBus(peer_config(endpoint))
    try:
        if not wait_until_up(bus, namespace, {(s, vehicle) for s in PIPELINE}, threading.Event(),
                             timeout_s=180.0):
            raise TimeoutError(f"services not up after 180 s; logs in {log_dir}")
        timed = _TimedBus(bus, namespace)
        node = Node(make_core("sim", scenario), timed, namespace)
        t0 = time.perf_counter()
        with bus.lock:
            node.start()
        while True:
            with bus.lock:
                if node.state.tick >= ticks:
                    break
            time.sleep(0.01)
        elapsed = time.perf_counter() - t0
        warm = timed.latency_us[len(timed.latency_us) // 10:]  # drop the first 10 %: caches, JIT
        return {"latency_us": _percentiles(warm), "lockstep_ticks_per_s": node.state.tick / elapsed}
    finally:
        stop_all(children)
        bus.close()


def _floor(endpoint: str, payload: bytes, messages: int, log_dir: Path) -> dict:
    namespace = f"bench/{uuid.uuid4().hex[:8]}"
    hop = [f"{namespace}/relay/{i}" for i in range(RELAYS + 1)]
    children = [spawn(f"relay-{i}", [sys.executable, "-m", "services.bench_pipeline", "relay", hop[i], hop[i + 1],
                                     endpoint], log_dir) for i in range(RELAYS)]
    bus = ZenohBus(peer_config(endpoint))
    try:
        got = threading.Event()
        bus.subscribe(hop[-1], lambda k, p: got.set())
        deadline = time.monotonic() + 60
        while not got.wait(0.2):  # until the chain is connected end to end
            if time.monotonic() > deadline:
                raise TimeoutError("relay chain did not connect")
            bus.publish(hop[0], payload)
        time.sleep(0.5)
        samples = []
        t_start = time.perf_counter()
        for _ in range(messages):
            got.clear()
            t0 = time.perf_counter()
            bus.publish(hop[0], payload)
            if not got.wait(10.0):
                raise TimeoutError("relay chain lost a message")
            samples.append((time.perf_counter() - t0) * 1e6)
        elapsed = time.perf_counter() - t_start
        return {"floor_us": _percentiles(samples[messages // 10:]), "floor_ticks_per_s": messages / elapsed}
    finally:
        stop_all(children)
        bus.close()


def bench_pipeline(ticks: int = 1500) -> dict:
    """Pipeline figures and their floor, measured in one run (a router of our own on loopback)."""
    log_dir = Path(tempfile.mkdtemp(prefix="aca-bench-"))
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    router = spawn("router", aca("router", "--listen", endpoint), log_dir)
    try:
        wait_for_port(port, time.monotonic() + 30)
        scenario = load_scenario(SCENARIO)
        sim = make_core("sim", scenario)
        _, truths = sim.start(None)
        payload = msgspec.json.encode(truths[0])
        result = _pipeline(endpoint, SCENARIO, ticks, log_dir)
        result.update(_floor(endpoint, payload, ticks, log_dir))
    finally:
        stop_all([router])
    result["latency_vs_floor_p50"] = result["latency_us"]["p50"] / result["floor_us"]["p50"]
    result["lockstep_vs_floor_rate"] = result["lockstep_ticks_per_s"] / result["floor_ticks_per_s"]
    result["targets_met"] = {
        "p50_within_1.5x_floor": result["latency_vs_floor_p50"] <= 1.5,
        "p99_under_2ms": result["latency_us"]["p99"] < 2000.0,
        "lockstep_at_least_half_floor": result["lockstep_vs_floor_rate"] >= 0.5,
    }
    result["ticks"] = ticks
    return result


def relay(source: str, target: str, endpoint: str) -> int:
    """Forward every payload on ``source`` to ``target`` unchanged, until SIGTERM."""
    stop = threading.Event()
    install_stop_handlers(stop)
    bus = ZenohBus(peer_config(endpoint))
    try:
        bus.subscribe(source, lambda k, p: bus.publish(target, p))
        while not stop.wait(0.5):
            pass
    finally:
        bus.close()
    return 0


if __name__ == "__main__" and sys.argv[1:2] == ["relay"]:
    sys.exit(relay(*sys.argv[2:5]))
