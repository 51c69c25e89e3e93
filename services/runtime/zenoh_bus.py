"""The Zenoh transport of the bus protocol.

Zenoh calls subscriber callbacks on its own threads; :class:`ZenohBus`
queues every sample and :meth:`ZenohBus.pump` hands them to the node's
callbacks on the calling thread, one at a time, so a node's state is only
ever touched by one thread. Publishers are declared once per key, with
blocking congestion control: lockstep must never lose a message.
"""

from __future__ import annotations

import json
import queue
from pathlib import Path

import zenoh

from services.runtime.bus import Callback

DEFAULT_ROUTER = "tcp/127.0.0.1:7447"


def zenoh_config(*, mode: str | None = "client", connect: list[str] | None = None,
                 listen: list[str] | None = None, file: str | Path | None = None) -> zenoh.Config:
    """A Zenoh config: ``file`` as written, or ``mode`` with multicast scouting off.

    Multicast scouting is off unless a config file turns it on: two runs on
    one machine must never discover each other by accident. ``connect`` and
    ``listen`` endpoints, when given, override the file's.
    """
    if file:
        config = zenoh.Config.from_file(str(file))
    else:
        config = zenoh.Config()
        config.insert_json5("scouting/multicast/enabled", "false")
    if mode is not None:
        config.insert_json5("mode", json.dumps(mode))
    if connect is not None:
        config.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if listen is not None:
        config.insert_json5("listen/endpoints", json.dumps(list(listen)))
    return config


class ZenohBus:
    """A Zenoh session behind the bus protocol; callbacks run in :meth:`pump`."""

    def __init__(self, config: zenoh.Config):
        self.session = zenoh.open(config)
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._subscribers = []
        self._queue: queue.SimpleQueue = queue.SimpleQueue()

    def publish(self, key: str, payload: bytes) -> None:
        pub = self._publishers.get(key)
        if pub is None:
            pub = self.session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
            self._publishers[key] = pub
        pub.put(payload)

    def subscribe(self, pattern: str, callback: Callback) -> None:
        q = self._queue

        def on_sample(sample: zenoh.Sample) -> None:
            q.put((callback, str(sample.key_expr), sample.payload.to_bytes()))

        self._subscribers.append(self.session.declare_subscriber(pattern, on_sample))

    def pump(self, timeout: float) -> bool:
        """Deliver the queued samples, waiting up to ``timeout`` s for the first; True if any."""
        try:
            callback, k, payload = self._queue.get(timeout=timeout)
        except queue.Empty:
            return False
        callback(k, payload)
        while True:
            try:
                callback, k, payload = self._queue.get_nowait()
            except queue.Empty:
                return True
            callback(k, payload)

    def close(self) -> None:
        for sub in self._subscribers:
            sub.undeclare()
        for pub in self._publishers.values():
            pub.undeclare()
        self._subscribers.clear()
        self._publishers.clear()
        self.session.close()
