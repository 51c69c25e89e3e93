"""The service graph, declared once: which service consumes and produces which key.

Every service instance is a :class:`Core`: its input slots (topic, vehicle),
its output topics, and a pure step over the messages of one stamp. The
launcher starts one process per core, the in-process run puts every core on
one memory bus, and the recorder and replay read the same declarations.

Per equipped vehicle V (``own`` = V, ``all`` = every vehicle)::

    truth[all]                   -> perception[V] -> detections[V]
    detections[V]                -> estimation[V] -> tracks[V]
    truth[V], tracks[V]          -> conflict[V]   -> assessment[V]
    truth[V], tracks[V], assessment[V] -> avoidance[V] -> command[V] (+ coordination[V])
    command[every equipped]      -> sim           -> truth[all] (next tick)
    truth[all], tracks[V], assessment[V], command[V] -> viz[V] -> viz_scene[V], viz_log[V], viz_tf[V]

``viz`` only watches: nothing waits for it, ``viz_log`` is published on
the ticks with an event only (``optional_outputs``), and ``viz_tf`` is the
own UAV's frame, which the Foxglove 3D panel follows. With a scenario
``origin`` viz also publishes the Map panel's ``viz_fix[V]`` (one stream per
vehicle and track, its parts: optional per stream) and ``viz_route[V]``.

Behind a MAVLink autopilot (``aca up --mavlink``) the ``mavlink`` edge stands in for the sim and perception
of its vehicle (:func:`mavlink_instances`, :mod:`services.mavlink.edge`).

Each stage keeps the stamp of its inputs, so a node fires when it holds one
message of every slot for the same stamp (see :mod:`services.runtime.node`).
A vehicle that ``coordinates`` (cooperative) publishes ``coordination[V]``
every tick, and its avoidance takes that of each lower id that coordinates
too (its leaders) one tick late (``Core.lagged``): the announcement of tick
k is heard at k + 1, whatever came first (:mod:`services.avoidance.coordination`).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, Callable

from uav_aca.schemas import WORLD, Scenario
from uav_aca.services.avoidance import step as avoidance
from uav_aca.services.avoidance.coordination import leads
from uav_aca.services.conflict import step as conflict
from uav_aca.services.estimation import step as estimation
from uav_aca.services.perception import step as perception
from uav_aca.services.sim import step as sim
from uav_aca.services.viz import geo, step as viz


PIPELINE = ("perception", "estimation", "conflict", "avoidance")
"""The per-vehicle services on the avoidance loop (the sim waits for their commands)."""
PER_VEHICLE = (*PIPELINE, "viz")
SERVICES = ("sim", *PER_VEHICLE)


@dataclass(frozen=True, order=True)
class Slot:
    """One input or output stream: a registry topic name, the vehicle it is about and, for a topic that
    declares parts, their values (``(("source", "track"), ("id", "T1"))``)."""

    topic: str
    vehicle: str
    parts: tuple[tuple[str, str], ...] = ()


Outputs = list[tuple[Slot, Any]]


@dataclass
class Core:
    """A pure service instance: ``step(state, {slot: msg}) -> (state, [(slot, msg)])``.

    ``start`` (sources only) gives the first outputs; ``done(state)`` tells a
    source it has produced its last message. In a live (real-time) run,
    ``clock`` is the input that paces the core: a newer message on it fires
    the older groups it opened, their missing inputs the latest received
    (the step judges their age), and ``timer(state, inputs, now_ns)`` is
    stepped on the shell's clock while it is silent (:meth:`Node.tick`).
    ``alerts(state)`` go into the health message.

    What stamps a node takes (:meth:`services.runtime.node.Node.admit`):
    every stamp is on the grid of ``dt_ns``; in lockstep a core with
    ``awaits(state)`` (the sim: its tick) takes that stamp only, any other
    core the ``lead_ticks`` ticks after the last it stepped on (1: only the
    next); live, at most ``live_lead_ticks`` ticks
    ahead of its clock. ``admits(state, slot, msg)``, lockstep: why a
    message of the awaited stamp is still refused (the sim: a command that
    does not answer the truth it sent), or None.
    """

    service: str
    vehicle: str
    inputs: tuple[Slot, ...]
    outputs: tuple[str, ...]
    state: Any
    step: Callable[[Any, dict[Slot, Any]], tuple[Any, Outputs]]
    start: Callable[[Any], tuple[Any, Outputs]] | None = None
    done: Callable[[Any], bool] = field(default=lambda state: False)
    optional_outputs: tuple[str, ...] = ()
    clock: Slot | None = None
    timer: Callable[[Any, dict[Slot, Any], int], tuple[Any, Outputs]] | None = None
    alerts: Callable[[Any], list[str]] = field(default=lambda state: [])
    dt_ns: int = 0
    awaits: Callable[[Any], int] | None = None
    lead_ticks: int = 1
    live_lead_ticks: int = 1
    admits: Callable[[Any, Slot, Any], str | None] | None = None
    lagged: tuple[Slot, ...] = ()
    """Inputs joined one tick late: the message of tick k is in the group of k + 1 (the first group has none)."""


def equipped(scenario: Scenario) -> list[str]:
    return [v.id for v in scenario.vehicles if v.equipped]


def instances(scenario: Scenario) -> list[tuple[str, str]]:
    """Every (service, vehicle) to run for ``scenario``: the sim, then four per equipped vehicle (a vehicle
    is never called ``WORLD``: the scenario schema rejects it)."""
    return [("sim", WORLD)] + [(s, v) for v in equipped(scenario) for s in PER_VEHICLE]


MAVLINK_PIPELINE = ("estimation", "conflict", "avoidance")
"""Behind a MAVLink edge (`aca up --mavlink`): the edge stands in for the sim and perception of its vehicle."""


def mavlink_instances(scenario: Scenario, vehicle: str) -> list[tuple[str, str]]:
    """Every (service, vehicle) to run when ``vehicle`` is an autopilot's over MAVLink: the edge, then the
    rest of its pipeline (:mod:`services.mavlink.edge`)."""
    if vehicle not in equipped(scenario):
        raise ValueError(f"mavlink: vehicle {vehicle!r} is not an equipped vehicle of {scenario.name!r}")
    return [("mavlink", vehicle)] + [(s, vehicle) for s in MAVLINK_PIPELINE]


def _sim(scenario: Scenario) -> Core:
    cfg = sim.SimConfig.from_scenario(scenario)
    ticks = round(scenario.duration_s / scenario.dt_s)

    def emit(state, truths):
        return state, [(Slot("truth", t.vehicle), t) for t in truths]

    def start(_):
        return emit(*sim.init(scenario, cfg))

    def step(state, inputs):
        commands = {slot.vehicle: msg for slot, msg in inputs.items()}
        return emit(*sim.step(state, commands, cfg))

    def admits(state, slot, command):
        """A command of the awaited tick answers the truth the sim sent: a command published ahead of it
        cannot, so a run of forged commands cannot fly the sim from tick to tick."""
        if command.answers_crc32 != sim.own_truth_crc32(state, cfg, slot.vehicle):
            return UNANSWERED
        return None

    # Before its start the sim awaits nothing (-1: every command is early); then the commands of its tick.
    return Core("sim", WORLD, tuple(Slot("command", v) for v in equipped(scenario)), ("truth",),
                None, step, start, done=lambda state: state is not None and state.tick >= ticks,
                awaits=lambda state: -1 if state is None else state.tick * cfg.dt_ns, admits=admits)


def _perception(scenario: Scenario, vehicle: str) -> Core:
    cfg = perception.PerceptionConfig.from_scenario(scenario, vehicle)
    ids = [v.id for v in scenario.vehicles]

    def step(state, inputs):
        state, out = perception.step(state, [inputs[Slot("truth", v)] for v in ids], cfg)
        return state, [(Slot("detections", vehicle), out)]

    return Core("perception", vehicle, tuple(Slot("truth", v) for v in ids), ("detections",),
                perception.PerceptionState(), step)


def _estimation(scenario: Scenario, vehicle: str) -> Core:
    cfg = estimation.EstimationConfig.from_scenario(scenario, vehicle)

    def step(state, inputs):
        state, out = estimation.step(state, inputs[Slot("detections", vehicle)], cfg)
        return state, [(Slot("tracks", vehicle), out)]

    return Core("estimation", vehicle, (Slot("detections", vehicle),), ("tracks",),
                estimation.EstimationState(), step)


def _conflict(scenario: Scenario, vehicle: str) -> Core:
    cfg = conflict.ConflictConfig.from_scenario(scenario)

    def step(state, inputs):
        state, out = conflict.step(state, inputs[Slot("truth", vehicle)], inputs[Slot("tracks", vehicle)], cfg)
        return state, [(Slot("assessment", vehicle), out)]

    return Core("conflict", vehicle, (Slot("truth", vehicle), Slot("tracks", vehicle)), ("assessment",),
                conflict.ConflictState(), step)


def _avoidance(scenario: Scenario, vehicle: str) -> Core:
    cfg = avoidance.AvoidanceConfig.from_scenario(scenario, vehicle)
    slots = (Slot("truth", vehicle), Slot("tracks", vehicle), Slot("assessment", vehicle))
    heard = tuple(Slot("coordination", v.id) for v in scenario.vehicles
                  if cfg.coordinates and v.coordinates and v.id in cfg.cooperative_ids and leads(v.id, vehicle))

    def step(state, inputs, now_ns=None):
        announcements = {s.vehicle: inputs[s] for s in heard if s in inputs}
        state, out = avoidance.step(state, *(inputs[s] for s in slots), cfg, now_ns=now_ns,
                                    announcements=announcements)
        if out is None:
            return state, []
        told = None if now_ns is not None else avoidance.announce(state, out, *(inputs[s] for s in slots[:2]), cfg)
        return state, ([] if told is None else [(Slot("coordination", vehicle), told)]) + [
            (Slot("command", vehicle), out)]

    outputs = ("command", "coordination") if cfg.coordinates else ("command",)
    # (a live timer tick's contingency command announces nothing: the ticks' announcements are the stream)
    return Core("avoidance", vehicle, (*slots, *heard), outputs, avoidance.AvoidanceState(), step, clock=slots[0],
                timer=step, alerts=lambda state: state.alerts, optional_outputs=("coordination",), lagged=heard)


def _viz(scenario: Scenario, vehicle: str, **overrides) -> Core:
    cfg = viz.VizConfig.from_scenario(scenario, vehicle, **overrides)
    truth_slots = tuple(Slot("truth", v) for v in cfg.vehicles)
    own_slots = (Slot("tracks", vehicle), Slot("assessment", vehicle), Slot("command", vehicle))
    scene_slot, log_slot, tf_slot = Slot("viz_scene", vehicle), Slot("viz_log", vehicle), Slot("viz_tf", vehicle)
    own_truth = Slot("truth", vehicle)

    def step(state, inputs):
        truths, own = [inputs[s] for s in truth_slots], [inputs[s] for s in own_slots]
        state, scene, log = viz.step(state, truths, *own, cfg)
        # The log, the frame and the map first: whoever waits for the scene then has the others of that tick too.
        return state, (([(log_slot, log)] if log is not None else [])
                       + [(tf_slot, viz.frame_transform(inputs[own_truth], cfg))]
                       + (_viz_map(truths, *own, cfg) if cfg.origin is not None else []) + [(scene_slot, scene)])

    # Live, paced by the commands: every command is drawn (a contingency too), with the freshest of the rest.
    # Nothing waits for viz: it may fall behind and catch up.
    outputs = ("viz_scene", "viz_log", "viz_tf") + ((geo.FIX_TOPIC, geo.ROUTE_TOPIC) if cfg.origin is not None else ())
    return Core("viz", vehicle, (*truth_slots, *own_slots), outputs, viz.VizState(), step,
                optional_outputs=("viz_log", geo.FIX_TOPIC), clock=Slot("command", vehicle),
                lead_ticks=VIZ_LEAD_TICKS)


def _viz_map(truths, tracks, assessment, command, cfg) -> Outputs:
    """With a scenario origin: a fix per vehicle and per track, then the route (:mod:`services.viz.geo`)."""
    fixes = geo.location_fixes(truths, tracks, assessment, command, cfg)
    out = [(Slot(geo.FIX_TOPIC, cfg.vehicle, (("source", source), ("id", ident))), fix) for source, ident, fix in fixes]
    # Every fix carries the own truth's stamp, and so does the route.
    return out + [(Slot(geo.ROUTE_TOPIC, cfg.vehicle), geo.route_geojson(cfg, fixes[0][2].timestamp))]


UNANSWERED = "command: `answers_crc32` is not the truth the sim sent"
VIZ_LEAD_TICKS = 100
"""Lockstep: how many ticks viz, which nothing waits for, may fall behind the loop and catch up."""

_FACTORIES = {"perception": _perception, "estimation": _estimation, "conflict": _conflict,
              "avoidance": _avoidance, "viz": _viz}


def make_core(service: str, scenario: Scenario, vehicle: str = WORLD, **overrides) -> Core:
    """The core of ``service`` for ``vehicle`` (the sim takes no vehicle); ``overrides`` tune viz."""
    if service == "sim":
        core = _sim(scenario)
    elif service not in _FACTORIES:
        raise ValueError(f"unknown service {service!r}; one of {', '.join(SERVICES)}")
    elif vehicle not in equipped(scenario):
        raise ValueError(f"{service}: vehicle {vehicle!r} is not an equipped vehicle of {scenario.name!r}")
    else:
        core = _FACTORIES[service](scenario, vehicle, **overrides)
    return replace(core, dt_ns=round(scenario.dt_s * 1e9), live_lead_ticks=scenario.stamp_lead_ticks)
