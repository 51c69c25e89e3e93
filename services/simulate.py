"""`aca simulate`: the whole service graph in one process, on the memory bus.

The same cores as the distributed stack (sim, perception, estimation,
conflict, avoidance per equipped vehicle), the same encoded bytes between
them, delivered in publication order; the run is over when the sim has
published its last tick. What a :class:`Flight` keeps is what ``aca up``
collects from Zenoh, so both write the same report.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import msgspec

from uav_aca.schemas import TOPICS, AvoidanceCommand, ConflictAssessment, Scenario, VehicleState, split_key, wildcard
from uav_aca.services.graph import instances, make_core
from uav_aca.services.runtime.bus import MemoryBus
from uav_aca.services.runtime.node import MAX_STAMP_JUMP_NS, Node, Reject, screen

NAMESPACE = "aca"


@dataclass
class Flight:
    """The messages of a run that the report reads, in arrival order."""

    scenario: Scenario
    truths: list[VehicleState] = field(default_factory=list)
    assessments: list[ConflictAssessment] = field(default_factory=list)
    commands: list[AvoidanceCommand] = field(default_factory=list)

    def final_stamp_ns(self) -> int:
        return round(self.scenario.duration_s / self.scenario.dt_s) * round(self.scenario.dt_s * 1e9)

    def complete(self) -> bool:
        """Every vehicle's truth of the last tick has arrived, and every equipped vehicle's command for it."""
        last = self.final_stamp_ns()
        equipped = sum(v.equipped for v in self.scenario.vehicles)
        return (sum(t.header.stamp_ns == last for t in self.truths[-len(self.scenario.vehicles):])
                == len(self.scenario.vehicles)
                and sum(c.header.stamp_ns == last for c in self.commands[-max(equipped, 1):]) == equipped)

    def consumed_commands(self) -> list[AvoidanceCommand]:
        """The commands the sim flew: those of every tick but the last."""
        last = self.final_stamp_ns()
        return [c for c in self.commands if c.header.stamp_ns < last]


class Collector:
    """Subscribes to truths, assessments and commands of a namespace and decodes them into a Flight."""

    KINDS = {"truth": "truths", "assessment": "assessments", "command": "commands"}

    def __init__(self, flight: Flight, bus, namespace: str):
        self.flight = flight
        self.namespace = namespace
        self._decoders = {t: msgspec.json.Decoder(TOPICS[t].type) for t in self.KINDS}
        self._parts_of: dict = {}
        self._last_stamp: dict[str, int] = {}
        self.rejected = 0
        for topic in self.KINDS:
            bus.subscribe(wildcard(topic, namespace), self.handle)

    def handle(self, k: str, payload: bytes) -> None:
        """Keep a message that passes the services' own screening (:func:`screen`) and is newer than the
        last of its key, by less than a stamp jump (as a node judges it); drop and count the rest.

        Every producer's stamps rise, so a stale, replayed or far-future message is a forgery or a
        fault, and the report must not fly it."""
        try:
            parts = self._parts_of.get(k) or self._parts_of.setdefault(k, split_key(k, self.namespace))
            topic = parts.topic.name
            msg = screen(self._decoders[topic], topic, parts.vehicle, payload)
        except (Reject, ValueError):  # ValueError: a key outside the registry
            self.rejected += 1
            return
        stamp, last = msg.header.stamp_ns, self._last_stamp.get(k)
        if last is not None and not 0 < stamp - last <= MAX_STAMP_JUMP_NS:
            self.rejected += 1
            return
        self._last_stamp[k] = stamp
        getattr(self.flight, self.KINDS[topic]).append(msg)


def fly(scenario: Scenario) -> Flight:
    """Fly ``scenario`` to its end; the same scenario always gives the same messages."""
    bus = MemoryBus()
    flight = Flight(scenario)
    Collector(flight, bus, NAMESPACE)
    nodes = [Node(make_core(service, scenario, vehicle), bus, NAMESPACE) for service, vehicle in instances(scenario)]
    nodes[0].start()  # the sim: the whole lockstep run unrolls from its first tick
    if not flight.complete():
        raise RuntimeError(f"{scenario.name}: the run stalled before its last tick")
    return flight
