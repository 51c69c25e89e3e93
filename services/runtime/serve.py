"""The process loop of one service on Zenoh: readiness, pacing, health, shutdown.

Only this shell sees the wall clock: for health once a second, for the
real-time sim's pacing and for latency. In lockstep (the default) the sim
starts once every expected service has said it is up (its first health
message) and then steps whenever the commands of a tick are all in, so a
distributed run is deterministic. SIGINT and SIGTERM stop the loop; the
Zenoh session is always closed on the way out.
"""

from __future__ import annotations

import signal
import sys
import threading
import time

from schemas import split_key, wildcard
from services.graph import Core, Slot
from services.runtime.node import Node
from services.runtime.zenoh_bus import ZenohBus

HEALTH_PERIOD_S = 1.0
LINGER_S = 1.0


def install_stop_handlers(stop: threading.Event) -> None:
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())


def _percentile(values: list[float], q: float) -> float:
    if not values:
        return 0.0
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))]


def serve(core: Core, bus: ZenohBus, namespace: str, *, wait_for: set[tuple[str, str]] = frozenset(),
          realtime: bool = False, dt_ns: int = 0, stop: threading.Event | None = None,
          log=sys.stderr) -> int:
    """Run ``core`` until stopped (or, for the sim, until its last tick); the exit status."""
    stop = stop or threading.Event()
    node = Node(core, bus, namespace, join=not (realtime and core.start is not None), log=log)
    latency_us: list[float] = []
    published_at: dict[int, float] = {}
    measured: set[tuple[Slot, int]] = set()

    def measure_latency() -> None:
        """Real-time sim: truth publication to the receipt of each command of that tick."""
        now = time.perf_counter()
        for slot, msg in node.latest.items():
            stamp = msg.header.stamp_ns
            if (slot, stamp) not in measured and stamp in published_at:
                measured.add((slot, stamp))
                latency_us.append((now - published_at[stamp]) * 1e6)

    def health() -> None:
        node.publish_health(latency_p50_us=_percentile(latency_us, 0.5), latency_p99_us=_percentile(latency_us, 0.99))

    try:
        health()
        next_health = time.monotonic() + HEALTH_PERIOD_S
        if core.start is not None:
            seen: set[tuple[str, str]] = set()

            def on_health(k: str, _payload: bytes) -> None:
                parts = split_key(k, namespace)
                seen.add((parts.parts["service"], parts.vehicle))

            bus.subscribe(wildcard("health", namespace), on_health)
            while not stop.is_set() and not wait_for <= seen:
                bus.pump(0.05)
                if time.monotonic() >= next_health:
                    health()
                    next_health += HEALTH_PERIOD_S
            if stop.is_set():
                return 0
            node.start()
            published_at[node.state.tick * dt_ns] = time.perf_counter()
        next_tick = time.perf_counter() + dt_ns * 1e-9
        finished_at = None
        while not stop.is_set():
            timeout = 0.05
            if realtime and core.start is not None and finished_at is None:
                timeout = max(0.0, min(timeout, next_tick - time.perf_counter()))
            if bus.pump(timeout) and realtime:
                measure_latency()
            now = time.perf_counter()
            if realtime and core.start is not None and finished_at is None and now >= next_tick:
                node.run_step(dict(node.latest))
                published_at[node.state.tick * dt_ns] = time.perf_counter()
                next_tick += dt_ns * 1e-9
            if time.monotonic() >= next_health:
                health()
                next_health += HEALTH_PERIOD_S
            if core.start is not None and node.done():
                finished_at = finished_at or time.monotonic()
                if time.monotonic() - finished_at >= LINGER_S:
                    health()
                    break
        return 0
    finally:
        bus.close()
