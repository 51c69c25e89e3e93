"""`aca view`: a live namespace reaches a Foxglove WebSocket client, schemas and messages."""

import base64
import json
import os
import socket
import struct
import threading
import time
import uuid

import msgspec
import pytest

from uav_aca.schemas import Header, VehicleState, key
from uav_aca.services.launch import free_port
from uav_aca.services.runtime.zenoh_bus import ZenohBus, zenoh_config
from uav_aca.services.view import view


def ws_connect(port: int) -> tuple[socket.socket, bytes]:
    """A bare WebSocket client handshake speaking the Foxglove subprotocol."""
    sock = socket.create_connection(("127.0.0.1", port), timeout=10)
    nonce = base64.b64encode(os.urandom(16)).decode()
    sock.sendall((f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                  f"Sec-WebSocket-Key: {nonce}\r\nSec-WebSocket-Version: 13\r\n"
                  "Sec-WebSocket-Protocol: foxglove.sdk.v1, foxglove.websocket.v1\r\n\r\n").encode())
    response = b""
    while b"\r\n\r\n" not in response:
        response += sock.recv(4096)
    assert b" 101 " in response.split(b"\r\n")[0], response
    return sock, response.split(b"\r\n\r\n", 1)[1]


def ws_frames(sock: socket.socket, buf: bytes, deadline: float):
    """Yield (opcode, payload) of the server's (unmasked) frames until the deadline."""

    def need(n):
        nonlocal buf
        while len(buf) < n:
            if time.monotonic() > deadline:
                raise TimeoutError
            buf += sock.recv(65536)

    while True:
        need(2)
        opcode, length = buf[0] & 0x0F, buf[1] & 0x7F
        offset = 2
        if length == 126:
            need(4)
            length, offset = struct.unpack(">H", buf[2:4])[0], 4
        elif length == 127:
            need(10)
            length, offset = struct.unpack(">Q", buf[2:10])[0], 10
        need(offset + length)
        yield opcode, buf[offset:offset + length]
        buf = buf[offset + length:]


@pytest.mark.timeout(60)
def test_view_advertises_every_key_with_its_schema():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    ns = f"test/{uuid.uuid4().hex[:8]}"
    router = ZenohBus(zenoh_config(mode="router", listen=[endpoint]))
    publisher = ZenohBus(zenoh_config(mode="client", connect=[endpoint]))
    stop, ready = threading.Event(), threading.Event()
    port = free_port()
    thread = threading.Thread(target=view, args=(ZenohBus(zenoh_config(mode="client", connect=[endpoint])), ns),
                              kwargs=dict(port=port, stop=stop, ready=ready, log=open(os.devnull, "w")))
    thread.start()
    try:
        assert ready.wait(20)
        time.sleep(0.3)
        state = VehicleState(header=Header(stamp_ns=5_000_000_000, seq=1, source="sim"), vehicle="uav1",
                             position=[1.0, 2.0, 3.0], velocity=[40.0, 0.0, 0.0], speed_mps=40.0, heading_rad=1.5,
                             flight_path_rad=0.0, roll_rad=0.0)
        deadline = time.monotonic() + 20
        advertised = None
        while advertised is None and time.monotonic() < deadline:
            publisher.publish(key("truth", "uav1", ns), msgspec.json.encode(state))
            sock, buf = ws_connect(port)
            try:
                for opcode, payload in ws_frames(sock, buf, time.monotonic() + 2):
                    if opcode == 1:
                        msg = json.loads(payload)
                        if msg.get("op") == "advertise" and msg["channels"]:
                            advertised = msg["channels"]
                            break
            except TimeoutError:
                pass
            finally:
                sock.close()
        assert advertised, "no channel advertised"
        (ch,) = [c for c in advertised if c["topic"] == f"{ns}/uav1/truth/state"]
        assert ch["encoding"] == "json" and ch["schemaName"] == "VehicleState"
        assert ch["schemaEncoding"] == "jsonschema" and json.loads(ch["schema"])["type"] == "object"
    finally:
        stop.set()
        thread.join(20)
        publisher.close()
        router.close()
