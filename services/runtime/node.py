"""The node: one pure core on a bus.

A node decodes each input with the typed decoder of its topic (built once),
joins the inputs by stamp (it fires when it holds one message of every input
slot for the same stamp), calls the core's step, and publishes the outputs.
It never lets bad input through or down: an undecodable message, a number
that is not finite or not physical (:mod:`schemas.validate`), a message for
another vehicle than its key's or from another service than the topic's
producer, an implausible stamp, or a step that raises is rejected
(:class:`Reject`) with a reason naming the field and the rule, counted by
reason, and the node goes on. Reasons carry no values (those go to the
log), so a flood of bad input cannot grow the health message.

A lagged input (``Core.lagged``) joins the group of the tick after its
stamp: the message of tick k completes the group of k + 1, and the first
group the node steps on needs none. A lockstep step thus always has the
message of the previous tick, whichever of its inputs came first.

What a plausible stamp is, is decided where it is received (:meth:`Node.admit`):

* lockstep: the next stamp is known. The sim waits on its tick k
  (``Core.awaits``) and takes a command for that stamp only, and only if
  it answers the truth the sim sent (``Core.admits``: forged commands
  published ahead cannot fly it from tick to tick); every other core takes
  the tick after the last it stepped on (viz, which nothing waits for, up
  to ``Core.lead_ticks`` later, and it catches up with a loop that ran
  further ahead after :data:`RESYNC_AFTER` rising stamps), nothing off the
  tick grid. A stamp it does not await can complete no group.
* live (real time): a stamp more than ``Core.live_lead_ticks`` ticks ahead
  of the node's own scenario clock is refused and never becomes the last.
  The clock is the paced sim's tick, else the newest stamp taken plus the
  wall time since. A stream the node finds stale
  :data:`RESYNC_AFTER` times in a row, rising and far behind, means the
  last was the outlier: the node re-synchronises on the stream. So one
  forged message costs that stream at most the lead, never the rest of
  the run.

Everything here is deterministic except the step timing it measures for
health and, in a live run, the wall time of its clock (see :meth:`Node.tick`).
"""

from __future__ import annotations

import re
import sys
import time
from collections import Counter, deque

import msgspec

from uav_aca.schemas import TOPICS, Header, Health, RejectCount, first_invalid, key
from uav_aca.services.graph import Core, Slot
from uav_aca.services.runtime.bus import Bus

REJECT_LOG_EVERY_S = 1.0
MAX_PENDING = 128
"""Stamps whose inputs a node gathers at once: the oldest incomplete one is dropped beyond."""
INCOMPLETE = "incomplete inputs for a `header.stamp_ns`"
"""The reason a group dropped before all its inputs came is counted under."""
RESYNC_AFTER = 3
"""Stamps in a row on one slot, each at most the lead after the one before (a stream), that re-synchronise a
live node they are all far behind, or make a lockstep viz they are all far ahead of catch up."""


class Reject(Exception):
    """An input refused: ``reason`` is what health counts, ``detail`` the values the log adds."""

    def __init__(self, reason: str, detail: str = ""):
        super().__init__(reason)
        self.reason = reason
        self.detail = detail


_VALUES = re.compile(r"\[\d+\]| = [^:]+(?=:)| \(byte \d+\)")


def without_values(text: str) -> str:
    """A decoder's or validator's message as a reason: list indices as ``[*]``, no ``= value``, no byte offset."""
    return _VALUES.sub(lambda m: "[*]" if m.group().startswith("[") else "", text)


def stale_reason(topic: str) -> str:
    return f"{topic}: `header.stamp_ns` not after the last"


def unawaited_reason(topic: str) -> str:
    """Lockstep: a stamp past the tick the node waits on."""
    return f"{topic}: `header.stamp_ns` is not the awaited tick"


def off_tick_reason(topic: str) -> str:
    return f"{topic}: `header.stamp_ns` is not on the tick grid"


def future_reason(topic: str) -> str:
    """Live: a stamp too far ahead of the node's own clock."""
    return f"{topic}: `header.stamp_ns` ahead of the receiver's clock by more than the lead"


def wrong_source_reason(topic: str) -> str:
    return f"{topic}: `header.source` is not {TOPICS[topic].producer!r}, the topic's producer"


def screen(decoder: msgspec.json.Decoder, topic: str, vehicle: str, payload: bytes):
    """``payload`` decoded, if it is well-formed, plausible and about ``vehicle``; else :class:`Reject`.

    The checks that need no state: what every subscriber of a key says of the same bytes.
    """
    try:
        msg = decoder.decode(payload)
    except (msgspec.DecodeError, msgspec.ValidationError) as exc:
        raise Reject(f"decode {topic}: {without_values(str(exc))}", str(exc)) from None
    except RecursionError:  # an unknown field nested deeper than the decoder goes
        raise Reject(f"decode {topic}: JSON nested too deeply") from None
    bad = first_invalid(msg)
    if bad is not None:
        raise Reject(f"{topic}: {without_values(bad)}", bad)
    got = getattr(msg, "vehicle", vehicle)
    if got != vehicle:
        raise Reject(f"{topic}: `vehicle` is not {vehicle!r}, the key's", f"got {got!r}")
    producer = TOPICS[topic].producer
    if producer is not None and msg.header.source != producer:
        raise Reject(wrong_source_reason(topic), f"got {msg.header.source!r}")
    return msg


def _stream(runs: dict, slot: Slot, stamp: int, gap_ns: int) -> bool:
    """Whether ``stamp`` makes the run of ``slot`` in ``runs`` (count, last stamp) :data:`RESYNC_AFTER` stamps
    long, each after the one before by at most ``gap_ns``: a stream, not stamps scattered by a forger."""
    count, previous = runs.get(slot, (0, -1))
    count = count + 1 if 0 < stamp - previous <= gap_ns else 1
    runs[slot] = (count, stamp)
    return count >= RESYNC_AFTER


class Node:
    """Run ``core`` on ``bus`` under ``namespace``.

    ``join=False`` (the real-time sim) only keeps the latest message of each
    slot; the shell then steps on its own clock with :meth:`run_step` and
    keeps :attr:`last_stamp` at that clock. A message is then taken when it
    is newer than the last one taken on its slot that was not ahead of the
    clock, and at most the lead ahead: a stale or replayed command is never
    flown, and a forged one ahead is replaced by the next true one.
    ``on_input(slot, msg)`` is called with every decoded input (the shell's
    latency measurement). ``live`` (a real-time run) lets a core's clock
    input drive it when other inputs are late or lost (``Core.clock``):
    stale data become the step's to judge, never a hang. A lockstep run
    never needs it (each stamp's inputs all come before the next stamp's).
    ``announce`` (a service process) logs the first accepted input and the
    first output, so a log shows how far a run that failed got.
    """

    def __init__(self, core: Core, bus: Bus, namespace: str, *, join: bool = True, on_input=None,
                 log=sys.stderr, live: bool = False, announce: bool = False):
        self.core = core
        self.bus = bus
        self.namespace = namespace
        self.state = core.state
        self.log = log
        self.join = join
        self.on_input = on_input
        self.live = live
        self._unannounced = {"input", "output"} if announce else set()
        self.clock_seen: tuple[int, int] | None = None
        """Live: (stamp, monotonic wall ns) of the latest accepted clock input."""
        self._encoder = msgspec.json.Encoder()
        self._decoders = {t: msgspec.json.Decoder(TOPICS[t].type) for t in {s.topic for s in core.inputs}}
        self._slot_of: dict[str, Slot] = {}
        self._keys: dict[Slot, str] = {}
        self._pending: dict[int, dict[Slot, object]] = {}
        self.latest: dict[Slot, object] = {}
        self.last_stamp = -1
        self._newest: tuple[int, int] | None = None
        """Live: (stamp, monotonic ns) of the newest stamp taken: the clock runs on from there."""
        self._taken: dict[Slot, int] = {}
        """Unjoined: per slot, the newest stamp taken that was not ahead of the clock."""
        self._behind: dict[Slot, tuple[int, int]] = {}
        """Live: per slot, (count, stamp) of the run of stale stamps that may re-synchronise it."""
        self._ahead: dict[Slot, tuple[int, int]] = {}
        """Lockstep viz: per slot, (count, stamp) of the run of stamps past its window that makes it catch up."""
        self.resyncs = 0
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
    def reject(self, reason: str, detail: str = "") -> None:
        self.rejects[reason] += 1
        now = time.monotonic()
        if now - self._last_log >= REJECT_LOG_EVERY_S:  # bounded-rate log
            self._last_log = now
            print(f"{self.name}: rejected: {reason}" + (f" ({detail})" if detail else ""), file=self.log)

    @property
    def input_keys(self) -> list[str]:
        return sorted(self._slot_of)

    @property
    def name(self) -> str:
        return f"{self.core.service}[{self.core.vehicle}]"

    def reject_summary(self) -> str:
        """Every reject so far, by reason (one log line)."""
        total = sum(self.rejects.values())
        return f"{self.name}: {total} rejected of {self.inputs} inputs" + (
            ": " + "; ".join(f"{c} x {r}" for r, c in self.rejects.most_common()) if total else "")

    def _announce(self, what: str, k: str, msg) -> None:
        self._unannounced.discard(what)
        header = getattr(msg, "header", None)
        at = f" at t = {header.stamp_ns * 1e-9:.3f} s" if header is not None else ""
        print(f"{self.name}: first {what} {k}{at}", file=self.log, flush=True)

    def clock_ns(self, now_ns: int) -> int | None:
        """Live: the node's scenario clock at monotonic ``now_ns`` (None before its first input): the
        paced sim's tick, else the newest stamp it took plus the wall time since."""
        if not self.join:
            return None if self.last_stamp < 0 else self.last_stamp
        if self._newest is None:
            return None
        stamp, wall = self._newest
        return stamp + now_ns - wall

    def admit(self, slot: Slot, msg, now_ns: int) -> str | None:
        """Why ``msg`` on ``slot`` is implausible for this node now (a reject reason), or None."""
        topic, dt, stamp, core = slot.topic, self.core.dt_ns, msg.header.stamp_ns, self.core
        if not self.live:
            if dt and stamp % dt:
                return off_tick_reason(topic)
            if core.awaits is not None:
                awaited = core.awaits(self.state)
                if stamp != awaited:
                    return stale_reason(topic) if stamp < awaited else unawaited_reason(topic)
                return None if core.admits is None else core.admits(self.state, slot, msg)
            if self.last_stamp >= 0 and stamp > self.last_stamp + core.lead_ticks * dt:
                return unawaited_reason(topic)
            return None
        clock = self.clock_ns(now_ns)
        if clock is not None and stamp > clock + self.core.live_lead_ticks * dt:
            return future_reason(topic)
        return None

    def handle(self, k: str, payload: bytes) -> None:
        """One message from the bus."""
        slot = self._slot_of[k]
        self.inputs += 1
        try:
            msg = screen(self._decoders[slot.topic], slot.topic, slot.vehicle, payload)
        except Reject as r:
            self.reject(r.reason, r.detail)
            return
        stamp = msg.header.stamp_ns
        now = time.monotonic_ns() if self.live else 0
        why = self.admit(slot, msg, now)
        if why is not None and not (why == unawaited_reason(slot.topic) and self._catch_up(slot, stamp)):
            self.reject(why, f"{stamp}, the last {self.last_stamp}")
            return
        if slot in self.core.lagged:
            stamp += self.core.dt_ns  # (a stamp past the window was refused above, before the shift)
        if not self.join:
            self._take_latest(slot, msg, stamp)
            return
        if stamp <= self.last_stamp:
            held = self.latest.get(slot)
            if self.live and (held is None or stamp > held.header.stamp_ns):
                self.latest[slot] = msg  # too late for its stamp's group, still the freshest of its slot
            if not (self.live and self._resync(slot, stamp)):
                self.reject(stale_reason(slot.topic), f"{stamp}, the last {self.last_stamp}")
                return
        self._behind.pop(slot, None)
        self._ahead.pop(slot, None)
        if self.live and (self._newest is None or stamp > self._newest[0]):
            self._newest = (stamp, now)
        self.latest[slot] = msg
        self._accepted(k, slot, msg)
        group = self._pending.get(stamp)
        if group is None:
            group = self._pending[stamp] = {}
            if len(self._pending) > MAX_PENDING:  # a lagging viz, or forged stamps ahead: the oldest goes
                oldest = min(self._pending)
                del self._pending[oldest]
                self.reject(INCOMPLETE, str(oldest))
                if oldest == stamp:
                    return
        if slot in group:
            self.reject(f"{slot.topic}: `header.stamp_ns` duplicate", str(stamp))
            return
        group[slot] = msg
        clocked = self.live and slot == self.core.clock
        if clocked:
            self.clock_seen = (stamp, now)
        if len(group) == len(self.core.inputs) or (
                self.last_stamp < 0 and len(group) == len(self.core.inputs) - len(self.core.lagged)
                and not any(s in group for s in self.core.lagged)):
            self.fire(stamp)
        elif clocked:
            self.fire_stale(stamp)

    def _accepted(self, k: str, slot: Slot, msg) -> None:
        if "input" in self._unannounced:
            self._announce("input", k, msg)
        if self.on_input is not None:
            self.on_input(slot, msg)

    def _take_latest(self, slot: Slot, msg, stamp: int) -> None:
        """Unjoined: hold ``msg`` as its slot's latest if it is newer than the last taken on the clock."""
        if stamp <= self._taken.get(slot, -1):
            self.reject(stale_reason(slot.topic), f"{stamp}, the last {self._taken[slot]}")
            return
        if stamp <= self.last_stamp:
            self._taken[slot] = stamp  # ahead of the clock (by at most the lead): the next true one replaces it
        self.latest[slot] = msg
        self._accepted(key(slot.topic, slot.vehicle, self.namespace), slot, msg)

    def _catch_up(self, slot: Slot, stamp: int) -> bool:
        """Lockstep, a core nothing waits for (``lead_ticks`` > 1: viz): whether ``stamp``, past its window,
        completes :data:`RESYNC_AFTER` in a row on ``slot``, each after the one before by at most the window
        (a stream, as the loop's is) -- the loop ran that far ahead of it, and it jumps to the loop's tick.
        Forged stamps scattered ahead cannot make it jump."""
        if self.live or self.core.lead_ticks <= 1:
            return False
        if not _stream(self._ahead, slot, stamp, self.core.lead_ticks * self.core.dt_ns):
            return False
        print(f"{self.name}: caught up on {slot.topic} at {stamp}: the loop was {RESYNC_AFTER} stamps past "
              f"{self.core.lead_ticks} ticks after the last, {self.last_stamp}", file=self.log, flush=True)
        self.resyncs += 1
        self._ahead.clear()
        self._pending.clear()
        self.last_stamp = stamp - self.core.dt_ns
        return True

    def _resync(self, slot: Slot, stamp: int) -> bool:
        """Live: whether the stale ``stamp`` on ``slot`` completes a run that re-synchronises the node on it.

        A stale stamp within the lead of the last is a late message (the clock input fired its group);
        :data:`RESYNC_AFTER` in a row further behind, each after the one before by at most the lead, are a
        stream the last jumped away from.
        """
        if stamp >= self.last_stamp - self.core.live_lead_ticks * self.core.dt_ns:
            return False
        if not _stream(self._behind, slot, stamp, self.core.live_lead_ticks * self.core.dt_ns):
            return False
        print(f"{self.name}: re-synchronised on {slot.topic} at {stamp}: the last, {self.last_stamp}, was "
              f"{RESYNC_AFTER} rising stamps ahead of it", file=self.log, flush=True)
        self.resyncs += 1
        self._newest = None  # the clock too was the outlier's
        self._pending.clear()
        self.last_stamp = stamp - 1
        self._behind.clear()
        return True

    def fire(self, stamp: int) -> None:
        """Step on the complete group of ``stamp``; older incomplete groups are dropped and counted."""
        inputs = self._pending.pop(stamp)
        for old in [s for s in self._pending if s < stamp]:
            del self._pending[old]
            self.reject(INCOMPLETE, str(old))
        self.last_stamp = stamp
        self.run_step(inputs)

    def fire_stale(self, stamp: int) -> None:
        """Live: the clock input moved on to ``stamp``; the older groups it opened fire, missing inputs the latest."""
        for old in sorted(s for s in self._pending if s < stamp):
            group = self._pending.get(old)
            if group is not None and self.core.clock in group and all(s in self.latest for s in self.core.inputs):
                group.update({s: self.latest[s] for s in self.core.inputs if s not in group})
                self.fire(old)

    def tick(self, wall_ns: int) -> None:
        """Live, on the shell's clock (monotonic ``wall_ns``): the core's timer at the clock input's last
        stamp plus the wall time since it came, with the latest inputs. The step decides whether a
        silent clock input is worth a message (the avoidance contingency)."""
        if not self.live or self.core.timer is None or self.clock_seen is None or self.done():
            return
        if not all(s in self.latest for s in self.core.inputs):
            return
        stamp, seen = self.clock_seen
        try:
            self.state, outputs = self.core.timer(self.state, dict(self.latest), stamp + wall_ns - seen)
        except Exception as exc:  # as for a step: counted, never raised
            self.reject(f"timer: {type(exc).__name__}", str(exc))
            return
        self.publish(outputs)

    def run_step(self, inputs: dict) -> None:
        if self.done():  # a finished source does not step again
            return
        t0 = time.perf_counter()
        try:
            self.state, outputs = self.core.step(self.state, inputs)
        except Exception as exc:  # a bad input must not take the service down
            self.reject(f"step: {type(exc).__name__}", str(exc))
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
                k = self._keys[slot] = key(slot.topic, slot.vehicle, self.namespace, **dict(slot.parts))
            self.bus.publish(k, self._encoder.encode(msg))
            self.outputs += 1
            if "output" in self._unannounced:
                self._announce("output", k, msg)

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
            step_p50_us=pick(0.5), step_p99_us=pick(0.99), wall_ns=time.time_ns(),
            alerts=self.core.alerts(self.state), resyncs=self.resyncs, **extra,
        )

    def health_sample(self, **extra) -> tuple[str, bytes]:
        """``(key, payload)`` of the health message now: built under the bus lock, published outside it.

        A put with blocking congestion control may wait for the router, which
        may be waiting to deliver to this session, whose receive threads wait
        for the lock: publishing while holding it can deadlock under load.
        """
        k = key("health", self.core.vehicle, self.namespace, service=self.core.service)
        return k, self._encoder.encode(self.health(**extra))
