"""The bus protocol the service nodes speak, and its in-memory implementation.

A bus moves ``(key, payload bytes)`` from publishers to every subscriber
whose key expression matches. The Zenoh implementation is in
:mod:`services.runtime.zenoh_bus`; :class:`MemoryBus` runs the same nodes in
one process, delivering in publication order (a FIFO drained to the end), so
an in-process run is deterministic and gives the same bytes as a lockstep
distributed one.
"""

from __future__ import annotations

from collections import deque
from typing import Callable, Protocol

Callback = Callable[[str, bytes], None]


def key_matches(pattern: str, key: str) -> bool:
    """Zenoh key-expression matching for concrete ``key``: ``*`` is one chunk, ``**`` any number."""
    return _match(pattern.split("/"), key.split("/"))


def _match(pat: list[str], chunks: list[str]) -> bool:
    if not pat:
        return not chunks
    head = pat[0]
    if head == "**":
        return any(_match(pat[1:], chunks[i:]) for i in range(len(chunks) + 1))
    if not chunks:
        return False
    return (head == "*" or head == chunks[0]) and _match(pat[1:], chunks[1:])


class Bus(Protocol):
    """What a node needs from a transport."""

    def publish(self, key: str, payload: bytes) -> None: ...

    def subscribe(self, pattern: str, callback: Callback) -> None: ...

    def close(self) -> None: ...


class MemoryBus:
    """Synchronous, ordered, in-process bus.

    ``publish`` enqueues; the outermost publish drains the queue, calling
    subscribers in subscription order for each message in publication order.
    A subscriber that publishes from its callback only enqueues, so delivery
    never recurses and the order is a pure function of the program.
    """

    def __init__(self) -> None:
        self._subs: list[tuple[str, Callback]] = []
        self._routes: dict[str, tuple[Callback, ...]] = {}
        self._queue: deque[tuple[str, bytes]] = deque()
        self._draining = False

    def subscribe(self, pattern: str, callback: Callback) -> None:
        self._subs.append((pattern, callback))
        self._routes.clear()

    def _route(self, key: str) -> tuple[Callback, ...]:
        """The callbacks of ``key``, in subscription order (matched once per key)."""
        route = self._routes.get(key)
        if route is None:
            route = self._routes[key] = tuple(cb for pattern, cb in self._subs if key_matches(pattern, key))
        return route

    def publish(self, key: str, payload: bytes) -> None:
        self._queue.append((key, payload))
        if self._draining:
            return
        self._draining = True
        try:
            while self._queue:
                k, p = self._queue.popleft()
                for callback in self._route(k):
                    callback(k, p)
        finally:
            self._draining = False

    def close(self) -> None:
        self._subs.clear()
        self._routes.clear()
        self._queue.clear()
