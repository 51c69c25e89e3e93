"""Health of a running service, published once a second (and at start-up).

A shell-level message: its counters come from the node wrapper, not from the
pure step, so it is excluded from determinism comparisons. The launcher
waits for every service's first health message before the sim starts.
"""

from typing import Annotated

from msgspec import Meta, Struct

from schemas.messages import Header

__all__ = ["Health", "RejectCount"]


class RejectCount(Struct, frozen=True, kw_only=True):
    """How many inputs were rejected for one reason (the reason names the field)."""

    reason: str
    count: int


class Health(Struct, frozen=True, kw_only=True):
    """Counters and step timing of one service of one vehicle.

    ``header.stamp_ns`` is the last input stamp the service processed
    (scenario clock; 0 before the first); ``wall_ns`` the wall-clock time of
    publication, for latency and liveness only.
    """

    header: Header
    service: str
    vehicle: str
    inputs: int
    outputs: int
    rejects: int
    rejects_by_reason: list[RejectCount] = []
    step_p50_us: float = 0.0
    step_p99_us: float = 0.0
    wall_ns: Annotated[int, Meta(description="Wall-clock time of publication, ns since the epoch.")] = 0
    latency_p50_us: Annotated[
        float, Meta(description="Sim only: truth publication to command receipt, median, us.")
    ] = 0.0
    latency_p99_us: Annotated[float, Meta(description="Sim only: the same, 99th percentile, us.")] = 0.0
