"""`aca view`: a running namespace, live in the Foxglove app, over the Foxglove WebSocket protocol.

Every key of the namespace becomes a Foxglove channel (topic = key) with the
same JSON Schema the recorder writes, and every message is forwarded as the
exact bytes that crossed Zenoh, logged at its scenario-clock stamp. Open
Foxglove → "Open connection" → Foxglove WebSocket → the printed URL, and
import ``deploy/foxglove/layout.json``. Needs the ``view`` extra
(``pip install -e '.[view]'``: the foxglove-sdk package).
"""

from __future__ import annotations

import json
import sys
import threading
import time

from uav_aca.schemas import all_keys, foxglove_schema, split_key, stamp_of


def view(bus, namespace: str, *, host: str = "127.0.0.1", port: int = 8765, stop: threading.Event,
         ready: threading.Event | None = None, log=sys.stderr) -> int:
    """Bridge ``namespace`` on ``bus`` to a Foxglove WebSocket server until ``stop``; the exit status."""
    try:
        import foxglove
    except ImportError:
        print("aca view: needs the foxglove-sdk package: pip install -e '.[view]'", file=log)
        bus.close()
        return 2
    server = foxglove.start_server(name=f"uav-aca {namespace}", host=host, port=port)
    channels: dict[str, foxglove.Channel] = {}

    def channel(k: str) -> foxglove.Channel:
        try:
            tp = split_key(k, namespace).topic.type
            schema = foxglove.Schema(name=tp.__name__, encoding="jsonschema",
                                     data=json.dumps(foxglove_schema(tp)).encode())
        except ValueError:  # not a registry key: schemaless JSON
            schema = None
        channels[k] = foxglove.Channel(k, message_encoding="json", schema=schema)
        return channels[k]

    def forward(k: str, payload: bytes) -> None:
        stamp = stamp_of(payload)
        (channels.get(k) or channel(k)).log(payload, log_time=stamp[0] if stamp else time.time_ns())

    try:
        bus.subscribe(all_keys(namespace), forward)
        print(f"aca view: {all_keys(namespace)} on ws://{host}:{server.port} (Foxglove → Open connection)",
              file=log, flush=True)
        if ready is not None:
            ready.set()
        while not stop.wait(0.5):
            pass
    finally:
        bus.close()
        server.stop()
    return 0
