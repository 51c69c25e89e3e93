"""The recorder, `inspect` and `recover`.

In process: every registered type is written with its Foxglove-safe schema
and validates against it, stamps become log times, bytes are untouched.
Across processes (a router on a free loopback port in this process,
multicast off, a unique namespace per test, every session closed): a
recorder killed with SIGKILL loses at most the last second, `recover`
gives the rest back, and damaged files are reported in one line.
"""

from __future__ import annotations

import io
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import jsonschema
import msgspec
import pytest
import zenoh
from mcap.reader import make_reader
from msgspec import Struct

from uav_aca.schemas import (
    TOPICS,
    Assessment,
    AvoidanceCommand,
    Coordination,
    ConflictAssessment,
    Detection,
    Detections,
    Header,
    Health,
    RejectCount,
    SupervisorEvent,
    Track,
    Tracks,
    VehicleState,
    check_foxglove_schema,
    foxglove_schema,
    key,
)
from uav_aca.services.inspect import RecordingError, format_table, inspect, recover
from uav_aca.services.launch import free_port
from uav_aca.services.provenance import numerics
from uav_aca.services.recorder import ExtraType, RecordingWriter, record
from uav_aca.services.recorder.service import FLUSH_PERIOD_S
from uav_aca.services.runtime.bus import MemoryBus
from uav_aca.services.runtime.zenoh_bus import zenoh_config

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "deploy" / "scenarios" / "paper.toml"
ENC = msgspec.json.Encoder()


def namespace() -> str:
    return f"test/{uuid.uuid4().hex[:10]}"


def header(i: int, source: str = "test") -> Header:
    return Header(stamp_ns=5_000_000_000 + 50_000_000 * i, seq=i, source=source)


def sample(topic: str, vehicle: str, i: int):
    """A realistic message of ``topic`` (optional fields both set and unset across i)."""
    h = header(i, topic)
    if topic == "truth":
        return VehicleState(header=h, vehicle=vehicle, position=[1.5 * i, -2.0, 1000.0], velocity=[40.0, 0.5, -0.1],
                            speed_mps=40.0, heading_rad=1.55, flight_path_rad=-0.002, roll_rad=0.1, equipped=i % 2 == 0)
    if topic == "detections":
        dets = [Detection(sensor="radar", range_m=3000.0 - i, azimuth_rad=1.6, elevation_rad=0.01, range_std_m=15.0,
                          angle_std_rad=0.005),
                Detection(sensor="adsb", target_id="uav1", position=[4000.0, 30.0, 1010.0],
                          velocity=[-40.0, 0.0, 0.0], position_std_m=10.0, velocity_std_mps=0.5)]
        return Detections(header=h, vehicle=vehicle, detections=dets[: i % 3],
                          **({"observer_position": [0.0, 0.0, 1000.0], "observer_velocity": [40.0, 0.0, 0.0]}
                             if i % 2 else {}), scan=i % 3 != 0)
    if topic == "tracks":
        return Tracks(header=h, vehicle=vehicle, tracks=[Track(
            track_id=f"t{i}", status="confirmed", position=[4000.0, 30.0, 1010.0], velocity=[-40.0, 0.0, 0.0],
            covariance=[float(j == k) for j in range(6) for k in range(6)], hits=5, misses=i % 2)])
    if topic == "assessment":
        extra = {"t_in_s": 45.0, "t_out_s": 51.0} if i % 2 else {}
        return ConflictAssessment(header=h, vehicle=vehicle, assessments=[Assessment(
            track_id="t1", conflict=bool(i % 2), t_cpa_s=48.1, d_cpa_m=31.6, threat_level=2 if i % 2 else 1,
            reserve_m=175.0, **extra)])
    if topic == "command":
        extra = {"waypoint": [8000.0, 0.0, 1000.0], "threat_track_id": "t1"} if i % 2 else {}
        return AvoidanceCommand(header=h, vehicle=vehicle, mode="avoid" if i % 2 else "nominal",
                                velocity=[39.8, -3.5, 0.0], roll_cmd_rad=0.3, pitch_rate_cmd_radps=0.0,
                                speed_cmd_mps=40.0, deviation_mps=3.5, **extra)
    if topic == "coordination":
        return Coordination(header=h, vehicle=vehicle, with_vehicle="uav9", side=[0.0, -1.0, 0.0],
                            basis=("lead", "announced", "stale")[i % 3])
    if topic == "health":
        return Health(header=h, service="conflict", vehicle=vehicle, inputs=10 * i, outputs=5 * i, rejects=i % 2,
                      rejects_by_reason=[RejectCount(reason="decode truth: bad", count=1)] if i % 2 else [],
                      step_p50_us=12.5, step_p99_us=80.0, wall_ns=1_700_000_000_000_000_000 + i)
    if topic == "supervisor":
        return SupervisorEvent(header=h, service="conflict", vehicle=vehicle, event=("exited", "restarted")[i % 2],
                               exit_status=-9 * (1 - i % 2), restarts=1, backoff_s=0.5 * (1 - i % 2),
                               wall_ns=1_700_000_000_000_000_000 + i)
    if topic in ("viz_scene", "viz_log", "viz_tf", "viz_fix", "viz_route"):  # Foxglove's: their own timestamps
        from uav_aca.schemas import foxglove as fg

        stamp = fg.Timestamp.from_ns(h.stamp_ns)
        if topic == "viz_fix":
            return fg.LocationFix(timestamp=stamp, frame_id=vehicle, latitude=52.46, longitude=5.53 + i * 1e-4,
                                  altitude=1040.0, position_covariance=[float(i)] * 9, position_covariance_type=3,
                                  heading=1.57, velocity=fg.Vector3(x=40.0, y=0.0, z=0.0),
                                  color=fg.Color(r=1.0, g=0.5, b=0.0, a=1.0))
        if topic == "viz_route":
            return fg.GeoJSON(geojson='{"type":"LineString","coordinates":[[5.53,52.46],[5.6,52.46]]}', timestamp=stamp)
        if topic == "viz_tf":
            return fg.FrameTransform(timestamp=stamp, parent_frame_id="enu", child_frame_id=vehicle,
                                     translation=fg.Vector3(x=1.0, y=2.0, z=3.0 + i),
                                     rotation=fg.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0))
        if topic == "viz_log":
            return fg.Log(timestamp=stamp, level=fg.LOG_WARNING, message=f"conflict with t{i}", name="viz",
                          file="", line=0)
        return fg.SceneUpdate(
            deletions=[fg.SceneEntityDeletion(timestamp=stamp, type=fg.DELETE_MATCHING_ID, id="old")],
            entities=[fg.SceneEntity(timestamp=stamp, frame_id="enu", id=vehicle,
                                     lifetime=fg.Duration(sec=0, nsec=0), frame_locked=False,
                                     metadata=[fg.KeyValuePair(key="mode", value="avoid")])])
    raise AssertionError(f"no sample for topic {topic!r}: add one")


def topic_key(topic: str, vehicle: str, ns: str) -> str:
    parts = {p: "conflict" for p in TOPICS[topic].parts}
    return key(topic, vehicle, ns, **parts)


def read_all(path: Path):
    """(schemas, channels, [(channel, message)]) with mcap's own reader (independent of services.inspect)."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        messages = [(c, m) for _, c, m in reader.iter_messages(log_time_order=False)]
        return summary.schemas, summary.channels, messages


# -- in process ------------------------------------------------------------------
class Extra(Struct, kw_only=True):
    """A type outside the registry, supplied through the extra-types hook."""

    entities: list[str]


def test_every_registered_type_is_written_foxglove_safe_with_stamps_and_exact_bytes(tmp_path):
    ns = namespace()
    path = tmp_path / "all.mcap"
    published = []  # (key, payload, receipt, topic type)
    with open(path, "wb") as f:
        w = RecordingWriter(f, ns, extra_types=[ExtraType("*/extra/**", Extra, "example.Extra")])
        w.start()
        receipt = 1_700_000_000_000_000_000
        for i in range(6):
            for name, topic in TOPICS.items():
                for vehicle in ("uav1", "uav2"):
                    k = topic_key(name, vehicle, ns)
                    payload = ENC.encode(sample(name, vehicle, i))
                    receipt += 1000
                    w.write(k, payload, receipt)
                    published.append((k, payload, receipt, topic.type))
            if i == 2:
                w.flush()
        w.write(f"{ns}/uav1/extra/a/b", b'{"entities":["a"]}', 11)
        w.write(f"{ns}/uav1/someone/else", b'{"not":"ours"}', 12)
        w.write(f"{ns}/uav1/truth/state/extra", b"\x00raw bytes", 13)
        w.finish()

    schemas, channels, messages = read_all(path)
    by_topic = {c.topic: c for c in channels.values()}
    # Registered types: one schema each (shared by both vehicles), named after the type.
    names = sorted(s.name for s in schemas.values())
    assert names == sorted([t.type.__name__ for t in TOPICS.values()] + ["example.Extra"])
    validators = {}
    for sid, s in schemas.items():
        assert s.encoding == "jsonschema"
        schema = json.loads(s.data)
        assert check_foxglove_schema(schema) == [], s.name
        validators[sid] = jsonschema.Draft202012Validator(schema)
    for k, payload, receipt, tp in published:
        c = by_topic[k]
        assert c.message_encoding == "json"
        assert schemas[c.schema_id].name == tp.__name__
        assert json.loads(schemas[c.schema_id].data) == foxglove_schema(tp)

    recorded = [(c.topic, m) for c, m in messages]
    assert len(recorded) == len(published) + 3
    for (k, payload, receipt, tp), (topic, m) in zip(published, recorded):
        assert topic == k and m.data == payload
        decoded = json.loads(payload)
        validators[by_topic[k].schema_id].validate(decoded)
        if "header" in decoded:
            assert m.log_time == decoded["header"]["stamp_ns"] and m.sequence == decoded["header"]["seq"]
        else:  # Foxglove messages: their own (or their first entity's) timestamp, scenario clock
            t = decoded.get("timestamp") or decoded["entities"][0]["timestamp"]
            assert m.log_time == t["sec"] * 1_000_000_000 + t["nsec"] and m.sequence == 0
            assert m.log_time < receipt
        assert m.publish_time == receipt

    viz, other, raw = (by_topic[f"{ns}/uav1/{s}"] for s in ("extra/a/b", "someone/else", "truth/state/extra"))
    assert schemas[viz.schema_id].name == "example.Extra"
    assert json.loads(schemas[viz.schema_id].data) == foxglove_schema(Extra)
    assert other.schema_id == 0 and raw.schema_id == 0 and other.message_encoding == "json"
    tail = {c.topic: m for c, m in messages[-3:]}
    # No parseable header: logged at the receipt time.
    assert (tail[viz.topic].log_time, tail[other.topic].log_time, tail[raw.topic].log_time) == (11, 12, 13)
    assert tail[raw.topic].data == b"\x00raw bytes"

    info = inspect(path)
    assert info["messages"] == len(published) + 3 and info["chunks"] >= 2
    log_times = [m.log_time for _, m in messages]
    assert info["start_ns"] == min(log_times) == 11 and info["end_ns"] == max(log_times)
    counts = {c["topic"]: (c["schema"], c["messages"]) for c in info["channels"]}
    assert counts[topic_key("truth", "uav2", ns)] == ("VehicleState", 6)
    assert counts[other.topic] == ("", 1)
    assert "VehicleState" in format_table(info)


def test_a_stamp_that_is_not_a_valid_header_falls_back_to_receipt_time(tmp_path):
    ns = namespace()
    path = tmp_path / "bad.mcap"
    k = topic_key("truth", "uav1", ns)
    bad = [b'{"header":{"stamp_ns":-5,"seq":1,"source":"x"}}', b'{"header":{"stamp_ns":"x"}}', b"not json",
           b'{"header":{"stamp_ns":7,"seq":-1,"source":"x"}}']
    with open(path, "wb") as f:
        w = RecordingWriter(f, ns)
        w.start()
        for i, payload in enumerate(bad):
            w.write(k, payload, 100 + i)
        w.finish()
    _, _, messages = read_all(path)
    assert [(m.log_time, m.sequence, m.data) for _, m in messages] == [(100 + i, 0, p) for i, p in enumerate(bad)]


def test_record_writes_metadata_attachment_and_flushes_within_the_period(tmp_path):
    """record() on a memory bus: the live file already holds what arrived a period ago."""
    ns = namespace()
    out = tmp_path / "rec" / "live.mcap"
    bus = MemoryBus()
    stop = threading.Event()
    result = {}
    thread = threading.Thread(target=lambda: result.setdefault("rc", record(
        lambda: bus, ns, out, scenario_path=SCENARIO, stop=stop, config={"connect": "tcp/127.0.0.1:1"},
        log=io.StringIO())))
    thread.start()
    try:
        deadline = time.monotonic() + 10
        while not bus._subs and time.monotonic() < deadline:
            time.sleep(0.01)
        k = topic_key("truth", "uav1", ns)
        payloads = [ENC.encode(sample("truth", "uav1", i)) for i in range(500)]
        for p in payloads:
            bus.publish(k, p)
        bus.publish("elsewhere/uav1/truth/state", b"{}")  # outside the namespace: not subscribed
        time.sleep(2 * FLUSH_PERIOD_S + 0.2)
        live = tmp_path / "live-copy.mcap"
        shutil.copyfile(out, live)
        with pytest.raises(RecordingError, match="without a footer"):
            inspect(live)
        got = recover(live, tmp_path / "live-recovered.mcap")
        assert got["damaged_tail"] and got["attachments"] == 1 and got["metadata"] == 2  # aca, platform
        counts = {c["topic"]: c["messages"] for c in inspect(tmp_path / "live-recovered.mcap")["channels"]}
        assert counts[k] == 500  # plus the recorder's own health beats, recorded like any message
        assert got["messages"] == sum(counts.values()) and set(counts) == {k, f"{ns}/world/health/recorder"}
    finally:
        stop.set()
        thread.join(10)
    assert result["rc"] == 0
    info = inspect(out)
    counts = {c["topic"]: c["messages"] for c in info["channels"]}
    assert counts[topic_key("truth", "uav1", ns)] == 500 and counts[f"{ns}/world/health/recorder"] >= 1
    assert info["attachments"] == [{"name": "paper.toml", "media_type": "application/toml",
                                    "size_bytes": SCENARIO.stat().st_size}]
    meta, platform = info["metadata"]
    assert meta["name"] == "aca" and platform["name"] == "platform"
    assert platform["data"]["blas"] and platform["data"]["cpu.model"] and platform["data"]["commit"]
    assert set(numerics()) <= set(platform["data"])
    data = meta["data"]
    assert data["scenario"] == "paper" and data["namespace"] == ns and data["scenario_file"] == "paper.toml"
    for pkg in ("uav-aca", "numpy", "msgspec", "mcap", "eclipse-zenoh", "numba"):
        assert data[f"version.{pkg}"]
    config = json.loads(data["recorder_config"])
    assert config["connect"] == "tcp/127.0.0.1:1" and config["key_expression"] == f"{ns}/**"
    assert config["compression"] == "zstd"
    with open(out, "rb") as f:
        reader = make_reader(f)
        (att,) = list(reader.iter_attachments())
        assert att.data == SCENARIO.read_bytes()
        chunk_compressions = {ci.compression for ci in reader.get_summary().chunk_indexes}
    assert chunk_compressions == {"zstd"}
    recovered = inspect(tmp_path / "live-recovered.mcap")
    assert recovered["metadata"] == info["metadata"] and recovered["attachments"] == info["attachments"]


def test_damaged_files_give_one_line_errors(tmp_path):
    ns = namespace()
    good = tmp_path / "good.mcap"
    with open(good, "wb") as f:
        w = RecordingWriter(f, ns)
        w.start()
        w.add_metadata("aca", {"namespace": ns})
        for i in range(3000):
            w.write(topic_key("truth", "uav1", ns), ENC.encode(sample("truth", "uav1", i)), i)
            if i % 1000 == 999:
                w.flush()
        w.finish()
    data = good.read_bytes()
    assert inspect(good)["messages"] == 3000

    def err(name: str, content: bytes) -> str:
        p = tmp_path / name
        p.write_bytes(content)
        with pytest.raises(RecordingError) as exc:
            inspect(p)
        msg = str(exc.value)
        assert str(p) in msg and "\n" not in msg
        return msg

    assert "truncated" in err("cut-mid.mcap", data[: len(data) // 2])
    assert "truncated" in err("cut-tail.mcap", data[:-3])
    assert "not an MCAP file" in err("garbage.mcap", os.urandom(4096))
    assert "not an MCAP file" in err("empty.mcap", b"")
    assert "corrupted" in err("garbage-after-magic.mcap", data[:8] + bytes(range(256)) * 8)
    flipped = bytearray(data)
    flipped[len(data) // 3] ^= 0x55
    assert "corrupt" in err("flipped.mcap", bytes(flipped))
    with pytest.raises(RecordingError, match="cannot open"):
        inspect(tmp_path / "missing.mcap")

    # recover: the complete chunks before the cut, and an intact file whole.
    cut = tmp_path / "cut-mid.mcap"
    got = recover(cut, tmp_path / "cut-rec.mcap")
    assert got["damaged_tail"] and 0 < got["messages"] < 3000 and got["messages"] % 1000 == 0
    assert got["messages"] == inspect(tmp_path / "cut-rec.mcap")["messages"]
    assert got["bytes_dropped"] > 0
    whole = recover(good, tmp_path / "whole.mcap")
    assert not whole["damaged_tail"] and whole["messages"] == 3000 and whole["chunks"] == 3
    _, _, a = read_all(good)
    _, _, b = read_all(tmp_path / "whole.mcap")
    assert [(c.topic, m.log_time, m.publish_time, m.sequence, m.data) for c, m in a] == \
           [(c.topic, m.log_time, m.publish_time, m.sequence, m.data) for c, m in b]
    with pytest.raises(RecordingError, match="nothing to recover"):
        recover(tmp_path / "garbage.mcap", tmp_path / "g-rec.mcap")
    with pytest.raises(RecordingError, match="another file"):
        recover(good, good)


# -- across processes ------------------------------------------------------------
RECORDER = r"""
import sys, threading
from uav_aca.services.recorder import record
from uav_aca.services.runtime.serve import install_stop_handlers
from uav_aca.services.runtime.zenoh_bus import ZenohBus, zenoh_config
endpoint, ns, out, scenario = sys.argv[1:5]
stop = threading.Event()
install_stop_handlers(stop)
sys.exit(record(lambda: ZenohBus(zenoh_config(mode="client", connect=[endpoint])), ns, out,
                scenario_path=scenario, stop=stop, config={"connect": endpoint}))
"""


class Rig:
    """A router on a free loopback port, a recorder process, and a publisher session, all closed on exit."""

    def __init__(self, tmp_path: Path):
        self.ns = namespace()
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.out = tmp_path / "run.mcap"
        self.log = tmp_path / "recorder.log"
        self.router = zenoh.open(zenoh_config(mode="router", listen=[self.endpoint]))
        self.session = zenoh.open(zenoh_config(mode="client", connect=[self.endpoint]))
        self.publishers = {}
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))}
        with open(self.log, "wb") as log:
            self.proc = subprocess.Popen([sys.executable, "-c", RECORDER, self.endpoint, self.ns, str(self.out),
                                          str(SCENARIO)], stdout=log, stderr=subprocess.STDOUT, cwd=ROOT, env=env)

    def publisher(self, k: str):
        pub = self.publishers.get(k)
        if pub is None:
            pub = self.publishers[k] = self.session.declare_publisher(
                k, congestion_control=zenoh.CongestionControl.BLOCK)
            deadline = time.monotonic() + 60
            while not pub.matching_status.matching:
                assert self.proc.poll() is None, self.log.read_text()
                assert time.monotonic() < deadline, "the recorder never subscribed"
                time.sleep(0.02)
        return pub

    def close(self):
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait()
        for pub in self.publishers.values():
            pub.undeclare()
        self.session.close()
        self.router.close()


@pytest.fixture
def rig(tmp_path):
    r = Rig(tmp_path)
    try:
        yield r
    finally:
        r.close()


@pytest.mark.timeout(120)
def test_sigkilled_recorder_loses_at_most_the_last_second_and_recover_gives_the_rest(rig, tmp_path):
    keys = [topic_key("truth", "uav1", rig.ns), topic_key("command", "uav1", rig.ns),
            topic_key("health", "world", rig.ns)]
    pubs = [rig.publisher(k) for k in keys]
    sent = []  # (wall time of publication, key, payload)
    kill_at = time.time() + 3.0
    killed_at = None
    i = 0
    while time.time() < kill_at + 0.5:
        j = i % len(keys)
        payload = ENC.encode(sample(("truth", "command", "health")[j], "world" if j == 2 else "uav1", i))
        sent.append((time.time(), keys[j], payload))
        pubs[j].put(payload)
        i += 1
        if killed_at is None and time.time() >= kill_at:
            killed_at = time.time()
            rig.proc.send_signal(signal.SIGKILL)
        time.sleep(0.0005)
    assert rig.proc.wait(10) == -signal.SIGKILL

    with pytest.raises(RecordingError, match="without a footer|truncated") as exc:
        inspect(rig.out)
    assert str(rig.out) in str(exc.value) and "\n" not in str(exc.value)

    got = recover(rig.out, tmp_path / "recovered.mcap")
    assert got["damaged_tail"] and got["attachments"] == 1 and got["metadata"] == 2  # aca, platform
    _, _, messages = read_all(tmp_path / "recovered.mcap")
    recovered = {(c.topic, m.data): m for c, m in messages}
    assert len(recovered) == len(messages) == got["messages"]
    due = [(k, p) for t, k, p in sent if t < killed_at - 1.0]
    assert len(due) > 1000
    missing = [json.loads(p)["header"]["seq"] for k, p in due if (k, p) not in recovered]
    assert missing == [], f"{len(missing)} messages published over 1 s before the kill are lost: {missing[:10]}"
    for (topic, data), m in recovered.items():
        assert m.log_time == json.loads(data)["header"]["stamp_ns"]
    info = inspect(tmp_path / "recovered.mcap")
    assert info["messages"] == len(messages)
    assert {c["schema"] for c in info["channels"]} == {"VehicleState", "AvoidanceCommand", "Health"}
    assert info["attachments"][0]["name"] == "paper.toml" and info["metadata"][0]["data"]["namespace"] == rig.ns

    cut = tmp_path / "recovered-cut.mcap"
    cut.write_bytes((tmp_path / "recovered.mcap").read_bytes()[:-100])
    with pytest.raises(RecordingError, match="truncated"):
        inspect(cut)


@pytest.mark.timeout(120)
def test_sigterm_finishes_the_file_with_every_message_byte_for_byte(rig):
    n = 20_000
    keys = [topic_key(t, "uav2", rig.ns) for t in ("truth", "detections", "tracks", "assessment")]
    pubs = [rig.publisher(k) for k in keys]
    sent = []
    for i in range(n):
        j = i % len(keys)
        payload = ENC.encode(sample(("truth", "detections", "tracks", "assessment")[j], "uav2", i))
        pubs[j].put(payload)
        sent.append((keys[j], payload))
    # Everything is in once the file on disk holds it (chunks are closed every FLUSH_PERIOD_S).
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        time.sleep(FLUSH_PERIOD_S)
        shutil.copyfile(rig.out, rig.out.with_suffix(".live"))
        recover(rig.out.with_suffix(".live"), rig.out.with_suffix(".tmp"))
        if _data_messages(inspect(rig.out.with_suffix(".tmp"))) == n:
            break
    rig.proc.send_signal(signal.SIGTERM)
    assert rig.proc.wait(30) == 0, rig.log.read_text()
    assert "messages on 5 channels" in rig.log.read_text()  # the four published keys and its own health
    assert _data_messages(inspect(rig.out)) == n
    _, _, messages = read_all(rig.out)
    assert [(c.topic, m.data) for c, m in messages if "/health/" not in c.topic] == sent


def _data_messages(info) -> int:
    """Messages of a recording other than the recorder's own health beats."""
    return sum(c["messages"] for c in info["channels"] if "/health/" not in c["topic"])
