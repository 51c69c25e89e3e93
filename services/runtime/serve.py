"""The process loop of one service on Zenoh: readiness, pacing, health, shutdown.

Messages are handled on Zenoh's threads (see :class:`ZenohBus`); this loop,
on the main thread, does what the wall clock drives and takes the bus lock
whenever it touches the node. Only this shell sees the wall clock: health
once a second, the real-time sim's pacing and its latency figures, and in
real time the timer of a core whose clock input fell silent
(:meth:`Node.tick`). In
lockstep (the default) the sim starts once every expected service has said
it is up (its first health message) and then steps whenever the commands
of a tick are all in, so a distributed run is deterministic. SIGINT and
SIGTERM stop the loop; the Zenoh session is always closed on the way out.
"""

from __future__ import annotations

import signal
import sys
import threading
import time

from uav_aca.schemas import split_key, wildcard
from uav_aca.services.graph import Core, Slot
from uav_aca.services.runtime.compiled import CompileMeter
from uav_aca.services.runtime.node import Node
from uav_aca.services.runtime.zenoh_bus import ZenohBus

HEALTH_PERIOD_S = 1.0
LINGER_S = 1.0
REJECT_SUMMARY_EVERY_S = 10.0


def install_stop_handlers(stop: threading.Event) -> None:
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())


def percentile(values, q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))] if ordered else 0.0


class _Latency:
    """Real-time sim: wall time from a tick's truths going out to each of its commands coming in."""

    def __init__(self):
        self.sent: dict[int, float] = {}
        self.samples_us: list[float] = []

    def received(self, slot: Slot, msg) -> None:
        sent = self.sent.get(msg.header.stamp_ns)
        if sent is not None:
            self.samples_us.append((time.perf_counter() - sent) * 1e6)


def wait_until_up(bus: ZenohBus, namespace: str, expected: set, stop: threading.Event,
                  beat=lambda: None, timeout_s: float = float("inf")) -> bool:
    """Block until every expected (service, vehicle) has published health; False on stop or timeout."""
    seen: set[tuple[str, str]] = set()

    def on_health(k: str, _payload: bytes) -> None:
        parts = split_key(k, namespace)
        seen.add((parts.parts["service"], parts.vehicle))

    bus.subscribe(wildcard("health", namespace), on_health)
    deadline = time.monotonic() + timeout_s
    while not stop.is_set() and time.monotonic() < deadline:
        with bus.lock:
            if expected <= seen:
                return True
        stop.wait(0.02)
        beat()
    return False


class _LogReport:
    """What a service's log says as it runs: each compilation of kernels, a reject summary whenever the
    counts changed (at most every :data:`REJECT_SUMMARY_EVERY_S`), and both at the end."""

    def __init__(self, node: Node, log):
        self.node, self.log = node, log
        self.meter = CompileMeter()
        self.meter.start()
        self._compiled, self._rejects, self._at = 0, 0, -REJECT_SUMMARY_EVERY_S

    def update(self, final: bool = False) -> None:
        node, meter = self.node, self.meter
        if meter.compiled > self._compiled:
            print(f"{node.name}: compiled {meter.compiled - self._compiled} kernel functions "
                  f"({meter.seconds:.1f} s compiling so far)", file=self.log, flush=True)
            self._compiled = meter.compiled
        total, now = sum(node.rejects.values()), time.monotonic()
        if final:
            print(f"{node.name}: {meter.compiled} kernel functions compiled in this process "
                  f"({meter.seconds:.1f} s), the rest loaded from numba's cache", file=self.log, flush=True)
            print(node.reject_summary(), file=self.log, flush=True)
        elif total != self._rejects and now - self._at >= REJECT_SUMMARY_EVERY_S:
            print(node.reject_summary(), file=self.log, flush=True)
            self._rejects, self._at = total, now


def serve(core: Core, bus: ZenohBus, namespace: str, *, wait_for: set[tuple[str, str]] = frozenset(),
          realtime: bool = False, dt_ns: int = 0, stop: threading.Event | None = None,
          log=sys.stderr, banner: str = "") -> int:
    """Run ``core`` until stopped (the sim: until its last tick); the exit status.

    The log gets ``banner`` with the keys, the first input and output, every
    compilation of kernels, a reject summary whenever the counts changed (at
    most every :data:`REJECT_SUMMARY_EVERY_S`) and one at the end.
    """
    stop = stop or threading.Event()
    source = core.start is not None
    paced = realtime and source
    latency = _Latency()
    node = Node(core, bus, namespace, join=not paced, on_input=latency.received if paced else None, log=log,
                live=realtime, announce=True)
    print(f"{node.name}: {banner}{'; ' if banner else ''}in: {', '.join(node.input_keys) or 'none'}; "
          f"out: {', '.join(wildcard(t, namespace) for t in core.outputs)}", file=log, flush=True)
    report = _LogReport(node, log)
    if paced:
        node.last_stamp = 0  # its clock before the first tick: no input may come from far beyond it
    next_health = [0.0]

    def ticked() -> None:
        """A tick's truths went out: latency runs from now, and the paced sim judges its inputs by this clock."""
        stamp = node.state.tick * dt_ns
        latency.sent[stamp] = time.perf_counter()
        if paced:
            node.last_stamp = stamp

    def beat(force: bool = False) -> None:
        now = time.monotonic()
        if force or now >= next_health[0]:
            next_health[0] = now + HEALTH_PERIOD_S
            with bus.lock:
                sample = node.health_sample(latency_p50_us=percentile(latency.samples_us, 0.5),
                                            latency_p99_us=percentile(latency.samples_us, 0.99))
                report.update()
            bus.publish(*sample)

    try:
        beat(force=True)
        if source:
            if not wait_until_up(bus, namespace, set(wait_for), stop, beat):
                return 0
            with bus.lock:
                node.start()
                ticked()
        next_tick = time.perf_counter() + dt_ns * 1e-9
        finished_at = None
        while not stop.is_set():
            if paced and finished_at is None:
                stop.wait(max(0.0, min(0.05, next_tick - time.perf_counter())))
                if time.perf_counter() >= next_tick:
                    with bus.lock:
                        node.run_step(dict(node.latest))
                        ticked()
                    next_tick += dt_ns * 1e-9
            else:
                stop.wait(0.05)
            beat()
            if realtime:  # a core whose clock input fell silent is stepped on the wall clock
                with bus.lock:
                    node.tick(time.monotonic_ns())
            if source:
                with bus.lock:
                    done = node.done()
                if done:
                    finished_at = finished_at or time.monotonic()
                    if time.monotonic() - finished_at >= LINGER_S:
                        beat(force=True)
                        break
        return 0
    finally:
        report.meter.stop()
        with bus.lock:
            report.update(final=True)
        bus.close()
