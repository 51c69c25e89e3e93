"""The MCAP writing core of the recorder: Zenoh samples in, a Foxglove-ready file out.

Pure apart from the stream it writes to: the caller supplies every sample's
key, its exact payload bytes and the receipt time, and decides when a chunk
boundary is forced (:meth:`RecordingWriter.flush`). The Zenoh shell is
:mod:`services.recorder.service`.

One MCAP channel per key expression (topic = the key), message encoding
``json``. A key of a registered topic (``schemas.split_key``) gets schema
encoding ``jsonschema`` with :func:`schemas.foxglove_schema` of the topic's
type, named after the type (``"VehicleState"``); each schema is registered
once, each channel on its key's first message. Keys outside the registry
match the caller's :class:`ExtraType` patterns (e.g. the Foxglove viz keys)
or get a schemaless channel (schema id 0), and are recorded all the same.

``log_time`` is the message's stamp on the scenario clock: ``header.stamp_ns``
(``sequence`` its ``header.seq`` mod 2**32), or the ``timestamp`` of a
Foxglove message (of its first entity for a scene), read with a decoder
that looks at nothing else; a message without a parseable stamp is logged
at its receipt time with sequence 0. ``publish_time`` is the receipt time.
"""

from __future__ import annotations

import json
from typing import IO, Any, Iterable, Mapping, NamedTuple

from mcap.writer import CompressionType, Writer

from uav_aca.schemas import DEFAULT_NAMESPACE, all_keys, foxglove_schema, split_key, stamp_of
from uav_aca.services.provenance import package_versions
from uav_aca.services.runtime.bus import key_matches

__all__ = [
    "ATTACHMENT_MEDIA_TYPE",
    "CHUNK_SIZE",
    "MESSAGE_ENCODING",
    "METADATA_NAME",
    "PLATFORM_METADATA",
    "SCHEMA_ENCODING",
    "ExtraType",
    "RecordingWriter",
    "package_versions",
]

MESSAGE_ENCODING = "json"
SCHEMA_ENCODING = "jsonschema"
METADATA_NAME = "aca"
ATTACHMENT_MEDIA_TYPE = "application/toml"
CHUNK_SIZE = 1024 * 1024
"""Chunk size in bytes before compression; the shell also closes a chunk every second."""

PLATFORM_METADATA = "platform"
"""The metadata record of the platform that made a recording (:func:`services.provenance.platform_facts`)."""


class ExtraType(NamedTuple):
    """A schema for keys outside the topic registry.

    ``pattern`` is a key expression relative to the namespace (``*`` one
    chunk, ``**`` any number), e.g. ``"*/viz/scene"`` for
    ``<ns>/<vehicle>/viz/scene``; ``type`` is the msgspec type of its
    messages (its schema is :func:`schemas.foxglove_schema` of it) and
    ``schema_name`` the MCAP schema name (``"foxglove.SceneUpdate"``).
    """

    pattern: str
    type: Any
    schema_name: str


class RecordingWriter:
    """Write samples of ``namespace`` to ``output`` (a binary stream) as MCAP.

    Not thread-safe: the shell calls every method under one lock. Call
    :meth:`start` once, then :meth:`write` per sample, :meth:`flush` at
    least once a second, and :meth:`finish` at the end (the stream is left
    open for the caller).
    """

    def __init__(self, output: IO[bytes], namespace: str = DEFAULT_NAMESPACE, *,
                 extra_types: Iterable[ExtraType] = (), chunk_size: int = CHUNK_SIZE,
                 compression: str = "zstd"):
        all_keys(namespace)  # validates the namespace
        compressions = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
        if compression not in compressions:
            raise ValueError(f"compression must be one of {', '.join(compressions)}, got {compression!r}")
        self.namespace = namespace
        self.extra_types = tuple(ExtraType(*e) for e in extra_types)
        self.chunk_size = chunk_size
        self.compression = compression
        self._prefix_len = len(namespace) + 1
        self._mcap = Writer(output, chunk_size=chunk_size, compression=compressions[compression])
        self._channels: dict[str, int] = {}
        self._schemas: dict[tuple[Any, str], int] = {}
        self.counts: dict[str, int] = {}
        self.messages = 0
        self.last_receipt_ns = 0
        self.chunks_forced = 0
        self._started = False
        self._finished = False

    # -- file-level records ------------------------------------------------------
    def start(self) -> None:
        """Write the MCAP header (profile none, library uav-aca)."""
        if self._started:
            raise RuntimeError("RecordingWriter.start called twice")
        self._started = True
        self._mcap.start(profile="", library=f"uav-aca recorder {package_versions()['uav-aca']}")

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """A metadata record (string keys and values)."""
        self._mcap.add_metadata(name, {str(k): str(v) for k, v in data.items()})

    def add_attachment(self, name: str, media_type: str, data: bytes, *, log_time: int,
                       create_time: int = 0) -> None:
        self._mcap.add_attachment(create_time=create_time, log_time=log_time, name=name,
                                  media_type=media_type, data=bytes(data))

    # -- messages ------------------------------------------------------------------
    def write(self, key: str, payload: bytes, receipt_ns: int, log_time_ns: int | None = None) -> None:
        """Record one sample: ``payload`` exactly as received on ``key`` at ``receipt_ns``, logged at its stamp
        (or at ``log_time_ns``, for a payload that carries none)."""
        channel = self._channels.get(key)
        if channel is None:
            channel = self._register(key)
        log_time, sequence = (log_time_ns, 0) if log_time_ns is not None else stamp_of(payload) or (receipt_ns, 0)
        self._mcap.add_message(channel, log_time, payload, receipt_ns, sequence)
        self.counts[key] += 1
        self.messages += 1
        self.last_receipt_ns = receipt_ns

    def flush(self) -> None:
        """Close the chunk in progress (if it holds messages) and flush the stream."""
        self._mcap.flush()
        self.chunks_forced += 1

    def finish(self) -> None:
        """Last chunk, summary and footer. Idempotent."""
        if self._finished:
            return
        self._finished = True
        self._mcap.finish()

    @property
    def finished(self) -> bool:
        return self._finished

    # -- schemas and channels -----------------------------------------------------
    def declare(self, topic: str, schema_name: str, schema: Mapping[str, Any]) -> None:
        """A channel outside the namespace with a JSON schema of its own (the MAVLink link's); once per topic."""
        if topic in self._channels:
            return
        found = (schema_name, json.dumps(schema, separators=(",", ":"), sort_keys=True))
        schema_id = self._schemas.get(found, 0)
        if not schema_id:
            schema_id = self._schemas[found] = self._mcap.register_schema(schema_name, SCHEMA_ENCODING,
                                                                          found[1].encode())
        self._channels[topic] = self._mcap.register_channel(topic, MESSAGE_ENCODING, schema_id)
        self.counts[topic] = 0

    def schema_for(self, key: str) -> tuple[Any, str] | None:
        """``(type, schema name)`` of ``key``, or None for a schemaless channel."""
        try:
            tp = split_key(key, self.namespace).topic.type
            return tp, tp.__name__
        except ValueError:
            pass
        if key.startswith(self.namespace + "/"):
            rest = key[self._prefix_len:]
            for extra in self.extra_types:
                if key_matches(extra.pattern, rest):
                    return extra.type, extra.schema_name
        return None

    def _register(self, key: str) -> int:
        found = self.schema_for(key)
        schema_id = 0
        if found is not None:
            schema_id = self._schemas.get(found, 0)
            if not schema_id:
                tp, name = found
                data = json.dumps(foxglove_schema(tp), separators=(",", ":")).encode()
                schema_id = self._schemas[found] = self._mcap.register_schema(name, SCHEMA_ENCODING, data)
        channel = self._channels[key] = self._mcap.register_channel(key, MESSAGE_ENCODING, schema_id)
        self.counts[key] = 0
        return channel
