"""`aca simulate`: the whole service graph in one process, on the memory bus.

The same cores as the distributed stack (sim, perception, estimation,
conflict, avoidance per equipped vehicle), the same encoded bytes between
them, delivered in publication order; the run is over when the sim has
published its last tick. What a :class:`Flight` keeps is what ``aca up``
collects from Zenoh, so both write the same report.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import msgspec

from uav_aca.schemas import (TOPICS, AvoidanceCommand, ConflictAssessment, Scenario, VehicleState, crc32_of, split_key,
                             wildcard)
from uav_aca.services.graph import instances, make_core
from uav_aca.services.runtime.bus import MemoryBus
from uav_aca.services.runtime.node import Node, Reject, screen

NAMESPACE = "aca"


SEEN_KEPT = 10
"""Messages outside the run's sequence described in full (the rest are counted)."""
CANDIDATES_KEPT = 4096
"""Commands received and not (yet) flown, kept per vehicle to be matched with the truths' word."""


@dataclass
class Flight:
    """The messages of a run that the report reads: exactly the sim's ticks and the commands it flew.

    ``outside`` counts, by ``(topic, why)``, what came on those keys and is
    not part of the run (:class:`Collector`); ``seen`` describes the first
    :data:`SEEN_KEPT` of them. ``restarts``: processes `aca up` restarted
    (whose re-answers the sim does not fly).
    """

    scenario: Scenario
    truths: list[VehicleState] = field(default_factory=list)
    assessments: list[ConflictAssessment] = field(default_factory=list)
    commands: list[AvoidanceCommand] = field(default_factory=list)
    outside: Counter = field(default_factory=Counter)
    seen: list[str] = field(default_factory=list)
    owed: dict[str, list[int]] = field(default_factory=dict)
    """Per vehicle, the commands the truths say were flown that have not come yet (CRC-32s, in order)."""
    unflown: dict[str, dict[int, AvoidanceCommand]] = field(default_factory=dict)
    """Per vehicle, the commands received that the sim has not flown, by CRC-32."""
    answered_last: set[str] = field(default_factory=set)
    live: bool = False
    restarts: int = 0

    def final_stamp_ns(self) -> int:
        return round(self.scenario.duration_s / self.scenario.dt_s) * round(self.scenario.dt_s * 1e9)

    def complete(self) -> bool:
        """Every vehicle's truth of the last tick has arrived, every command the sim flew, and every
        equipped vehicle's command for the last tick (so every service has processed it)."""
        last = self.final_stamp_ns()
        return (sum(t.header.stamp_ns == last for t in self.truths[-len(self.scenario.vehicles):])
                == len(self.scenario.vehicles) and not any(self.owed.values())
                and self.answered_last >= {v.id for v in self.scenario.vehicles if v.equipped})

    def consumed_commands(self) -> list[AvoidanceCommand]:
        """The commands the sim flew, in the order it flew them (its truths say which: ``command_crc32``)."""
        return self.commands

    def untrustworthy(self) -> str | None:
        """What makes this run's report not evidence: a truth ahead of the sim's sequence (a jump, a hole, a
        tick from nowhere) or a second, different truth of a tick, an answer for a tick past the run's end,
        and in lockstep with no restart a command the sim did not fly (every true one is). One line with
        the first messages seen; None when nothing did."""
        bad = {k: n for k, n in self.outside.items() if k[1] in UNTRUSTED}
        unflown = sum(len(c) for c in self.unflown.values())
        if not self.live and not self.restarts and unflown:
            bad[("command", NOT_FLOWN)] = unflown
        if not bad:
            return None
        counts = ", ".join(f"{n} {topic} {why}" for (topic, why), n in sorted(bad.items()))
        return f"messages outside the sim's tick sequence: {counts}; first seen: " + "; ".join(self.seen)


AHEAD, CONFLICTING, REPEATED, MALFORMED = "ahead of the sequence", "conflicting", "repeated or stale", "malformed"
NOT_FLOWN = "not flown"
UNTRUSTED = (AHEAD, CONFLICTING)
"""What no run of the sim can produce: a jump, a hole or a tick from nowhere, or two truths of one tick."""


class Collector:
    """Subscribes to truths, assessments and commands of a namespace and keeps, in a Flight, exactly the
    ticks the sim flew and the commands it flew.

    A vehicle's truths must come tick after tick from 0 (the sim publishes every tick, in order, on one
    link). The commands kept are those the truths say the sim flew (``command_crc32``), matched
    whichever comes first: the report never holds a command because of when it came. Assessments
    come in order from one service: in lockstep tick after tick, live rising. Anything else is counted in ``flight.outside``
    by why: a message that fails the services' own screening, a repeated or stale one, and what fails
    the run (:meth:`Flight.untrustworthy`) -- a truth ahead of the sequence or a second, different truth
    of a tick, an assessment ahead of its sequence, an answer stamped past the run's last tick.
    """

    KINDS = {"truth": "truths", "assessment": "assessments", "command": "commands"}

    def __init__(self, flight: Flight, bus, namespace: str, *, live: bool = False):
        self.flight = flight
        flight.live = live
        self.namespace = namespace
        self.dt_ns = round(flight.scenario.dt_s * 1e9)
        self.final_ns = flight.final_stamp_ns()
        self._decoders = {t: msgspec.json.Decoder(TOPICS[t].type) for t in self.KINDS}
        self._parts_of: dict = {}
        self._last: dict[str, tuple[int, bytes]] = {}
        self._flown: dict[str, int] = {}
        """Per vehicle, the CRC-32 of the command flown last."""
        self._kept: dict[str, set[int]] = {}
        """Per vehicle, the CRC-32s of the commands kept (flown)."""
        for topic in self.KINDS:
            bus.subscribe(wildcard(topic, namespace), self.handle)

    def handle(self, k: str, payload: bytes) -> None:
        topic = k
        try:
            parts = self._parts_of.get(k) or self._parts_of.setdefault(k, split_key(k, self.namespace))
            topic, vehicle = parts.topic.name, parts.vehicle
            msg = screen(self._decoders[topic], topic, vehicle, payload)
        except (Reject, ValueError) as exc:  # ValueError: a key outside the registry
            self._outside(topic, MALFORMED, str(exc))
            return
        stamp = msg.header.stamp_ns
        last, last_payload = self._last.get(k, (-self.dt_ns, b""))
        if topic == "truth":
            if stamp == last + self.dt_ns:
                self._keep(k, topic, msg, payload)
                self._flew(vehicle, msg.command_crc32)
            elif stamp == last and payload != last_payload:
                self._outside(topic, CONFLICTING, f"a second truth of {vehicle} at t = {stamp * 1e-9:.2f} s")
            else:
                self._outside(topic, REPEATED if stamp <= last else AHEAD,
                              f"truth of {vehicle} at t = {stamp * 1e-9:.2f} s after t = {last * 1e-9:.2f} s")
        elif stamp > self.final_ns:
            self._outside(topic, AHEAD, f"{topic} of {vehicle} at t = {stamp * 1e-9:.2f} s, past the run's end")
        elif topic == "command":
            self._received(vehicle, msg)
        elif stamp <= last:
            self._outside(topic, REPEATED, "")
        elif self.flight.live or stamp == last + self.dt_ns:  # one conflict service, one link: in order
            self._keep(k, topic, msg, payload)
        else:
            self._outside(topic, AHEAD, f"{topic} of {vehicle} at t = {stamp * 1e-9:.2f} s after "
                                        f"t = {last * 1e-9:.2f} s")

    def _flew(self, vehicle: str, crc: int) -> None:
        """A truth of ``vehicle`` says the sim flew the command ``crc`` into it (-1: none)."""
        if crc < 0 or crc == self._flown.get(vehicle):  # real time: the same command again
            return
        self._flown[vehicle] = crc
        self.flight.owed.setdefault(vehicle, []).append(crc)
        self._pay(vehicle)

    def _received(self, vehicle: str, msg: AvoidanceCommand) -> None:
        if msg.header.stamp_ns == self.final_ns:  # answers the last tick, which the sim does not fly
            self.flight.answered_last.add(vehicle)
            return
        unflown = self.flight.unflown.setdefault(vehicle, {})
        crc = crc32_of(msg)
        if crc in unflown or crc in self._kept.get(vehicle, ()):  # a replay
            self._outside("command", REPEATED, "")
            return
        unflown[crc] = msg
        if len(unflown) > CANDIDATES_KEPT:
            del unflown[next(iter(unflown))]
        self._pay(vehicle)

    def _pay(self, vehicle: str) -> None:
        """Keep, in the order flown, the owed commands that have come."""
        owed, unflown = self.flight.owed.get(vehicle, []), self.flight.unflown.get(vehicle, {})
        while owed and owed[0] in unflown:
            crc = owed.pop(0)
            self._kept.setdefault(vehicle, set()).add(crc)
            self.flight.commands.append(unflown.pop(crc))

    def _keep(self, k: str, topic: str, msg, payload: bytes) -> None:
        self._last[k] = (msg.header.stamp_ns, payload)
        getattr(self.flight, self.KINDS[topic]).append(msg)

    def _outside(self, topic: str, why: str, what: str) -> None:
        self.flight.outside[(topic, why)] += 1
        if why in UNTRUSTED and len(self.flight.seen) < SEEN_KEPT:
            self.flight.seen.append(f"{why}: {what}")

    @property
    def rejected(self) -> int:
        return sum(self.flight.outside.values())


def fly(scenario: Scenario, on_coordination=None) -> Flight:
    """Fly ``scenario`` to its end; the same scenario always gives the same messages.

    ``on_coordination`` gets every coordination message decoded (the two-equipped campaign counts them)."""
    bus = MemoryBus()
    flight = Flight(scenario)
    Collector(flight, bus, NAMESPACE)
    if on_coordination is not None:
        decoder = msgspec.json.Decoder(TOPICS["coordination"].type)
        bus.subscribe(wildcard("coordination", NAMESPACE), lambda k, payload: on_coordination(decoder.decode(payload)))
    nodes = [Node(make_core(service, scenario, vehicle), bus, NAMESPACE) for service, vehicle in instances(scenario)]
    nodes[0].start()  # the sim: the whole lockstep run unrolls from its first tick
    if not flight.complete():
        raise RuntimeError(f"{scenario.name}: the run stalled before its last tick")
    return flight
