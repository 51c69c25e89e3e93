"""The Zenoh transport of the bus protocol.

Publishers are declared once per key, with blocking congestion control:
lockstep must never lose a message. Each keeps its last sample in a cache
(Zenoh's advanced publisher), and every subscription starts with the cached
sample of each publisher on its key (an advanced subscriber's history),
asked again of each publisher it learns of later (a new session may hear of
its peers only after it has subscribed). A service restarted mid-run thus
gets the inputs of the tick the sim is waiting on instead of waiting for a
tick that never comes, and a late viewer sees the latest state at once.
Per-publisher sequence numbers drop a sample heard both live and from a
cache. At the first start nothing has been published yet, so a normal run
sees exactly the same messages.
"""

from __future__ import annotations

import json
import threading
from pathlib import Path

import zenoh
import zenoh.ext

from uav_aca.services.runtime.bus import Callback

DEFAULT_ROUTER = "tcp/127.0.0.1:7447"
RECONNECT = {"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2}
"""Retry of the connect endpoints after a link is lost (a router restart): 0.1 s, doubling to 1 s.
Zenoh's default (1 s up to 4 s) leaves a restarted router unused for seconds."""


def zenoh_config(*, mode: str | None = "client", connect: list[str] | None = None,
                 listen: list[str] | None = None, file: str | Path | None = None) -> zenoh.Config:
    """A Zenoh config: ``file`` as written, or ``mode`` with multicast scouting off.

    Multicast scouting is off unless a config file turns it on: two runs on
    one machine must never discover each other by accident. ``connect`` and
    ``listen`` endpoints, when given, override the file's. Connect endpoints
    are retried as :data:`RECONNECT` says unless the file sets its own
    ``connect/retry``.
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
    if config.get_json("connect/retry") == "null":
        config.insert_json5("connect/retry", json.dumps(RECONNECT))
    return config


class ZenohBus:
    """A Zenoh session behind the bus protocol.

    Callbacks run on Zenoh's receive threads, one at a time under
    :attr:`lock`, so a node's state is never touched by two threads at once
    and a message is handled with no hand-off to another thread. Code on
    other threads that touches the same state (health, a launcher checking
    progress) takes :attr:`lock` too, and polls rather than waits to be
    woken: a wake-up per message would cost every hop a context switch.
    """

    def __init__(self, config: zenoh.Config):
        self.session = zenoh.open(config)
        self.lock = threading.RLock()
        self._publishers: dict[str, zenoh.ext.AdvancedPublisher] = {}
        self._subscribers = []

    def publish(self, key: str, payload: bytes) -> None:
        pub = self._publishers.get(key)
        if pub is None:
            # Sequence numbers order the cache for the history (no session timestamps needed);
            # detection lets a subscriber query this cache whenever it learns of the publisher.
            pub = zenoh.ext.declare_advanced_publisher(
                self.session, key, congestion_control=zenoh.CongestionControl.BLOCK, express=True,
                cache=zenoh.ext.CacheConfig(1), sample_miss_detection=zenoh.ext.MissDetectionConfig(),
                publisher_detection=True)
            self._publishers[key] = pub
        pub.put(payload)

    def subscribe(self, pattern: str, callback: Callback) -> None:
        lock = self.lock

        def on_sample(sample: zenoh.Sample) -> None:
            k, payload = str(sample.key_expr), sample.payload.to_bytes()
            with lock:
                callback(k, payload)

        history = zenoh.ext.HistoryConfig(detect_late_publishers=True, max_samples=1)
        self._subscribers.append(
            zenoh.ext.declare_advanced_subscriber(self.session, pattern, on_sample, history=history))

    def close(self) -> None:
        """Undeclare everything, then close the session.

        Outside :attr:`lock`, so that Zenoh's teardown never waits behind a
        callback that is itself waiting for the lock.
        """
        with self.lock:
            subscribers, self._subscribers = self._subscribers, []
            publishers, self._publishers = self._publishers, {}
        for sub in subscribers:
            sub.undeclare()
        for pub in publishers.values():
            pub.undeclare()
        self.session.close()
