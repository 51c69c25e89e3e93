"""The MAVLink link's recording and its replay through the edge's core, in process (the shell's own run is
tests/test_mavlink_up.py's): Foxglove-loadable schemas, every call and frame recorded, replay exact, and
a replay that cannot match said so."""

import io
import json

import jsonschema
import msgspec
from mcap.reader import make_reader

from uav_aca.schemas import Assessment, ConflictAssessment, Header, check_foxglove_schema, foxglove_schema, key
from uav_aca.services import cli
from uav_aca.services.mavlink import codec, edge, recording
from uav_aca.services.mavlink.codec import mavlink
from uav_aca.services.mavlink.link import COMPANION
from uav_aca.services.mavlink.replay import replay_link
from uav_aca.services.recorder import RecordingWriter

from test_mavlink_edge import CONFIG, FRAME, S, command, from_, gpi, heartbeat


def test_every_common_message_has_a_foxglove_loadable_schema():
    classes = list(mavlink.mavlink_map.values())
    assert len(classes) > 200
    for cls in classes:
        assert check_foxglove_schema(recording.message_schema(cls)) == [], cls.msgname
    assert check_foxglove_schema(foxglove_schema(recording.LinkEvent)) == []


def fly(path, *, late_setpoint_ns=0):
    """What the edge shell does, call by call, journalled into ``path``: a heartbeat, own states, ADS-B
    traffic, an assessment, an avoidance command, the timer's heartbeat and setpoint re-send, garbage."""
    packer = mavlink.MAVLink(io.BytesIO(), srcSystem=1, srcComponent=COMPANION)  # the shell's conn.mav
    with open(path, "wb") as f:
        writer = RecordingWriter(f, "aca")
        writer.start()
        journal = recording.Journal(writer, CONFIG, "udpin:127.0.0.1:9")
        state, now = edge.EdgeState(), 0
        ns = "aca"

        def sent(mav):
            for m in mav:
                packer.send(m)
                journal.frame(recording.OUT, m, now, max(state.tick, 0) * CONFIG.dt_ns)

        traffic = from_(codec.adsb_vehicle(0xA1B2C3, [500.0, 30.0, 110.0], [-25.0, 0.0, 0.0], FRAME))
        garbage = mavlink.MAVLink_bad_data(bytearray(b"\x00\x01\xfe"), "junk")
        inputs = [heartbeat(), gpi(5000), traffic, garbage, gpi(5050, east=0.75)]
        for i, msg in enumerate(inputs):
            now = i * S // 20
            journal.frame(recording.IN, msg, now, 0)
            state, outputs, mav = edge.receive(state, msg, CONFIG, now)
            for slot, out in outputs:
                writer.write(key(slot.topic, slot.vehicle, ns), msgspec.json.encode(out), now)
            sent(mav)
            state, mav = edge.timer(state, CONFIG, now)
            if mav:
                journal.timer(now, 0)
            sent(mav)
        a = Assessment(track_id="icao-a1b2c3", conflict=True, t_cpa_s=12.5, d_cpa_m=31.6, threat_level=2,
                       reserve_m=170.0)
        alarm = ConflictAssessment(header=Header(stamp_ns=50_000_000, seq=1, source="conflict"), vehicle="uav2",
                                   assessments=[a])
        journal.bus_input(recording.ASSESSMENT, alarm, now, 50_000_000)
        state, mav = edge.assessment(state, alarm, CONFIG, now)
        sent(mav)
        avoid = command(50_000_000, "avoid")
        journal.bus_input(recording.COMMAND, avoid, now, 50_000_000)
        state, mav = edge.command(state, avoid, CONFIG)
        state = edge.sent_setpoint(state, mav, now)
        sent(mav)
        now += S // 10 + late_setpoint_ns
        state, mav = edge.timer(state, CONFIG, now)
        journal.timer(now, 50_000_000)
        sent(mav)
        writer.finish()


def test_recorded_link_is_decoded_for_foxglove_and_replays_identically(tmp_path):
    path = tmp_path / "link.mcap"
    fly(path)
    with open(path, "rb") as f:
        reader = make_reader(f)
        messages = [(ch.topic, json.loads(sc.data), json.loads(m.data), m.log_time)
                    for sc, ch, m in reader.iter_messages()]
    topics = {t for t, *_ in messages}
    assert {"mavlink/in/HEARTBEAT", "mavlink/in/GLOBAL_POSITION_INT", "mavlink/in/ADSB_VEHICLE",
            "mavlink/out/HEARTBEAT", "mavlink/out/COLLISION", "mavlink/out/COMMAND_LONG", "mavlink/out/STATUSTEXT",
            "mavlink/out/SET_POSITION_TARGET_LOCAL_NED", recording.RAW} <= topics
    assert "mavlink/in/BAD_DATA" not in topics  # garbage is a raw frame only
    for topic, schema, data, _ in messages:
        jsonschema.validate(data, schema)
    adsb = next(d for t, _, d, _ in messages if t == "mavlink/in/ADSB_VEHICLE")
    assert adsb["ICAO_address"] == 0xA1B2C3 and adsb["sysid"] == 1 and adsb["callsign"] == ""
    setpoints = [(d, log) for t, _, d, log in messages if t == "mavlink/out/SET_POSITION_TARGET_LOCAL_NED"]
    assert [d["vx"] for d, _ in setpoints] == [15.0, 15.0] and setpoints[0][1] == 50_000_000  # the stack's time
    raw = [msgspec.json.decode(json.dumps(d), type=recording.LinkEvent) for t, _, d, _ in messages
           if t == recording.RAW]
    kinds = [e.kind for e in raw]
    assert kinds.count("in") == 5 and kinds.count("command") == 1 and kinds.count("timer") == 2
    assert [e.data for e in raw if e.message == "BAD_DATA"] == [b"\x00\x01\xfe"]

    result = replay_link(path)
    assert result.identical, result.first_difference
    assert (result.calls, result.frames_in, result.frames_out, result.bus_messages) == (9, 5, 6, 4)


def test_a_replay_that_does_not_match_the_recording_says_where(tmp_path):
    # The re-sent setpoint recorded 1 ms before it was due: replayed, that timer call sends nothing.
    path = tmp_path / "early.mcap"
    fly(path, late_setpoint_ns=-1_000_000)
    assert replay_link(path).identical  # the recording is consistent: the shell's timer sent nothing either
    events = []
    with open(path, "rb") as f:
        for _, ch, m in make_reader(f).iter_messages():
            if ch.topic == recording.RAW:
                events.append(msgspec.json.decode(m.data, type=recording.LinkEvent))
    # Forge the recording: the last timer call did send the setpoint.
    assert events[-1].kind == "timer"
    forged = tmp_path / "forged.mcap"
    with open(forged, "wb") as f:
        writer = RecordingWriter(f, "aca")
        writer.start()
        journal = recording.Journal(writer, CONFIG, "udpin:127.0.0.1:9")
        for ev in events:
            writer.write(recording.RAW, msgspec.json.encode(ev), ev.wall_ns, log_time_ns=ev.stamp_ns)
        packer = mavlink.MAVLink(io.BytesIO(), srcSystem=1, srcComponent=COMPANION)
        packer.seq = sum(e.kind == "out" for e in events) % 256
        setpoint = codec.velocity_setpoint([0.0, 15.0, 0.0], 5050, 1, 1)
        packer.send(setpoint)
        journal.frame(recording.OUT, setpoint, events[-1].monotonic_ns, events[-1].stamp_ns)
        writer.finish()
    result = replay_link(forged)
    assert not result.identical
    assert "the recording sent SET_POSITION_TARGET_LOCAL_NED, the replay nothing" in result.first_difference
    assert [cli.main(["replay", str(p), "--mavlink"]) for p in (path, forged)] == [0, 1]
    assert cli.main(["replay", str(tmp_path / "missing.mcap"), "--mavlink"]) == 2
