"""``aca bench pipeline``: latency and lockstep rate of the distributed stack, beside its floor.

The pipeline: a router, the four service processes of one equipped vehicle
(perception, estimation, conflict, avoidance) on the paper's encounter, and
this process as the sim, stepping in lockstep. Latency is the wall time from
publishing a tick's truths to receiving that tick's command: five Zenoh
hops (sim → perception → estimation → conflict → avoidance → sim) between
peers linked directly.

The floor, measured in the same run on the same router: four bare relay
processes that forward bytes unchanged, in a chain of the same five hops,
driven one message at a time with the same truth payload. The two run in
alternating blocks with every process up throughout, so both see the same
machine. The floor's latency is what the transport alone costs; its rate
the most ticks per second any lockstep chain of five hops could reach.

Where the time goes: the CPU time each process spent per tick (or per
round trip of the floor), read from the kernel's per-process accounting
around each block, and each service's own step time (from its health):
the steps are a small part; most of it is receiving and sending (a tick's
truths reach three services and its tracks two, each relay message one).
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path

import msgspec

from uav_aca.schemas import Health, load_scenario, stamp_of, wildcard
from uav_aca.services.graph import PIPELINE, make_core
from uav_aca.services.launch import aca, loopback_endpoint, peer_config, spawn, start_router, stop_all
from uav_aca.services.runtime.node import Node
from uav_aca.services.runtime.serve import install_stop_handlers, wait_until_up
from uav_aca.services.runtime.zenoh_bus import ZenohBus
from uav_aca.services.warmup import warm

SCENARIO = Path(__file__).resolve().parents[1] / "deploy" / "scenarios" / "paper.toml"
RELAYS = 4


def _cpu_s(pid: int) -> float:
    """User + system CPU time of process ``pid`` so far (Linux ``/proc``), in s."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class _CpuMeter:
    """CPU time per process summed over the blocks it is asked to time; this process as ``driver``."""

    def __init__(self, children):
        self.pids = {c.name: c.proc.pid for c in children} | {"driver": os.getpid()}
        self.spent_s = dict.fromkeys(self.pids, 0.0)

    def timed(self, run):
        before = {name: _cpu_s(pid) for name, pid in self.pids.items()}
        result = run()
        for name, pid in self.pids.items():
            self.spent_s[name] += _cpu_s(pid) - before[name]
        return result

    def per_tick_us(self, ticks: int) -> dict[str, float]:
        return {name: round(s / ticks * 1e6, 1) for name, s in self.spent_s.items()}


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


class _Pipeline:
    """The four service processes and this process as a lockstep sim that can pause between blocks.

    The sim's step is gated: past the end of a block it keeps the commands
    instead of stepping, and :meth:`run_block` resumes from them.
    """

    def __init__(self, endpoint: str, scenario_path: Path, bus: ZenohBus, log_dir: Path):
        scenario = load_scenario(scenario_path)
        self.namespace = f"bench/{uuid.uuid4().hex[:8]}"
        self.vehicle = next(v.id for v in scenario.vehicles if v.equipped)
        self.children = [spawn(f"{s}-{self.vehicle}", aca(
            "service", s, "--vehicle", self.vehicle, "--scenario", str(scenario_path), "--connect", endpoint,
            "--listen", loopback_endpoint(), "--namespace", self.namespace), log_dir) for s in PIPELINE]
        self.bus, self.timed = bus, _TimedBus(bus, self.namespace)
        sim = make_core("sim", scenario)
        self._budget, self._held, self.done = 0, None, threading.Event()
        real_step = sim.step

        def gated(state, inputs):
            if self._budget <= 0:
                self._held = inputs
                self.done.set()
                return state, []
            self._budget -= 1
            return real_step(state, inputs)

        sim.step = gated
        self.node = Node(sim, self.timed, self.namespace)
        self.health: dict[str, Health] = {}
        decode = msgspec.json.Decoder(Health).decode

        def on_health(_k: str, payload: bytes) -> None:
            health = decode(payload)
            self.health[health.service] = health

        bus.subscribe(wildcard("health", self.namespace), on_health)

    def wait_up(self, log_dir: Path) -> None:
        if not wait_until_up(self.bus, self.namespace, {(s, self.vehicle) for s in PIPELINE}, threading.Event(),
                             timeout_s=180.0):
            raise TimeoutError(f"services not up after 180 s; logs in {log_dir}")

    def step_p50_us(self, ticks: int, timeout_s: float = 5.0) -> dict[str, float]:
        """Each service's step p50 from its first health message that counts ``ticks`` outputs (one a tick)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self.bus.lock:
                health = dict(self.health)
            if set(PIPELINE) <= set(health) and all(health[s].outputs >= ticks for s in PIPELINE):
                return {s: round(health[s].step_p50_us, 1) for s in PIPELINE}
            time.sleep(0.05)
        raise TimeoutError(f"no health message counting {ticks} outputs from every service")

    def run_block(self, ticks: int) -> float:
        """Fly ``ticks`` lockstep ticks; their wall time in s."""
        self.done.clear()
        t0 = time.perf_counter()
        with self.bus.lock:
            self._budget = ticks
            if self.node.state is None:
                self._budget -= 1
                self.node.start()
            else:
                held, self._held = self._held, None
                self.node.run_step(held)
        if not self.done.wait(60.0):
            raise TimeoutError("pipeline stalled")
        return time.perf_counter() - t0


class _Relays:
    """Four bare relay processes in a chain of the pipeline's five hops, driven one message at a time."""

    def __init__(self, endpoint: str, bus: ZenohBus, payload: bytes, log_dir: Path):
        namespace = f"bench/{uuid.uuid4().hex[:8]}"
        self.hop = [f"{namespace}/relay/{i}" for i in range(RELAYS + 1)]
        self.children = [spawn(f"relay-{i}", [sys.executable, "-m", "uav_aca.services.bench_pipeline", "relay",
                                              self.hop[i], self.hop[i + 1], endpoint], log_dir)
                         for i in range(RELAYS)]
        self.bus, self.payload, self.got = bus, payload, threading.Event()
        bus.subscribe(self.hop[-1], lambda k, p: self.got.set())

    def wait_up(self) -> None:
        deadline = time.monotonic() + 60
        while not self.got.wait(0.2):  # until the chain is connected end to end
            if time.monotonic() > deadline:
                raise TimeoutError("relay chain did not connect")
            self.bus.publish(self.hop[0], self.payload)

    def run_block(self, messages: int, samples: list[float]) -> float:
        """Drive ``messages`` round trips one at a time; their wall time in s."""
        t_start = time.perf_counter()
        for _ in range(messages):
            self.got.clear()
            t0 = time.perf_counter()
            with self.bus.lock:
                self.bus.publish(self.hop[0], self.payload)
            if not self.got.wait(10.0):
                raise TimeoutError("relay chain lost a message")
            samples.append((time.perf_counter() - t0) * 1e6)
        return time.perf_counter() - t_start


def bench_pipeline(ticks: int = 1500, blocks: int = 15) -> dict:
    """Pipeline figures and their floor, interleaved in blocks so both see the same machine."""
    scenario = load_scenario(SCENARIO)
    warm(scenario, prefix="aca bench pipeline")  # the services then only load the kernels
    log_dir = Path(tempfile.mkdtemp(prefix="aca-bench-"))
    children: list = []
    bus = None
    try:
        endpoint = start_router(log_dir, children)
        router = list(children)
        bus = ZenohBus(peer_config(endpoint))
        pipeline = _Pipeline(endpoint, SCENARIO, bus, log_dir)
        _, truths = make_core("sim", scenario).start(None)
        relays = _Relays(endpoint, bus, msgspec.json.encode(truths[0]), log_dir)
        children += pipeline.children + relays.children
        pipeline.wait_up(log_dir)
        relays.wait_up()
        per_block = max(1, ticks // blocks)
        pipeline.run_block(per_block)  # warm-up of both, not counted
        relays.run_block(per_block, [])
        uncounted = len(pipeline.timed.latency_us)
        floor_us: list[float] = []
        pipe_s = floor_s = 0.0
        pipe_cpu, floor_cpu = _CpuMeter(router + pipeline.children), _CpuMeter(router + relays.children)
        for _ in range(blocks):
            pipe_s += pipe_cpu.timed(lambda: pipeline.run_block(per_block))
            floor_s += floor_cpu.timed(lambda: relays.run_block(per_block, floor_us))
        latency = pipeline.timed.latency_us[uncounted:]
        step_p50_us = pipeline.step_p50_us(per_block * (blocks + 1))
    finally:
        stop_all(children)
        if bus is not None:
            bus.close()
    shutil.rmtree(log_dir, ignore_errors=True)  # kept only when a run failed, for its logs
    result = {
        "latency_us": _percentiles(latency),
        "lockstep_ticks_per_s": per_block * blocks / pipe_s,
        "floor_us": _percentiles(floor_us),
        "floor_ticks_per_s": per_block * blocks / floor_s,
    }
    result["latency_vs_floor_p50"] = result["latency_us"]["p50"] / result["floor_us"]["p50"]
    result["lockstep_vs_floor_rate"] = result["lockstep_ticks_per_s"] / result["floor_ticks_per_s"]
    result["targets_met"] = {
        "p50_within_1.5x_floor": result["latency_vs_floor_p50"] <= 1.5,
        "p99_under_2ms": result["latency_us"]["p99"] < 2000.0,
        "lockstep_at_least_half_floor": result["lockstep_vs_floor_rate"] >= 0.5,
    }
    ticks_run = per_block * blocks
    result["cpu_us_per_tick"] = {"pipeline": pipe_cpu.per_tick_us(ticks_run), "floor": floor_cpu.per_tick_us(ticks_run)}
    result["step_p50_us"] = step_p50_us
    result["ticks"] = ticks_run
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
