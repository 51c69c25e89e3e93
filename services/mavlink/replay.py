"""`aca replay --mavlink`: a recorded MAVLink link through the edge's core again, every output compared.

The recording's ``mavlink/raw`` channel holds every call the edge shell made into its core, in order,
with the monotonic clock it gave (:mod:`.recording`); its ``mavlink`` metadata the edge's config. Replay
makes the same calls on a fresh :class:`.edge.EdgeState`: each frame it produces is packed as the shell's
connection packed it (MAVLink 2, system 1, the companion's component, the same sequence numbers) and must
be the byte-identical frame the recording says was sent next; each bus message it publishes (own state,
detections) must be the recorded one of its key, in order. The core is pure and takes no other input, so
on the recording's platform a replay that differs is a fault of the core or of the recording (elsewhere
the geodetic conversions' libm may differ in the last place of a bus message's floats).
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import msgspec

from uav_aca.schemas import AvoidanceCommand, ConflictAssessment, key
from uav_aca.services.mavlink import edge
from uav_aca.services.mavlink.codec import mavlink
from uav_aca.services.mavlink.link import COMPANION
from uav_aca.services.mavlink.recording import ASSESSMENT, COMMAND, IN, METADATA, OUT, RAW, TIMER, LinkEvent
from uav_aca.services.replay import ReplayError

_BUS_TYPES = {COMMAND: AvoidanceCommand, ASSESSMENT: ConflictAssessment}


@dataclass
class LinkReplay:
    """What a link replay compared."""

    calls: int = 0
    """Calls into the core replayed (frames received, bus inputs, timer calls that sent)."""
    frames_in: int = 0
    frames_out: int = 0
    """Frames the recording says were sent; each compared with the replay's."""
    bus_messages: int = 0
    """Bus messages the edge published, as recorded; each compared with the replay's."""
    first_difference: str | None = None

    @property
    def identical(self) -> bool:
        return self.first_difference is None


def read_link(path: str | Path) -> tuple[edge.EdgeConfig, str, list[LinkEvent], dict[str, list[bytes]]]:
    """The edge's config, the namespace, the link's events and the recorded bus messages by key."""
    from uav_aca.services.inspect import RecordingError, read

    try:
        contents = read(path)
    except RecordingError as exc:
        raise ReplayError(f"not a readable recording: {exc}") from None
    meta = contents.metadata.get(METADATA)
    if meta is None:
        raise ReplayError(f"{path}: no `{METADATA}` metadata: not a recording of `aca up --mavlink --record`")
    config = msgspec.json.decode(meta["edge_config"], type=edge.EdgeConfig)
    namespace = contents.metadata.get("aca", {}).get("namespace", "aca")
    decode = msgspec.json.Decoder(LinkEvent).decode
    events = [decode(data) for topic, _, data in contents.messages if topic == RAW]
    bus: dict[str, list[bytes]] = {}
    for topic, _, data in contents.messages:
        if topic != RAW:
            bus.setdefault(topic, []).append(data)
    return config, namespace, events, bus


def replay_link(path: str | Path) -> LinkReplay:
    """Replay the link recorded at ``path`` through the edge's core; what was compared and the first
    difference (None: every frame and bus message identical)."""
    config, namespace, events, bus = read_link(path)
    keys = {topic: key(topic, config.vehicle, namespace) for topic in ("truth", "detections")}
    recorded_bus = {k: bus.get(k, []) for k in keys.values()}
    published: dict[str, list[bytes]] = {k: [] for k in keys.values()}
    packer = mavlink.MAVLink(io.BytesIO(), srcSystem=1, srcComponent=COMPANION)  # sends as the shell's link
    parser = mavlink.MAVLink(None)
    encode = msgspec.json.Encoder().encode
    result, state, pending = LinkReplay(), edge.EdgeState(), []

    def differ(why: str) -> LinkReplay:
        result.first_difference = why
        return result

    for i, ev in enumerate(events):
        if ev.kind == OUT:
            result.frames_out += 1
            if not pending:
                return differ(f"event {i}: the recording sent {ev.message}, the replay nothing")
            frame, name = pending.pop(0)
            if frame != ev.data:
                return differ(f"event {i}: the recording sent {ev.message}, the replay {name} "
                              f"({'other bytes' if name == ev.message else 'another message'})")
            continue
        if pending:
            return differ(f"event {i}: the replay sent {pending[0][1]}, the recording nothing")
        result.calls += 1
        now = ev.monotonic_ns
        if ev.kind == IN:
            result.frames_in += 1
            msg = (mavlink.MAVLink_bad_data(bytearray(ev.data), "recorded") if ev.message == "BAD_DATA"
                   else parser.decode(bytearray(ev.data)))
            state, outputs, mav = edge.receive(state, msg, config, now)
            for slot, out in outputs:
                published[keys[slot.topic]].append(encode(out))
        elif ev.kind in _BUS_TYPES:
            msg = msgspec.json.decode(ev.data, type=_BUS_TYPES[ev.kind])
            if ev.kind == COMMAND:
                state, mav = edge.command(state, msg, config)
                state = edge.sent_setpoint(state, mav, now)
            else:
                state, mav = edge.assessment(state, msg, config, now)
        elif ev.kind == TIMER:
            state, mav = edge.timer(state, config, now)
        else:
            return differ(f"event {i}: unknown kind {ev.kind!r}")
        for m in mav:
            packer.send(m)
        pending = [(bytes(m.get_msgbuf()), m.get_type()) for m in mav]
    if pending:
        return differ(f"end: the replay sent {pending[0][1]}, the recording nothing")
    for k, recorded in recorded_bus.items():
        result.bus_messages += len(recorded)
        if published[k] != recorded:
            n = next((j for j, (a, b) in enumerate(zip(published[k], recorded)) if a != b),
                     min(len(published[k]), len(recorded)))
            return differ(f"{k}: message {n} differs ({len(published[k])} replayed, {len(recorded)} recorded)")
    return result
