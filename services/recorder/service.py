"""The recorder's Zenoh shell: everything on ``<ns>/**`` into one MCAP file.

It subscribes to the whole namespace, so it records whatever runs there,
services started by hand included, and writes each sample's exact bytes
with :class:`RecordingWriter` from the Zenoh callback, under the bus lock
(:class:`ZenohBus` runs callbacks one at a time under ``bus.lock``; the
writer is never touched without it). A timer on the calling thread closes
the chunk in progress and flushes the file every :data:`FLUSH_PERIOD_S`
(then fsyncs, outside the lock), so a SIGKILL loses at most that much;
:func:`services.inspect.recover` rebuilds such a file. On stop (SIGINT/
SIGTERM in the CLI) the session is closed first, then the file finished
(last chunk, summary, footer).

The file starts with a metadata record ``aca`` (scenario name, namespace,
package versions, recorder config) and, with ``scenario_path``, the
scenario file as an attachment (media type ``application/toml``).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

import msgspec

from uav_aca.schemas import (
    Assessment,
    ConflictAssessment,
    Header,
    Health,
    Track,
    Tracks,
    VehicleState,
    all_keys,
    key,
    load_scenario,
)
from uav_aca.services.graph import WORLD
from uav_aca.services.provenance import platform_facts
from uav_aca.services.recorder.writer import (
    ATTACHMENT_MEDIA_TYPE,
    CHUNK_SIZE,
    METADATA_NAME,
    PLATFORM_METADATA,
    ExtraType,
    RecordingWriter,
    package_versions,
)

__all__ = ["FLUSH_PERIOD_S", "Recorder", "bench_recorder", "record"]

FLUSH_PERIOD_S = 0.5
"""Chunk boundary + file flush period. Half a second, so that with timer
jitter no more than one second of data is ever lost to a SIGKILL."""


class Recorder:
    """Record ``namespace`` from ``bus`` to ``out_path`` (created, parent directories too).

    ``config`` (string values, e.g. the Zenoh endpoints) goes into the
    ``aca`` metadata record next to the recorder's own settings. Call
    :meth:`tick` at least every :data:`FLUSH_PERIOD_S` and :meth:`close`
    at the end; :func:`record` does both.
    """

    def __init__(self, bus, namespace: str, out_path: str | os.PathLike, *,
                 scenario_path: str | os.PathLike | None = None, extra_types: Iterable[ExtraType] = (),
                 config: Mapping[str, Any] | None = None, chunk_size: int = CHUNK_SIZE,
                 flush_period_s: float = FLUSH_PERIOD_S, fsync: bool = True):
        pattern = all_keys(namespace)
        scenario_name, scenario_bytes = "", None
        if scenario_path is not None:
            scenario_bytes = Path(scenario_path).read_bytes()
            scenario_name = load_scenario(Path(scenario_path)).name
        self.bus = bus
        self.lock = getattr(bus, "lock", None) or threading.RLock()
        self.out_path = Path(out_path)
        self.fsync = fsync
        self.flush_period_s = flush_period_s
        self.out_path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.out_path, "wb")
        self.writer = RecordingWriter(self._file, namespace, extra_types=extra_types, chunk_size=chunk_size)
        self._open = True
        now = time.time_ns()
        settings = {
            "out": str(self.out_path),
            "key_expression": pattern,
            "chunk_size": chunk_size,
            "compression": self.writer.compression,
            "flush_period_s": flush_period_s,
            "extra_types": {e.pattern: e.schema_name for e in self.writer.extra_types},
            **{k: v for k, v in (config or {}).items()},
        }
        meta = {
            "scenario": scenario_name,
            "scenario_file": Path(scenario_path).name if scenario_path is not None else "",
            "namespace": namespace,
            "started_wall_ns": str(now),
            "recorder_config": json.dumps(settings, sort_keys=True, default=str),
            **{f"version.{name}": v for name, v in package_versions().items()},
        }
        with self.lock:
            self.writer.start()
            self.writer.add_metadata(METADATA_NAME, meta)
            self.writer.add_metadata(PLATFORM_METADATA, platform_facts())
            if scenario_bytes is not None:
                mtime = os.stat(scenario_path).st_mtime_ns
                self.writer.add_attachment(Path(scenario_path).name, ATTACHMENT_MEDIA_TYPE, scenario_bytes,
                                           log_time=now, create_time=mtime)
            self.writer.flush()
        self._sync()
        write, lock = self.writer.write, self.lock
        clock = time.time_ns

        def on_message(key: str, payload: bytes) -> None:
            with lock:  # already held on a ZenohBus thread (re-entrant); a no-op cost
                if self._open:
                    write(key, payload, clock())

        bus.subscribe(pattern, on_message)

    def _sync(self) -> None:
        if self.fsync:
            os.fsync(self._file.fileno())

    @property
    def messages(self) -> int:
        with self.lock:
            return self.writer.messages

    def tick(self) -> None:
        """Close the chunk in progress and flush the file (fsync outside the lock)."""
        with self.lock:
            if not self._open:
                return
            self.writer.flush()
        self._sync()

    def close(self) -> dict[str, Any]:
        """Close the bus session, then finish and close the file; the per-key message counts."""
        try:
            self.bus.close()
        finally:
            with self.lock:
                self._open = False
                self.writer.finish()
                self._file.flush()
                self._sync()
                self._file.close()
        return {"messages": self.writer.messages, "channels": dict(self.writer.counts),
                "out": str(self.out_path)}


def record(bus_factory: Callable[[], Any], namespace: str, out_path: str | os.PathLike, *,
           scenario_path: str | os.PathLike | None = None, stop: threading.Event,
           extra_types: Iterable[ExtraType] = (), config: Mapping[str, Any] | None = None,
           chunk_size: int = CHUNK_SIZE, flush_period_s: float = FLUSH_PERIOD_S, log=sys.stderr) -> int:
    """Record every key of ``namespace`` to ``out_path`` until ``stop`` is set; the exit status (0).

    ``bus_factory()`` opens the bus (a :class:`ZenohBus`), after the
    scenario has been read (a bad scenario raises
    :class:`schemas.ScenarioError` before any session is opened). The
    session is always closed and the file always finished on the way out.
    """
    if scenario_path is not None:
        load_scenario(Path(scenario_path))
    all_keys(namespace)
    bus = bus_factory()
    try:
        rec = Recorder(bus, namespace, out_path, scenario_path=scenario_path, extra_types=extra_types,
                       config=config, chunk_size=chunk_size, flush_period_s=flush_period_s)
    except BaseException:
        bus.close()
        raise
    print(f"aca recorder: recording {all_keys(namespace)} to {rec.out_path}", file=log, flush=True)
    health_key = key("health", WORLD, namespace, service="recorder")
    encode = msgspec.json.Encoder().encode
    beats = 0

    def beat() -> None:
        """Health once a second: the launcher starts the sim only once the recorder listens."""
        nonlocal beats
        beats += 1
        with rec.lock:
            health = Health(header=Header(stamp_ns=0, seq=beats, source="recorder"), service="recorder",
                            vehicle=WORLD, inputs=rec.writer.messages, outputs=rec.writer.messages, rejects=0,
                            wall_ns=time.time_ns())
        bus.publish(health_key, encode(health))  # outside the lock: see Node.health_sample

    try:
        beat()
        next_flush = time.monotonic() + flush_period_s
        next_beat = time.monotonic() + 1.0
        while not stop.wait(max(0.0, next_flush - time.monotonic())):
            rec.tick()
            if time.monotonic() >= next_beat:
                beat()
                next_beat += 1.0
            next_flush += flush_period_s
            now = time.monotonic()
            if next_flush <= now:  # fell behind (a long fsync): keep the period from now
                next_flush = now + flush_period_s
    finally:
        result = rec.close()
        print(f"aca recorder: {result['messages']} messages on {len(result['channels'])} channels "
              f"in {rec.out_path}", file=log, flush=True)
    return 0


# -- benchmark -------------------------------------------------------------------
def _typical_messages(namespace: str, i: int):
    """The i-th message of a typical mix (300-600 bytes encoded): (key, Struct)."""
    h = Header(stamp_ns=1_000_000_000 + 50_000_000 * i, seq=i, source="bench")
    kind = i % 4
    f = i * 1e-3
    if kind < 2:
        v = f"uav{kind + 1}"
        return key("truth", v, namespace), VehicleState(
            header=h, vehicle=v, position=[1234.567891 + f, -2345.678912, 1000.123456],
            velocity=[39.87654321, -3.49664878, 0.12345678], speed_mps=40.0316489, heading_rad=1.65808931,
            flight_path_rad=0.00308394, roll_rad=-0.23456789, equipped=kind == 0)
    if kind == 2:
        return key("assessment", "uav1", namespace), ConflictAssessment(
            header=h, vehicle="uav1", assessments=[Assessment(
                track_id="t7", conflict=True, t_cpa_s=48.125 - f, d_cpa_m=31.622776601683793, t_in_s=45.4321,
                t_out_s=50.8765, threat_level=2, reserve_m=175.0)] * 2)
    return key("tracks", "uav1", namespace), Tracks(header=h, vehicle="uav1", tracks=[Track(
        track_id="t7", status="confirmed", position=[4000.12345 - f, 30.5432, 1010.9876],
        velocity=[-40.0123, 0.0456, 0.0012], covariance=[0.0] * 36, hits=42, misses=1)])


_PUBLISHER = r"""
import sys, time, msgspec, zenoh
from uav_aca.services.recorder.service import _typical_messages
from uav_aca.services.runtime.zenoh_bus import zenoh_config
router, ns, n = sys.argv[1], sys.argv[2], int(sys.argv[3])
session = zenoh.open(zenoh_config(mode="client", connect=[router]))
enc = msgspec.json.Encoder()
pubs = {}
try:
    for i in range(8):
        k, _ = _typical_messages(ns, i)
        if k not in pubs:
            pubs[k] = session.declare_publisher(k, congestion_control=zenoh.CongestionControl.BLOCK, express=False)
    deadline = time.monotonic() + 20
    while not all(p.matching_status.matching for p in pubs.values()):
        if time.monotonic() > deadline:
            sys.exit("publisher: no subscriber matched")
        time.sleep(0.01)
    samples = []
    for i in range(n):
        k, msg = _typical_messages(ns, i)
        samples.append((pubs[k].put, enc.encode(msg)))
    print("start", time.time_ns(), flush=True)
    for put, payload in samples:
        put(payload)
    print("end", time.time_ns(), flush=True)
finally:
    for p in pubs.values():
        p.undeclare()
    session.close()
"""


def _bench_in_process(n: int, namespace: str, directory: Path) -> dict[str, float]:
    import msgspec

    enc = msgspec.json.Encoder()
    samples = [(k, enc.encode(m)) for k, m in (_typical_messages(namespace, i) for i in range(n))]
    size = sum(len(p) for _, p in samples) / n
    path = directory / "in_process.mcap"
    with open(path, "wb") as f:
        w = RecordingWriter(f, namespace)
        w.start()
        t0 = time.perf_counter()
        next_flush = t0 + FLUSH_PERIOD_S
        clock = time.time_ns
        for k, p in samples:
            w.write(k, p, clock())
            if time.perf_counter() >= next_flush:  # the shell's timer, inline
                w.flush()
                next_flush += FLUSH_PERIOD_S
        w.finish()
        dt = time.perf_counter() - t0
    from uav_aca.services.inspect import inspect

    recorded = inspect(path)["messages"]
    return {"messages_per_s": n / dt, "lost": n - recorded, "mean_message_bytes": size,
            "file_bytes": path.stat().st_size}


def _bench_zenoh(n: int, namespace: str, directory: Path, timeout_s: float) -> dict[str, float]:
    import zenoh

    from uav_aca.services.inspect import inspect
    from uav_aca.services.launch import free_port
    from uav_aca.services.runtime.zenoh_bus import ZenohBus, zenoh_config

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = zenoh.open(zenoh_config(mode="router", listen=[endpoint]))
    path = directory / "zenoh.mcap"
    rec = pub = None
    try:
        rec = Recorder(ZenohBus(zenoh_config(mode="client", connect=[endpoint])), namespace, path,
                       config={"connect": endpoint})
        pub = subprocess.Popen([sys.executable, "-c", _PUBLISHER, endpoint, namespace, str(n)],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + timeout_s
        next_flush = time.monotonic() + FLUSH_PERIOD_S
        last_count, last_progress = -1, time.monotonic()
        while time.monotonic() < deadline:
            time.sleep(0.01)
            if time.monotonic() >= next_flush:
                rec.tick()
                next_flush += FLUSH_PERIOD_S
            count = rec.messages
            if count >= n:
                break
            if count != last_count:
                last_count, last_progress = count, time.monotonic()
            elif pub.poll() is not None and time.monotonic() - last_progress > 3.0:
                break  # the publisher is done and nothing more arrives: the rest is lost
        out, err = pub.communicate(timeout=timeout_s)
        if pub.returncode != 0:
            raise RuntimeError(f"bench publisher failed ({pub.returncode}): {err.strip()[-500:]}")
        times = dict(line.split() for line in out.splitlines() if line.startswith(("start", "end")))
        t_start = int(times["start"])
        with rec.lock:
            last_receipt = max(rec.writer.last_receipt_ns, t_start + 1)
    finally:
        if pub is not None and pub.poll() is None:
            pub.kill()
            pub.wait()
        if rec is not None:
            rec.close()
        router.close()
    recorded = inspect(path)["messages"]
    result = {"messages_per_s": recorded / ((last_receipt - t_start) * 1e-9), "lost": n - recorded,
              "publisher_messages_per_s": n / ((int(times["end"]) - t_start) * 1e-9),
              "file_bytes": path.stat().st_size}
    if recorded != n:
        result["missing"] = _missing_ranges(path, n)
    return result


def _missing_ranges(path: Path, n: int, limit: int = 10) -> list[list[int]]:
    """The first ``limit`` ranges ``[first, last]`` of bench sequence numbers absent from ``path``."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        seen = sorted({m.sequence for _, _, m in make_reader(f).iter_messages()})
    ranges, expect = [], 0
    for s in seen + [n]:
        if s > expect:
            ranges.append([expect, s - 1])
        expect = s + 1
    return ranges[:limit]


def bench_recorder(n: int = 200_000, *, timeout_s: float = 120.0) -> dict[str, Any]:
    """Recorder throughput, in one run: the in-process write path and Zenoh end to end.

    (a) ``in_process``: ``n`` typical messages (~300-600 bytes) through
    :class:`RecordingWriter` into a file, with the flush timer. (b)
    ``zenoh``: a publisher process publishes ``n`` messages as fast as it
    can (blocking congestion control) through a loopback router of its own
    (free port, multicast off) to a :class:`Recorder` in this process; the
    finished file is counted (``lost`` = n - recorded) and the rate is
    recorded messages over the time from the first publication to the last
    receipt. The headline ``messages_per_s`` and ``lost`` are the Zenoh
    figures.
    """
    import uuid

    namespace = f"bench/{uuid.uuid4().hex[:8]}"
    with tempfile.TemporaryDirectory(prefix="aca-bench-recorder-") as tmp:
        directory = Path(tmp)
        local = _bench_in_process(n, namespace, directory)
        remote = _bench_zenoh(n, namespace, directory, timeout_s)
    return {"n": n, "messages_per_s": remote["messages_per_s"], "lost": remote["lost"],
            "in_process": local, "zenoh": remote}
