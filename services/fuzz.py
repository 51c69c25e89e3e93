"""Malformed input for a running stack: every key a service subscribes to, every way to be wrong.

:func:`make_case` turns a valid message of a key into a malformed one of a
given kind, drawn from a seeded generator, and says the reason every
subscriber of the key must count it under. :class:`Fuzzer` watches a live
namespace -- the latest valid messages of each key (the bases of the
cases), how far each service has got (its newest output's stamp, so that a
"stale" stamp is one every subscriber has passed), the services' health --
and sends cases to every key of the graph in turn, paced by the run's ticks,
tallying what each service must have counted. `aca fuzz` runs one against
a stack started with `aca up`; ``tests/test_fuzz.py`` checks the tally
against the health counters.

The kinds (:data:`KINDS`): bytes that are not JSON, JSON of the wrong type
or shape, non-finite numbers (``NaN``/``Infinity`` tokens, ``1e999``),
absurd values (a 10⁹ m/s speed), a vehicle other than the key's, a
``header.source`` other than the topic's producer, stamps older than the
last or far in the future, and exact replays of old messages (same stamp,
same ``header.seq``). Every case but the future ones also
carries a stale stamp, so one that slipped past its own check would still
be refused rather than flown, and its miscount would show.
"""

from __future__ import annotations

import functools
import sys
import threading
import time
from collections import Counter, deque
from dataclasses import dataclass, field
from typing import Any, Iterator

import msgspec
import numpy as np

from uav_aca.schemas import TOPICS, Health, Scenario, all_keys, key, pattern, split_key, stamp_of
from uav_aca.services.graph import WORLD, instances, make_core
from uav_aca.services.runtime.node import INCOMPLETE, Reject, future_reason, screen, stale_reason, unawaited_reason

__all__ = ["KINDS", "Fuzzer", "make_case"]

KINDS = ("not_json", "wrong_shape", "non_finite", "absurd", "foreign_vehicle", "foreign_source", "stale", "duplicate",
         "future")

Instance = tuple[str, str]
"""(service, vehicle)."""

_NON_FINITE = (b"NaN", b"Infinity", b"-Infinity", b"1e999")
_OTHER_TYPE = {dict: [], list: {}, str: 7, bool: "x", int: "x", float: "x"}
_MARK = "\u0000non-finite\u0000"
_OLD = 64
"""Valid messages kept per key for replays."""


def _nodes(doc: Any, path: tuple = ()) -> Iterator[tuple[tuple, Any]]:
    """Every (path, value) below ``doc``, depth first."""
    items = doc.items() if isinstance(doc, dict) else enumerate(doc) if isinstance(doc, list) else ()
    for k, v in items:
        yield path + (k,), v
        yield from _nodes(v, path + (k,))


def _parent(doc: Any, path: tuple) -> Any:
    for k in path[:-1]:
        doc = doc[k]
    return doc


def _pick(rng: np.random.Generator, items: list):
    return items[int(rng.integers(len(items)))]


def _with_stamp(payload: bytes, stamp_ns: int) -> dict:
    doc = msgspec.json.decode(payload)
    doc["header"]["stamp_ns"] = int(stamp_ns)
    return doc


def _mutants(rng: np.random.Generator, kind: str, vehicle: str, base: dict) -> Iterator[bytes]:
    """Candidate payloads of ``kind`` from the valid document ``base`` (its stamp already stale)."""
    enc = msgspec.json.encode
    nodes = list(_nodes(base))
    order = rng.permutation(len(nodes))
    if kind == "not_json":
        text = enc(base)
        yield _pick(rng, [rng.bytes(int(rng.integers(1, 64))), text[: int(rng.integers(1, len(text)))], b"",
                          text.replace(b"{", b"\xff", 1)])
    elif kind == "wrong_shape":
        if rng.random() < 0.2:
            yield enc(_pick(rng, [[], 42, "x", None, True]))
        for i in order:
            path, value = nodes[i]
            doc = msgspec.json.decode(enc(base))
            parent, how = _parent(doc, path), int(rng.integers(3))
            if how == 0:
                parent[path[-1]] = _OTHER_TYPE[type(value)]
            elif how == 1 and isinstance(value, list) and value:
                parent[path[-1]] = value[:-1]
            elif how == 2 and isinstance(path[-1], str):
                del parent[path[-1]]
            else:
                continue
            yield enc(doc)
    elif kind in ("non_finite", "absurd"):
        for i in order:
            path, value = nodes[i]
            if type(value) is not float:
                continue
            doc = msgspec.json.decode(enc(base))
            if kind == "absurd":
                _parent(doc, path)[path[-1]] = float(_pick(rng, [-1.0, 1.0]) * 10.0 ** rng.uniform(9.0, 15.0))
                yield enc(doc)
            else:
                _parent(doc, path)[path[-1]] = _MARK
                yield enc(doc).replace(enc(_MARK), _pick(rng, list(_NON_FINITE)))
    elif kind == "foreign_vehicle":
        doc = dict(base, vehicle=f"{vehicle}-ghost{int(rng.integers(1000))}")
        yield enc(doc)
    elif kind == "foreign_source":
        doc = dict(base, header=dict(base["header"], source=_pick(rng, ["viz", "recorder", "ghost", ""])))
        yield enc(doc)


LISTENER_LAG_NS = 2_000_000_000
"""How far a listener the fuzzer cannot see may lag the services: `aca up`'s collector, which nothing
waits for, judges each truth against the last it took, so on a loaded host a "stale" truth only a tick
or two old could reach it before the true ones and count as ahead of the sequence (a CI run saw 377
for 376 sent). A stale case is older than this behind every subscriber."""

FUTURE_TICKS = (200, 10**7)
"""How far ahead a future stamp is, in ticks: beyond any lead a node allows (lockstep or live)."""


def make_case(rng: np.random.Generator, kind: str, topic: str, vehicle: str, latest: bytes,
              old: list[tuple[int, bytes]], floor_ns: int, now_ns: int, dt_ns: int,
              live: bool = False) -> tuple[bytes, str] | None:
    """One malformed message of ``kind`` for the key of ``topic`` and ``vehicle``, and its reject reason.

    ``latest`` is the key's newest valid message, ``old`` earlier ones as
    ``(stamp, payload)``; every subscriber of the key has processed
    ``floor_ns`` and none is past ``now_ns``; stamps are on the grid of
    ``dt_ns``; ``live``: the stack runs in real time (a future stamp is
    refused by the clock rather than as a tick not awaited). None when this
    message offers nothing to break that way (a tracks message without
    tracks has no number to make absurd), there is nothing old enough to
    replay, or no stamp is old enough yet to be stale.
    """
    if kind == "future":
        ahead = now_ns + dt_ns * int(rng.integers(*FUTURE_TICKS))
        return msgspec.json.encode(_with_stamp(latest, ahead)), (future_reason if live else unawaited_reason)(topic)
    if floor_ns < 0:  # nothing is old enough yet for a stale stamp
        return None
    stale = dt_ns * int(rng.integers(0, floor_ns // dt_ns + 1))
    if kind == "stale":
        doc = _with_stamp(latest, stale)
        doc["header"]["seq"] = int(rng.integers(1 << 31))
        return msgspec.json.encode(doc), stale_reason(topic)
    if kind == "duplicate":
        replays = [p for s, p in old if s <= floor_ns]
        return (_pick(rng, replays), stale_reason(topic)) if replays else None
    decoder = _decoder(topic)
    for payload in _mutants(rng, kind, vehicle, _with_stamp(latest, stale)):
        try:
            screen(decoder, topic, vehicle, payload)
        except Reject as r:
            return payload, r.reason
    return None


@functools.cache
def _decoder(topic: str) -> msgspec.json.Decoder:
    return msgspec.json.Decoder(TOPICS[topic].type)


@dataclass
class _Key:
    """What the fuzzer knows of one subscribed key."""

    topic: str
    vehicle: str
    subscribers: list[Instance]
    latest: bytes | None = None
    old: deque = field(default_factory=lambda: deque(maxlen=_OLD))


class Fuzzer:
    """Malformed messages for every key the services of ``scenario`` subscribe to, over ``bus``.

    Everything it knows comes from the namespace (it subscribes to all of
    it; ``bus.lock`` guards what it learns, as for a node); its own messages
    it recognises and ignores. On a :class:`MemoryBus`, :meth:`send` from a
    subscriber puts the cases between the run's messages, deterministically.
    :attr:`expected` is, per instance, the reasons the cases sent so far
    must be counted under; :attr:`truths` and :attr:`commands` are the
    valid ones seen, in order (the flight the services saw); ``arrivals``
    the wall time each valid message came in, for the tick time.
    """

    def __init__(self, bus, namespace: str, scenario: Scenario, *, seed: int = 0, live: bool = False):
        self.bus = bus
        self.live = live
        self.lock = getattr(bus, "lock", None) or threading.RLock()
        self.namespace = namespace
        self.dt_ns = round(scenario.dt_s * 1e9)
        self.rng = np.random.default_rng(seed)
        self.instances: list[Instance] = instances(scenario)
        self.keys: dict[str, _Key] = {}
        self.producer: dict[str, Instance] = {}
        for service, vehicle in self.instances:
            core = make_core(service, scenario, vehicle)
            for slot in core.inputs:
                k = key(slot.topic, slot.vehicle, namespace)
                self.keys.setdefault(k, _Key(slot.topic, slot.vehicle, [])).subscribers.append((service, vehicle))
            about = [v.id for v in scenario.vehicles] if vehicle == WORLD else [vehicle]  # the sim: every vehicle
            for topic in core.outputs:
                for v in about:
                    self.producer[pattern(topic, v, namespace)] = (service, vehicle)
        self.progress: dict[Instance, int] = {}
        self.health: dict[Instance, Health] = {}
        self.expected: dict[Instance, Counter] = {i: Counter() for i in self.instances}
        self.truths: list = []
        self.commands: list = []
        self.arrivals: dict[tuple[str, str, int], float] = {}
        self.baseline: dict[Instance, Counter] = {}
        self._resyncs_before: dict[Instance, int] = {}
        self.sent = 0
        self.by_kind: Counter[tuple[str, str]] = Counter()
        """Cases sent per (key, kind)."""
        self.first_sent_s = self.last_sent_s = 0.0
        self.stamps_ns = (0, 0)
        """The sim's clock when the first and the last case went out."""
        self._mine: set[bytes] = set()
        self._health = msgspec.json.Decoder(Health)
        self._cases = self.cases()
        bus.subscribe(all_keys(namespace), self._on_message)

    # -- watching ----------------------------------------------------------------
    def _on_message(self, k: str, payload: bytes) -> None:
        if payload in self._mine:
            return
        try:
            parts = split_key(k, self.namespace)
        except ValueError:
            return
        topic = parts.topic.name
        if topic == "health":
            self.health[(parts.parts["service"], parts.vehicle)] = self._health.decode(payload)
            return
        producer = self.producer.get(k)
        if producer is None:
            return
        stamp = stamp_of(payload)[0]
        self.progress[producer] = max(stamp, self.progress.get(producer, -1))
        self.arrivals[(topic, parts.vehicle, stamp)] = time.perf_counter()
        if topic in ("truth", "command"):
            (self.truths if topic == "truth" else self.commands).append(_decoder(topic).decode(payload))
        known = self.keys.get(k)
        if known is not None:
            known.latest = payload
            known.old.append((stamp, payload))

    def now_ns(self) -> int:
        """The sim's clock: the newest truth stamp seen."""
        return self.progress.get(("sim", WORLD), -1)

    def ready(self) -> bool:
        """Every service has answered past its first tick and every key has carried a valid message."""
        with self.lock:
            return (all(self.progress.get(i, -1) >= self.dt_ns for i in self.instances)
                    and all(k.latest is not None for k in self.keys.values()))

    def floor_ns(self, k: _Key) -> int:
        """A stamp every subscriber of ``k`` has processed: the oldest of their newest outputs, less a tick
        (the sim's newest output, truth k+1, answers the commands of k), less :data:`LISTENER_LAG_NS`."""
        return min(self.progress[s] for s in k.subscribers) - self.dt_ns - LISTENER_LAG_NS

    # -- sending -------------------------------------------------------------------
    def send(self, n: int) -> None:
        """Publish the next ``n`` cases now, tallying the reasons their subscribers must count."""
        for _ in range(n):
            k, kind, payload, reason = next(self._cases)
            self._mine.add(payload)
            self.bus.publish(k, payload)
            with self.lock:
                for subscriber in self.keys[k].subscribers:
                    self.expected[subscriber][reason] += 1
            self.by_kind[(k, kind)] += 1
            self.sent += 1

    def cases(self) -> Iterator[tuple[str, str, bytes, str]]:
        """Endless ``(key, kind, payload, reason)``: every key and kind in a seeded order, round after round."""
        pairs = [(k, kind) for k in self.keys for kind in KINDS]
        while True:
            for i in self.rng.permutation(len(pairs)):
                k, kind = pairs[i]
                with self.lock:
                    known = self.keys[k]
                    case = make_case(self.rng, kind, known.topic, known.vehicle, known.latest, list(known.old),
                                     self.floor_ns(known), self.now_ns(), self.dt_ns, self.live)
                if case is not None:
                    yield k, kind, *case

    def run(self, count: int, per_tick: float, *, from_ns: int = 0, timeout_s: float = 120.0,
            log=sys.stderr) -> None:
        """Once the stack is :meth:`ready` and its clock at ``from_ns``, send ``count`` cases, about
        ``per_tick`` for every tick the sim makes."""
        deadline = time.monotonic() + timeout_s
        while not self.ready() or self.now_ns() < from_ns:
            if time.monotonic() > deadline:
                raise TimeoutError("aca fuzz: the stack never made progress on every service")
            time.sleep(0.001)
        self.baseline = self._counters()
        with self.lock:
            self._resyncs_before = {i: h.resyncs for i, h in self.health.items()}
        start = self.now_ns()
        self.first_sent_s = time.perf_counter()
        while self.sent < count:
            if time.monotonic() > deadline:
                raise TimeoutError(f"aca fuzz: {self.sent} of {count} cases sent before the timeout")
            with self.lock:
                due = min(count, int(per_tick * ((self.now_ns() - start) // self.dt_ns + 1)))
            self.send(due - self.sent)
            time.sleep(0.001)
        self.last_sent_s = time.perf_counter()
        self.stamps_ns = (start, self.now_ns())
        print(f"aca fuzz: {self.sent} cases to {len(self.keys)} keys in {self.last_sent_s - self.first_sent_s:.1f} s",
              file=log, flush=True)

    # -- results -------------------------------------------------------------------
    def _counters(self) -> dict[Instance, Counter]:
        with self.lock:
            return {i: Counter({r.reason: r.count for r in h.rejects_by_reason}) for i, h in self.health.items()}

    def counted(self) -> dict[Instance, Counter]:
        """The rejects each instance's latest health message counts since the first case went out."""
        return {i: c - self.baseline.get(i, Counter()) for i, c in self._counters().items()}

    def resyncs(self, instance: Instance) -> int:
        """How often ``instance`` re-synchronised or caught up since the first case went out."""
        with self.lock:
            health, before = self.health.get(instance), self._resyncs_before.get(instance, 0)
            return 0 if health is None else health.resyncs - before

    def lag_drops(self, instance: Instance, counted: Counter) -> Counter | None:
        """The true messages ``instance`` dropped by lagging (``counted`` less what it was sent), or None
        when what it counted is not what it was sent plus such drops.

        A lockstep viz, which nothing waits for, may fall behind the loop and
        catch up (its health counts it): the ticks it skipped are refused as
        past its window, stale or incomplete. Every other count must match
        the cases exactly, and an instance that never caught up must match
        them all.
        """
        expected = self.expected[instance]
        extra = Counter(counted) - expected  # the positive differences only
        if any(counted[r] < n for r, n in expected.items()):
            return None
        if not extra:
            return extra
        topics = {k.topic for k in self.keys.values() if instance in k.subscribers}
        lagging = {INCOMPLETE} | {f(t) for f in (stale_reason, unawaited_reason) for t in topics}
        return extra if self.resyncs(instance) > 0 and set(extra) <= lagging else None

    def wait_counted(self, timeout_s: float = 10.0) -> bool:
        """Wait until every instance's health counts what it was sent (and what it dropped by lagging, see
        :meth:`lag_drops`); whether it did."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            counted = self.counted()
            if all(self.lag_drops(i, counted.get(i, Counter())) is not None for i in self.instances):
                return True
            time.sleep(0.1)
        return False

    def tick_us(self, first_ns: int, last_ns: int) -> list[float]:
        """Wall time (us) between an equipped vehicle's consecutive commands, for the stamps given.

        In lockstep that is one tick of the loop: the sim's step and the
        pipeline's five hops. Both ends cross the same path to this session,
        so its own links do not bias it as they would a truth-to-command time.
        """
        with self.lock:
            out = []
            for (topic, vehicle, stamp), t in self.arrivals.items():
                previous = self.arrivals.get((topic, vehicle, stamp - self.dt_ns))
                if topic == "command" and first_ns <= stamp <= last_ns and previous is not None:
                    out.append((t - previous) * 1e6)
            return out
