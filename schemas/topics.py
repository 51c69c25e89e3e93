"""Key-expression registry: the ONE place a Zenoh key expression is spelled.

Every key is ``<namespace>/<vehicle>/<suffix>[/<part>...]``:

* ``namespace`` defaults to ``"aca"`` and may span several chunks
  (``"aca/run7"``) so that concurrent runs do not hear each other;
* ``vehicle`` is the vehicle id, exactly one chunk;
* ``suffix`` is fixed per topic (``"truth/state"``);
* trailing ``parts`` are named variable chunks a topic may declare: the
  health topic ``health/<service>`` declares ``parts=("service",)``.

Services never format keys themselves: they call :func:`key`,
:func:`wildcard` or :func:`all_keys` and decode with :attr:`Topic.type`.
"""

from dataclasses import dataclass
from types import MappingProxyType
from typing import Mapping, NamedTuple

from msgspec import Struct

from uav_aca.schemas.foxglove import FrameTransform, GeoJSON, LocationFix, Log, SceneUpdate
from uav_aca.schemas.health import Health, SupervisorEvent
from uav_aca.schemas.messages import (
    AvoidanceCommand,
    ConflictAssessment,
    Coordination,
    Detections,
    Tracks,
    VehicleState,
)

__all__ = [
    "DEFAULT_NAMESPACE",
    "RECORDED_TYPES",
    "TOPICS",
    "KeyParts",
    "Topic",
    "all_keys",
    "get_topic",
    "key",
    "parse_key",
    "pattern",
    "split_key",
    "validate_chunk",
    "wildcard",
]

DEFAULT_NAMESPACE = "aca"

_FORBIDDEN = frozenset("/*$?#")


def validate_chunk(chunk: str, what: str = "vehicle") -> str:
    """Return ``chunk`` if it is a valid literal key-expression chunk.

    A chunk is non-empty, has no ``/``, no Zenoh wildcard/special characters
    (``* $ ? #``) and no whitespace. Raises ``ValueError`` naming ``what``.
    """
    if not isinstance(chunk, str) or not chunk:
        raise ValueError(f"{what} must be a non-empty string, got {chunk!r}")
    bad = sorted({c for c in chunk if c in _FORBIDDEN or c.isspace()})
    if bad:
        raise ValueError(
            f"{what} {chunk!r} is not a valid key-expression chunk "
            f"(contains {''.join(bad)!r})"
        )
    return chunk


def _validate_namespace(namespace: str) -> list[str]:
    if not isinstance(namespace, str) or not namespace:
        raise ValueError(f"namespace must be a non-empty string, got {namespace!r}")
    chunks = namespace.split("/")
    for chunk in chunks:
        validate_chunk(chunk, what=f"namespace {namespace!r} chunk")
    return chunks


@dataclass(frozen=True)
class Topic:
    """One message stream per vehicle: its registry name, key suffix and type.

    ``parts`` names trailing variable chunks after the suffix (empty for all
    current topics). ``producer`` is the one service that publishes the
    topic on the avoidance loop: its messages carry it as ``header.source``,
    and a subscriber refuses any other (:func:`services.runtime.node.screen`).
    """

    name: str
    suffix: str
    type: type[Struct]
    parts: tuple[str, ...] = ()
    producer: str | None = None

    def __post_init__(self) -> None:
        validate_chunk(self.name, what="topic name")
        for chunk in self.suffix.split("/"):
            validate_chunk(chunk, what=f"topic {self.name!r} suffix chunk")
        for part in self.parts:
            validate_chunk(part, what=f"topic {self.name!r} part name")

    def key(self, vehicle: str, namespace: str = DEFAULT_NAMESPACE, **parts: str) -> str:
        """The concrete key of this topic for ``vehicle`` (and ``parts``)."""
        ns = "/".join(_validate_namespace(namespace))
        validate_chunk(vehicle)
        if set(parts) != set(self.parts):
            raise ValueError(
                f"topic {self.name!r} takes parts {list(self.parts)}, "
                f"got {sorted(parts)}"
            )
        tail = [validate_chunk(parts[p], what=p) for p in self.parts]
        return "/".join([ns, vehicle, self.suffix, *tail])

    def pattern(self, vehicle: str, namespace: str = DEFAULT_NAMESPACE) -> str:
        """Every key of this topic for ``vehicle``: its key with ``*`` for each part (the key, without parts)."""
        ns = "/".join(_validate_namespace(namespace))
        return "/".join([ns, validate_chunk(vehicle), self.suffix, *("*" for _ in self.parts)])

    def wildcard(self, namespace: str = DEFAULT_NAMESPACE) -> str:
        """Key expression matching this topic for every vehicle (and part)."""
        ns = "/".join(_validate_namespace(namespace))
        return "/".join([ns, "*", self.suffix, *("*" for _ in self.parts)])

    def match(self, chunks: list[str]) -> dict[str, str] | None:
        """Match ``[<suffix chunks>..., <parts>...]``; the parts, or None."""
        suffix = self.suffix.split("/")
        if len(chunks) != len(suffix) + len(self.parts):
            return None
        if chunks[: len(suffix)] != suffix:
            return None
        values = chunks[len(suffix):]
        if any(not v or any(c in _FORBIDDEN for c in v) for v in values):
            return None
        return dict(zip(self.parts, values))


TOPICS: Mapping[str, Topic] = MappingProxyType(
    {
        t.name: t
        for t in (
            Topic("truth", "truth/state", VehicleState, producer="sim"),
            Topic("detections", "perception/detections", Detections, producer="perception"),
            Topic("tracks", "estimation/tracks", Tracks, producer="estimation"),
            Topic("assessment", "conflict/assessment", ConflictAssessment, producer="conflict"),
            Topic("command", "avoidance/command", AvoidanceCommand, producer="avoidance"),
            Topic("coordination", "avoidance/coordination", Coordination, producer="avoidance"),
            Topic("health", "health", Health, parts=("service",)),
            Topic("supervisor", "supervisor", SupervisorEvent, parts=("service",)),
            Topic("viz_scene", "viz/scene", SceneUpdate),
            Topic("viz_log", "viz/log", Log),
            Topic("viz_tf", "viz/tf", FrameTransform),
            # With a scenario origin only: the Map panel's fixes (source "truth" | "track", id a vehicle or
            # a track) and the route.
            Topic("viz_fix", "viz/fix", LocationFix, parts=("source", "id")),
            Topic("viz_route", "viz/route", GeoJSON),
        )
    }
)
"""Registry name -> :class:`Topic`."""

RECORDED_TYPES: tuple[type[Struct], ...] = tuple(t.type for t in TOPICS.values())
"""Every type that crosses the bus, one per topic: what the recorder writes."""


class KeyParts(NamedTuple):
    """A concrete key split into its topic, vehicle and named trailing parts."""

    topic: Topic
    vehicle: str
    parts: dict[str, str]


def get_topic(topic_name: str) -> Topic:
    """The registered topic ``topic_name``; ``ValueError`` if unknown."""
    try:
        return TOPICS[topic_name]
    except KeyError:
        raise ValueError(
            f"unknown topic {topic_name!r}; known: {', '.join(TOPICS)}"
        ) from None


def key(
    topic_name: str, vehicle: str, namespace: str = DEFAULT_NAMESPACE, **parts: str
) -> str:
    """``<namespace>/<vehicle>/<suffix>`` for the registered ``topic_name``."""
    return get_topic(topic_name).key(vehicle, namespace, **parts)


def pattern(topic_name: str, vehicle: str, namespace: str = DEFAULT_NAMESPACE) -> str:
    """``<namespace>/<vehicle>/<suffix>[/*...]``: every key of ``topic_name`` for ``vehicle``, whatever its parts."""
    return get_topic(topic_name).pattern(vehicle, namespace)


def wildcard(topic_name: str, namespace: str = DEFAULT_NAMESPACE) -> str:
    """``<namespace>/*/<suffix>``: ``topic_name`` for every vehicle."""
    return get_topic(topic_name).wildcard(namespace)


def all_keys(namespace: str = DEFAULT_NAMESPACE) -> str:
    """``<namespace>/**``: every key of a run (recorder, bridge)."""
    return "/".join(_validate_namespace(namespace)) + "/**"


def split_key(key: str, namespace: str = DEFAULT_NAMESPACE) -> KeyParts:
    """Split a concrete key into topic, vehicle and parts.

    Raises ``ValueError`` for a key outside ``namespace`` or matching no
    registered topic.
    """
    prefix = "/".join(_validate_namespace(namespace)) + "/"
    if not isinstance(key, str) or not key.startswith(prefix):
        raise ValueError(f"key {key!r} is not in namespace {namespace!r}")
    chunks = key[len(prefix):].split("/")
    vehicle, rest = chunks[0], chunks[1:]
    if vehicle and not any(c in _FORBIDDEN for c in vehicle):
        for topic in TOPICS.values():
            parts = topic.match(rest)
            if parts is not None:
                return KeyParts(topic, vehicle, parts)
    raise ValueError(f"key {key!r} matches no registered topic")


def parse_key(key: str, namespace: str = DEFAULT_NAMESPACE) -> tuple[Topic, str]:
    """``(topic, vehicle)`` of a concrete key; ``ValueError`` if unknown."""
    parts = split_key(key, namespace)
    return parts.topic, parts.vehicle
