"""The node: one pure core on a bus.

A node decodes each input with the typed decoder of its topic (built once),
joins the inputs by stamp (it fires when it holds one message of every input
slot for the same stamp), calls the core's step, and publishes the outputs.
It never lets bad input through or down: an undecodable message, a number
that is not finite or not physical (:mod:`schemas.validate`), a message for
another vehicle than its key's, a stale, duplicate or far-future stamp, or
a step that raises is rejected with a reason naming the field, counted by
reason, and the node goes on. Everything here is
deterministic except the step timing it measures for health.
"""

from __future__ import annotations

import sys
import time
from collections import Counter, deque

import msgspec

from schemas import TOPICS, Header, Health, RejectCount, first_invalid, key
from services.graph import Core, Slot
from services.runtime.bus import Bus

REJECT_LOG_EVERY_S = 1.0
MAX_STAMP_JUMP_NS = 60_000_000_000
"""A stamp this far past the last one processed is a clock gone wrong, not the next tick."""


class Node:
    """Run ``core`` on ``bus`` under ``namespace``.

    ``join=False`` (the real-time sim) only keeps the latest message of each
    slot; the shell then steps on its own clock with :meth:`run_step`.
    ``on_input(slot, msg)`` is called with every decoded input (the shell's
    latency measurement).
    """

    def __init__(self, core: Core, bus: Bus, namespace: str, *, join: bool = True, on_input=None,
                 log=sys.stderr):
        self.core = core
        self.bus = bus
        self.namespace = namespace
        self.state = core.state
        self.log = log
        self.join = join
        self.on_input = on_input
        self._encoder = msgspec.json.Encoder()
        self._decoders = {t: msgspec.json.Decoder(TOPICS[t].type) for t in {s.topic for s in core.inputs}}
        self._slot_of: dict[str, Slot] = {}
        self._keys: dict[Slot, str] = {}
        self._pending: dict[int, dict[Slot, object]] = {}
        self.latest: dict[Slot, object] = {}
        self.last_stamp = -1
        self.inputs = 0
        self.outputs = 0
        self.rejects: Counter[str] = Counter()
        self.step_us: deque[float] = deque(maxlen=2000)
        self.health_seq = 0
        self._last_log = -REJECT_LOG_EVERY_S
        for slot in core.inputs:
            k = key(slot.topic, slot.vehicle, namespace)
            self._slot_of[k] = slot
            bus.subscribe(k, self.handle)

    # -- inputs ---------------------------------------------------------------
    def reject(self, reason: str) -> None:
        self.rejects[reason] += 1
        now = time.monotonic()
        if now - self._last_log >= REJECT_LOG_EVERY_S:  # bounded-rate log
            self._last_log = now
            print(f"{self.core.service}[{self.core.vehicle}]: rejected: {reason}", file=self.log)

    def handle(self, k: str, payload: bytes) -> None:
        """One message from the bus."""
        slot = self._slot_of[k]
        self.inputs += 1
        try:
            msg = self._decoders[slot.topic].decode(payload)
        except (msgspec.DecodeError, msgspec.ValidationError) as exc:
            self.reject(f"decode {slot.topic}: {exc}")
            return
        bad = first_invalid(msg)
        if bad is not None:
            self.reject(f"{slot.topic}: {bad}")
            return
        vehicle = getattr(msg, "vehicle", slot.vehicle)
        if vehicle != slot.vehicle:
            self.reject(f"{slot.topic}: `vehicle` {vehicle!r} on the key of {slot.vehicle!r}")
            return
        stamp = msg.header.stamp_ns
        if self.last_stamp >= 0 and stamp - self.last_stamp > MAX_STAMP_JUMP_NS:
            self.reject(f"{slot.topic}: `header.stamp_ns` {stamp} more than {MAX_STAMP_JUMP_NS * 1e-9:.0f} s "
                        f"after the last ({self.last_stamp})")
            return
        self.latest[slot] = msg
        if self.on_input is not None:
            self.on_input(slot, msg)
        if not self.join:
            return
        if stamp <= self.last_stamp:
            self.reject(f"{slot.topic}: `header.stamp_ns` {stamp} not after {self.last_stamp}")
            return
        group = self._pending.setdefault(stamp, {})
        if slot in group:
            self.reject(f"{slot.topic}: duplicate for `header.stamp_ns` {stamp}")
            return
        group[slot] = msg
        if len(group) == len(self.core.inputs):
            self.fire(stamp)

    def fire(self, stamp: int) -> None:
        """Step on the complete group of ``stamp``; older incomplete groups are dropped and counted."""
        inputs = self._pending.pop(stamp)
        for old in [s for s in self._pending if s < stamp]:
            del self._pending[old]
            self.reject(f"incomplete inputs for `header.stamp_ns` {old}")
        self.last_stamp = stamp
        self.run_step(inputs)

    def run_step(self, inputs: dict) -> None:
        if self.done():  # a finished source does not step again
            return
        t0 = time.perf_counter()
        try:
            self.state, outputs = self.core.step(self.state, inputs)
        except Exception as exc:  # a bad input must not take the service down
            self.reject(f"step: {type(exc).__name__}: {exc}")
            return
        self.step_us.append((time.perf_counter() - t0) * 1e6)
        self.publish(outputs)

    # -- outputs --------------------------------------------------------------
    def start(self) -> None:
        """Sources publish their first outputs; a source without inputs then runs to its end."""
        if self.core.start is None:
            return
        self.state, outputs = self.core.start(self.state)
        self.publish(outputs)
        while not self.core.inputs and not self.done():
            self.run_step({})

    def done(self) -> bool:
        return self.core.done(self.state)

    def publish(self, outputs) -> None:
        for slot, msg in outputs:
            k = self._keys.get(slot)
            if k is None:
                k = self._keys[slot] = key(slot.topic, slot.vehicle, self.namespace)
            self.bus.publish(k, self._encoder.encode(msg))
            self.outputs += 1

    def health(self, **extra) -> Health:
        """The health message now (wall clock only in ``wall_ns``)."""
        times = sorted(self.step_us)
        pick = (lambda q: times[min(len(times) - 1, int(q * len(times)))]) if times else (lambda q: 0.0)
        self.health_seq += 1
        return Health(
            header=Header(stamp_ns=max(self.last_stamp, 0), seq=self.health_seq, source=self.core.service),
            service=self.core.service, vehicle=self.core.vehicle, inputs=self.inputs, outputs=self.outputs,
            rejects=sum(self.rejects.values()),
            rejects_by_reason=[RejectCount(reason=r, count=c) for r, c in sorted(self.rejects.items())],
            step_p50_us=pick(0.5), step_p99_us=pick(0.99), wall_ns=time.time_ns(), **extra,
        )

    def publish_health(self, **extra) -> None:
        k = key("health", self.core.vehicle, self.namespace, service=self.core.service)
        self.bus.publish(k, self._encoder.encode(self.health(**extra)))
