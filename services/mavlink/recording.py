"""Recording the MAVLink link: every message in and out, decoded for Foxglove and raw for replay.

With ``aca up --mavlink ... --record FILE`` the edge process records the run's bus (the recorder's
:class:`Recorder`, on the edge's own session) and, in the same file, its link:

* ``mavlink/in/<MESSAGE>`` and ``mavlink/out/<MESSAGE>``: each message as JSON (its fields as pymavlink
  decodes them, ``sysid`` and ``compid``; a NaN or infinite float left out, JSON has none), with a JSON
  schema made from pymavlink's field types in the subset Foxglove loads;
* ``mavlink/raw``: every call the shell made into the edge's core, in order (:class:`LinkEvent`): the
  MAVLink frames received and sent as bytes, the bus messages the edge took (command, assessment) and
  the timer calls that sent something, each with the monotonic clock the core was given. That is what
  makes a replay exact (:mod:`.replay`): the core's only inputs are these and its config, recorded as
  the ``mavlink`` metadata record.

Recording-only channels, outside the namespace: they are never on the bus. Their names are spelled here
only. Each is logged at the stack's time (the latest own state's stamp, 0 before the first), published
at the wall clock.
"""

from __future__ import annotations

import math
import threading
import time
from contextlib import contextmanager

import msgspec
from msgspec import Struct

from uav_aca.schemas import foxglove_schema
from uav_aca.services.mavlink.codec import mavlink

RAW = "mavlink/raw"
METADATA = "mavlink"
IN, OUT, COMMAND, ASSESSMENT, TIMER = "in", "out", "command", "assessment", "timer"
"""The kinds of :class:`LinkEvent`: a frame received, a frame sent, a bus input, a timer call."""


def decoded_channel(direction: str, message: str) -> str:
    """The channel of one message type received (``in``) or sent (``out``)."""
    return f"mavlink/{direction}/{message}"


class LinkEvent(Struct, frozen=True, kw_only=True):
    """One call of the edge shell into its core, in the order it made them."""

    kind: str
    """``in`` (a frame received), ``out`` (a frame sent), ``command`` / ``assessment`` (a bus message
    taken), ``timer`` (the link's clock, recorded when it sent something)."""
    monotonic_ns: int
    """The shell's monotonic clock handed to the core (``now_ns``)."""
    wall_ns: int
    stamp_ns: int
    """The stack's time: the latest own state's stamp (0 before the first)."""
    message: str = ""
    """The MAVLink message type of a frame (``BAD_DATA`` for bytes that are none), the topic of a bus input."""
    data: bytes = b""
    """The frame's bytes as received or sent; the bus message's JSON; empty for the timer."""


_NUMBER = {"float": "number", "double": "number", "char": "string"}


def message_schema(cls) -> dict:
    """The JSON schema of one pymavlink message class's decoded JSON (Foxglove's subset: no null, no nested
    arrays; char arrays are strings, other arrays arrays of numbers)."""
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
    properties = {"mavpackettype": {"type": "string"}, "sysid": {"type": "integer"}, "compid": {"type": "integer"}}
    for name, ftype in zip(cls.fieldnames, cls.fieldtypes):
        kind = _NUMBER.get(ftype, "integer")
        properties[name] = {"type": "array", "items": {"type": kind}} if lengths[name] and kind != "string" \
            else {"type": kind}
    return {"title": f"mavlink.{cls.msgname}", "description": f"MAVLink 2 common {cls.msgname}, as pymavlink "
            "decodes it (units and scales of the message definition)", "type": "object", "properties": properties}


def _json_number(v) -> bool:
    return not isinstance(v, float) or math.isfinite(v)


def decoded(msg) -> dict:
    """``msg`` as JSON-ready fields, the sender's ids beside them; a field with a NaN or infinity left out."""
    fields = {k: v for k, v in msg.to_dict().items() if all(map(_json_number, v if isinstance(v, list) else [v]))}
    return {**fields, "sysid": msg.get_srcSystem(), "compid": msg.get_srcComponent()}


class Journal:
    """Writes the link to a recording: called by the edge shell under the bus lock (the writer's lock).

    It starts with the ``mavlink`` metadata record: the edge's config (what replay runs the core with) and
    the endpoint."""

    def __init__(self, writer, config, endpoint: str):
        self.writer = writer
        self._encode = msgspec.json.Encoder().encode
        writer.add_metadata(METADATA, {"edge_config": self._encode(config).decode(), "endpoint": endpoint})
        writer.declare(RAW, "mavlink.LinkEvent", foxglove_schema(LinkEvent))

    def _event(self, kind: str, now_ns: int, stamp_ns: int, message: str = "", data: bytes = b"") -> int:
        wall = time.time_ns()
        event = LinkEvent(kind=kind, monotonic_ns=now_ns, wall_ns=wall, stamp_ns=stamp_ns, message=message,
                          data=data)
        self.writer.write(RAW, self._encode(event), wall, log_time_ns=stamp_ns)
        return wall

    def frame(self, direction: str, msg, now_ns: int, stamp_ns: int) -> None:
        """A MAVLink message received (``IN``, as it came) or sent (``OUT``, as packed)."""
        name = msg.get_type()
        wall = self._event(direction, now_ns, stamp_ns, name, bytes(msg.get_msgbuf()))
        cls = mavlink.mavlink_map.get(msg.get_msgId()) if name != "BAD_DATA" else None
        if cls is None or cls.msgname != name:
            return  # garbage or a message the dialect does not know: the raw frame only
        channel = decoded_channel(direction, name)
        self.writer.declare(channel, f"mavlink.{name}", message_schema(cls))
        self.writer.write(channel, self._encode(decoded(msg)), wall, log_time_ns=stamp_ns)

    def bus_input(self, topic: str, msg, now_ns: int, stamp_ns: int) -> None:
        """A bus message the core took (``COMMAND`` or ``ASSESSMENT``)."""
        self._event(topic, now_ns, stamp_ns, topic, self._encode(msg))

    def timer(self, now_ns: int, stamp_ns: int) -> None:
        """A timer call that sent something (one that sends nothing leaves the core's state as it was)."""
        self._event(TIMER, now_ns, stamp_ns)


@contextmanager
def recording(bus, namespace: str, out, *, scenario_path, config, endpoint: str, flush_period_s: float = 0.5):
    """Record ``bus``'s namespace and the edge's link to ``out`` while in the block; yields the
    :class:`Journal`. The file is flushed every ``flush_period_s`` and finished on the way out (the bus's
    session closed first)."""
    from uav_aca.services.recorder import Recorder

    rec = Recorder(bus, namespace, out, scenario_path=scenario_path, config={"mavlink": endpoint})
    with rec.lock:
        journal = Journal(rec.writer, config, endpoint)
    stop = threading.Event()

    def flush() -> None:
        while not stop.wait(flush_period_s):
            rec.tick()

    flusher = threading.Thread(target=flush, name="mavlink-recording", daemon=True)
    flusher.start()
    try:
        yield journal
    finally:
        stop.set()
        flusher.join()
        rec.close()
