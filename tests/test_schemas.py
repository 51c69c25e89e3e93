"""Tests of the schemas package: messages, topics, JSON Schema, inputs."""

import json
import math

import msgspec
import msgspec.inspect as mi
import pytest

from uav_aca.schemas import foxglove as fx
from uav_aca.schemas import (
    INPUT_TYPES,
    RECORDED_TYPES,
    Health,
    RejectCount,
    SupervisorEvent,
    TOPICS,
    Assessment,
    AvoidanceCommand,
    Coordination,
    ConflictAssessment,
    Cylinder,
    Detection,
    Detections,
    Encounter,
    EncounterError,
    GuidanceConfig,
    Header,
    ReserveDesign,
    Scenario,
    ScenarioError,
    Sphere,
    Topic,
    Track,
    Tracks,
    VehicleLimits,
    VehicleState,
    all_keys,
    check_foxglove_schema,
    decode_encounter,
    encounter_id,
    foxglove_schema,
    key,
    load_scenario,
    parse_key,
    split_key,
    wildcard,
    write_schemas,
)
from uav_aca.schemas.topics import KeyParts

# --------------------------------------------------------------------------
# Example messages
# --------------------------------------------------------------------------

HDR = Header(stamp_ns=1_500_000_000, seq=7, source="sim")

EXAMPLES = {
    VehicleState: VehicleState(
        header=HDR,
        vehicle="uav2",
        position=[0.0, 0.0, 1000.0],
        velocity=[40.0, 0.0, 0.0],
        speed_mps=40.0,
        heading_rad=math.pi / 2,
        flight_path_rad=0.0,
        roll_rad=0.1,
        equipped=True,
    ),
    Detections: Detections(
        header=Header(stamp_ns=2, seq=0, source="perception"),
        vehicle="uav2",
        detections=[
            Detection(
                sensor="radar",
                range_m=4000.0,
                azimuth_rad=1.56,
                elevation_rad=0.0025,
                range_std_m=10.0,
                angle_std_rad=0.005,
            ),
            Detection(
                sensor="adsb",
                target_id="uav1",
                position=[4000.0, 30.0, 1010.0],
                velocity=[-40.0, 0.0, 0.0],
                position_std_m=15.0,
                velocity_std_mps=1.0,
            ),
        ],
    ),
    Tracks: Tracks(
        header=Header(stamp_ns=3, seq=1, source="estimation"),
        vehicle="uav2",
        tracks=[
            Track(
                track_id="t1",
                status="confirmed",
                position=[4000.0, 30.0, 1010.0],
                velocity=[-40.0, 0.0, 0.0],
                covariance=[float(i == j) for i in range(6) for j in range(6)],
                hits=5,
            )
        ],
    ),
    ConflictAssessment: ConflictAssessment(
        header=Header(stamp_ns=4, seq=2, source="conflict"),
        vehicle="uav2",
        assessments=[
            Assessment(
                track_id="t1",
                conflict=True,
                t_cpa_s=50.0,
                d_cpa_m=31.6,
                t_in_s=48.2,
                t_out_s=51.8,
                threat_level=2,
                reserve_m=200.0,
            ),
            Assessment(
                track_id="t2",
                conflict=False,
                t_cpa_s=0.0,
                d_cpa_m=5000.0,
                threat_level=0,
                reserve_m=200.0,
            ),
        ],
    ),
    AvoidanceCommand: AvoidanceCommand(
        header=Header(stamp_ns=5, seq=3, source="avoidance"),
        vehicle="uav2",
        mode="avoid",
        velocity=[39.0, 8.0, 0.0],
        roll_cmd_rad=0.3,
        pitch_rate_cmd_radps=0.0,
        speed_cmd_mps=40.0,
        deviation_mps=8.1,
        threat_track_id="t1",
    ),
    Coordination: Coordination(
        header=Header(stamp_ns=5, seq=3, source="avoidance"),
        vehicle="uav1",
        with_vehicle="uav2",
        side=[0.0, -1.0, 0.0],
        basis="lead",
    ),
    Health: Health(
        header=Header(stamp_ns=5, seq=9, source="avoidance"),
        service="avoidance",
        vehicle="uav2",
        inputs=30,
        outputs=10,
        rejects=2,
        rejects_by_reason=[RejectCount(reason="decode tracks: Expected `array`", count=2)],
        step_p50_us=80.0,
        step_p99_us=250.0,
        wall_ns=1_700_000_000_000_000_000,
    ),
    SupervisorEvent: SupervisorEvent(
        header=Header(stamp_ns=12_350_000_000, seq=1, source="supervisor"),
        service="estimation",
        vehicle="uav2",
        event="exited",
        exit_status=-9,
        restarts=1,
        backoff_s=0.5,
        wall_ns=1_700_000_000_000_000_000,
    ),
    fx.SceneUpdate: fx.SceneUpdate(
        deletions=[fx.SceneEntityDeletion(timestamp=fx.Timestamp(sec=5, nsec=0), type=fx.DELETE_MATCHING_ID,
                                          id="track/T1")],
        entities=[fx.SceneEntity(
            timestamp=fx.Timestamp(sec=5, nsec=50_000_000), frame_id="enu", id="own",
            lifetime=fx.Duration(sec=0, nsec=0), frame_locked=False,
            metadata=[fx.KeyValuePair(key="distance_m", value="812.5")],
        )],
    ),
    fx.Log: fx.Log(timestamp=fx.Timestamp(sec=5, nsec=0), level=3, message="conflict predicted with T1",
                   name="avoidance/uav2", file="", line=0),
    fx.FrameTransform: fx.FrameTransform(timestamp=fx.Timestamp(sec=5, nsec=0), parent_frame_id="enu",
                                         child_frame_id="uav2", translation=fx.Vector3(x=1.0, y=2.0, z=1000.0),
                                         rotation=fx.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)),
    fx.LocationFix: fx.LocationFix(timestamp=fx.Timestamp(sec=5, nsec=0), frame_id="uav2", latitude=52.4603,
                                   longitude=5.5272, altitude=1040.0, position_covariance=[0.0] * 9,
                                   position_covariance_type=fx.COVARIANCE_UNKNOWN, heading=1.57,
                                   velocity=fx.Vector3(x=40.0, y=0.0, z=0.0),
                                   color=fx.Color(r=0.2, g=0.5, b=1.0, a=1.0),
                                   metadata=[fx.KeyValuePair(key="mode", value="nominal")]),
    fx.GeoJSON: fx.GeoJSON(geojson='{"type":"LineString","coordinates":[[5.5272,52.4603,1040.0]]}',
                           timestamp=fx.Timestamp(sec=5, nsec=0)),
}


def test_examples_cover_all_message_types():
    assert set(EXAMPLES) == set(RECORDED_TYPES)
    assert len(RECORDED_TYPES) == 13


# --------------------------------------------------------------------------
# Message type rules
# --------------------------------------------------------------------------

# Allow-list: plain JSON scalars, flat lists, string-keyed dicts, frozen
# untagged Structs. msgspec.inspect strips UnsetType from unions, so any
# UnionType left is a real union (forbidden), as are None, Literal, enums,
# tuples and Any.
_SCALARS = (mi.IntType, mi.FloatType, mi.StrType, mi.BoolType, mi.BytesType)  # bytes: a base64 JSON string


def _unwrap(t):
    return t.type if isinstance(t, mi.Metadata) else t


def _check_type(t, path, problems):
    t = _unwrap(t)
    if isinstance(t, _SCALARS):
        return
    if isinstance(t, mi.ListType):
        if isinstance(_unwrap(t.item_type), mi.ListType):
            problems.append(f"{path}: nested list")
        _check_type(t.item_type, f"{path}[]", problems)
    elif isinstance(t, mi.DictType):
        if not isinstance(_unwrap(t.key_type), mi.StrType):
            problems.append(f"{path}: dict with non-string keys")
        _check_type(t.value_type, f"{path}{{}}", problems)
    elif isinstance(t, mi.StructType):
        if not t.cls.__struct_config__.frozen:
            problems.append(f"{path}: {t.cls.__name__} not frozen")
        if t.tag is not None:
            problems.append(f"{path}: {t.cls.__name__} is tagged")
        for f in t.fields:
            _check_type(f.type, f"{path}.{f.name}", problems)
    else:
        problems.append(f"{path}: {type(t).__name__} not allowed in messages")


@pytest.mark.parametrize("tp", RECORDED_TYPES, ids=lambda t: t.__name__)
def test_message_types_use_only_foxglove_safe_constructs(tp):
    problems: list[str] = []
    _check_type(mi.type_info(tp), tp.__name__, problems)
    assert problems == []
    assert tp.__doc__ and tp.__doc__.strip()


def test_vehicle_state_field_names():
    fields = VehicleState.__struct_fields__
    assert "position" in fields and "velocity" in fields


# --------------------------------------------------------------------------
# Foxglove JSON Schema
# --------------------------------------------------------------------------


@pytest.mark.parametrize("tp", RECORDED_TYPES, ids=lambda t: t.__name__)
def test_foxglove_schema_is_clean(tp):
    schema = foxglove_schema(tp)
    assert check_foxglove_schema(schema) == []
    assert schema["type"] == "object"
    assert schema["title"] == tp.__name__
    assert schema["description"]
    text = json.dumps(schema)
    assert "$ref" not in text and "$defs" not in text


def test_foxglove_schema_keeps_nested_titles_and_vector_constraints():
    schema = foxglove_schema(Tracks)
    header = schema["properties"]["header"]
    assert header["type"] == "object" and header["title"] == "Header"
    track = schema["properties"]["tracks"]["items"]
    assert track["title"] == "Track"
    cov = track["properties"]["covariance"]
    assert cov["minItems"] == cov["maxItems"] == 36
    pos = track["properties"]["position"]
    assert pos["minItems"] == pos["maxItems"] == 3
    assert "position" in track["required"]


def test_foxglove_schema_optional_fields_not_required():
    det = foxglove_schema(Detections)["properties"]["detections"]["items"]
    assert det["required"] == ["sensor"]
    assert det["properties"]["target_id"] == {
        "description": "Intruder id; absent for radar.",
        "type": "string",
    }


_OK_FIELD = {"type": "number"}


def _obj(**props):
    return {"type": "object", "properties": props}


@pytest.mark.parametrize(
    "schema, needle",
    [
        ({"type": "array", "items": _OK_FIELD}, "root type"),
        ({"$ref": "#/$defs/X", "$defs": {"X": _obj()}}, "$ref"),
        (_obj(a={"$ref": "#/$defs/X"}), "$ref"),
        ({**_obj(), "$defs": {"X": _obj()}}, "$defs"),
        (_obj(a={"anyOf": [_OK_FIELD, {"type": "string"}]}), "anyOf"),
        (_obj(a={"oneOf": [_OK_FIELD]}), "oneOf"),
        (_obj(a={"allOf": [_OK_FIELD]}), "allOf"),
        (_obj(a={"type": "null"}), "null"),
        (_obj(a={"type": ["number", "null"]}), "null"),
        (_obj(a={"enum": ["x", "y"]}), "enum"),
        (_obj(a={"const": "x"}), "const"),
        (_obj(a={"type": "array", "prefixItems": [_OK_FIELD, _OK_FIELD]}), "prefixItems"),
        (_obj(a={"type": "array", "items": [_OK_FIELD]}), "tuple"),
        (
            _obj(a={"type": "array", "items": {"type": "array", "items": _OK_FIELD}}),
            "nested array",
        ),
        # deep inside an array of objects
        (_obj(a={"type": "array", "items": _obj(b={"enum": [1]})}), "enum"),
    ],
)
def test_checker_catches_each_rule(schema, needle):
    violations = check_foxglove_schema(schema)
    assert violations, schema
    assert any(needle in v for v in violations), violations


def test_checker_accepts_plain_schema_and_ignores_data_keywords():
    schema = _obj(
        a=_OK_FIELD,
        enum={"type": "string"},  # a property *named* enum is fine
        b={"type": "array", "items": _obj(c={"type": "integer"}), "default": []},
        d={"type": "object", "properties": {}, "default": {"enum": 1, "$ref": "x"}},
    )
    assert check_foxglove_schema(schema) == []


def test_plain_msgspec_schema_of_tagged_union_is_rejected():
    # The scenario uses a tagged union: not Foxglove-safe, by design.
    violations = check_foxglove_schema(foxglove_schema(Scenario))
    assert any("anyOf" in v for v in violations)
    assert any("enum" in v for v in violations)


def test_write_schemas(tmp_path):
    out = tmp_path / "schemas"
    paths = write_schemas(out)
    names = sorted(p.name for p in paths)
    expected = sorted(f"{t.__name__}.json" for t in (*RECORDED_TYPES, *INPUT_TYPES))
    assert names == expected
    for p in paths:
        assert p.parent == out and p.exists()
        schema = json.loads(p.read_text())
        if p.stem in {t.__name__ for t in RECORDED_TYPES}:
            assert check_foxglove_schema(schema) == []
        else:
            assert "$defs" in schema  # plain msgspec output


# --------------------------------------------------------------------------
# Round trips
# --------------------------------------------------------------------------


@pytest.mark.parametrize("tp", RECORDED_TYPES, ids=lambda t: t.__name__)
def test_round_trip_json(tp):
    msg = EXAMPLES[tp]
    data = msgspec.json.encode(msg)
    assert b"null" not in data
    assert msgspec.json.decode(data, type=tp) == msg
    assert msgspec.msgpack.decode(msgspec.msgpack.encode(msg), type=tp) == msg


def test_unset_fields_are_omitted():
    radar, adsb = (json.loads(msgspec.json.encode(d)) for d in EXAMPLES[Detections].detections)
    assert set(radar) == {
        "sensor", "range_m", "azimuth_rad", "elevation_rad", "range_std_m", "angle_std_rad",
    }
    assert set(adsb) == {
        "sensor", "target_id", "position", "velocity", "position_std_m", "velocity_std_mps",
    }
    clear = json.loads(msgspec.json.encode(EXAMPLES[ConflictAssessment].assessments[1]))
    assert "t_in_s" not in clear and "t_out_s" not in clear
    cmd = json.loads(msgspec.json.encode(EXAMPLES[AvoidanceCommand]))
    assert "waypoint" not in cmd and cmd["threat_track_id"] == "t1"
    decoded = msgspec.json.decode(msgspec.json.encode(EXAMPLES[AvoidanceCommand]),
                                  type=AvoidanceCommand)
    assert decoded.waypoint is msgspec.UNSET


def test_messages_are_frozen_and_validate_vectors():
    with pytest.raises(AttributeError):
        EXAMPLES[VehicleState].vehicle = "x"  # type: ignore[misc]
    bad = json.loads(msgspec.json.encode(EXAMPLES[VehicleState]))
    bad["position"] = [1.0, 2.0]
    with pytest.raises(msgspec.ValidationError, match=r"\$\.position"):
        msgspec.json.decode(json.dumps(bad), type=VehicleState)
    track = json.loads(msgspec.json.encode(EXAMPLES[Tracks]))
    track["tracks"][0]["covariance"] = [0.0] * 35
    with pytest.raises(msgspec.ValidationError, match=r"covariance"):
        msgspec.json.decode(json.dumps(track), type=Tracks)


def test_messages_tolerate_unknown_fields_for_additive_evolution():
    newer = json.loads(msgspec.json.encode(EXAMPLES[VehicleState]))
    newer["future_field_m"] = 1.0
    assert msgspec.json.decode(json.dumps(newer), type=VehicleState) == EXAMPLES[VehicleState]


# --------------------------------------------------------------------------
# Scenario
# --------------------------------------------------------------------------

PAPER = """\
name = "paper"
duration_s = 260.0
dt_s = 0.05
seed = 11
[separation]
minimum_m = 150.0
lookahead_s = 60.0
[[vehicles]]
id = "uav2"
equipped = true
position = [0.0, 0.0, 1000.0]
velocity = [40.0, 0.0, 0.0]
route = [[8000.0, 0.0, 1000.0]]   # waypoints; flown in order
[[vehicles]]
id = "uav1"
equipped = false                  # non-cooperative: flies straight
position = [4000.0, 30.0, 1010.0]
velocity = [-40.0, 0.0, 0.0]
"""


def test_paper_scenario_decodes():
    sc = load_scenario(PAPER)
    assert sc.name == "paper" and sc.duration_s == 260.0 and sc.dt_s == 0.05
    assert sc.seed == 11
    assert sc.separation.minimum_m == 150.0 and sc.separation.lookahead_s == 60.0
    assert sc.separation.volume == Sphere()
    assert [v.id for v in sc.vehicles] == ["uav2", "uav1"]
    assert sc.vehicles[0].equipped and sc.vehicles[0].route == [[8000.0, 0.0, 1000.0]]
    assert not sc.vehicles[1].equipped and sc.vehicles[1].route == []
    assert sc.limits == VehicleLimits()
    assert sc.limits.speed_min_mps == 20.0 and sc.limits.roll_max_deg == 30.0
    assert sc.reserve == ReserveDesign() and sc.reserve.k_sigma == 2.0
    assert sc.guidance == GuidanceConfig() and sc.guidance.hold_s == 2.0


def test_scenario_from_file_path_and_bytes(tmp_path):
    p = tmp_path / "paper.toml"
    p.write_text(PAPER)
    assert load_scenario(p) == load_scenario(str(p)) == load_scenario(PAPER.encode())
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario(tmp_path / "missing.toml")


def test_scenario_cylinder_volume_and_overrides():
    text = PAPER.replace(
        "lookahead_s = 60.0\n",
        'lookahead_s = 60.0\nvolume = { kind = "cylinder", half_height_m = 30.0 }\n',
    ) + "[limits]\nroll_max_deg = 45.0\n[guidance]\nhold_s = 3.0\n"
    sc = load_scenario(text)
    assert sc.separation.volume == Cylinder(half_height_m=30.0)
    assert sc.limits.roll_max_deg == 45.0 and sc.limits.speed_max_mps == 60.0
    assert sc.guidance.hold_s == 3.0


@pytest.mark.parametrize(
    "old, new, needle",
    [
        ("seed = 11\n", "seed = 11\nsede = 3\n", "sede"),
        ("minimum_m = 150.0\n", "minimum_m = 150.0\nminimun_m = 1.0\n", "minimun_m"),
        ("equipped = true\n", "equipped = true\nspeed = 3.0\n", "speed"),
        ("dt_s = 0.05", "dt_s = 0.0", "$.dt_s"),
        ("duration_s = 260.0", "duration_s = -1.0", "$.duration_s"),
        ("minimum_m = 150.0", "minimum_m = 0.0", "$.separation.minimum_m"),
        ("position = [0.0, 0.0, 1000.0]", "position = [0.0, 1000.0]", "$.vehicles[0].position"),
        ("velocity = [-40.0, 0.0, 0.0]", "velocity = [-40.0, 0.0, inf]",
         "$.vehicles[1].velocity[2]"),
        ("route = [[8000.0, 0.0, 1000.0]]", "route = [[8000.0, nan, 1000.0]]",
         "$.vehicles[0].route[0][1]"),
        ("route = [[8000.0, 0.0, 1000.0]]", "route = [[8000.0, 0.0]]", "$.vehicles[0].route[0]"),
        ('id = "uav1"', 'id = "uav2"', "duplicate vehicle id 'uav2'"),
        ('id = "uav1"', 'id = "uav/1"', "$.vehicles[1].id"),
        ("dt_s = 0.05", "dt_s = 300.0", "dt_s"),
        ('name = "paper"', 'name = 3', "$.name"),
        ("lookahead_s = 60.0\n",
         'lookahead_s = 60.0\nvolume = { kind = "cone" }\n', "$.separation.volume.kind"),
    ],
)
def test_scenario_errors_name_the_field(old, new, needle):
    assert old in PAPER
    with pytest.raises(ScenarioError) as info:
        load_scenario(PAPER.replace(old, new, 1))
    assert needle in str(info.value)
    assert isinstance(info.value, ValueError)


def test_scenario_limits_cross_check():
    with pytest.raises(ScenarioError, match="speed_min_mps.*speed_max_mps.*limits"):
        load_scenario(PAPER + "[limits]\nspeed_min_mps = 70.0\n")


def test_scenario_bad_toml():
    with pytest.raises(ScenarioError, match="invalid TOML"):
        load_scenario("name = = 1\n")


def test_scenario_allows_no_equipped_vehicle():
    sc = load_scenario(PAPER.replace("equipped = true", "equipped = false"))
    assert not any(v.equipped for v in sc.vehicles)


# --------------------------------------------------------------------------
# Encounters
# --------------------------------------------------------------------------

GOOD = {
    "id": "enc-1",
    "own": {"position": [0.0, 0.0, 1000.0], "velocity": [40.0, 0.0, 0.0]},
    "intruder": {"position": [4000.0, 30.0, 1010.0], "velocity": [-40.0, 0.0, 0.0]},
    "separation_m": 150.0,
    "lookahead_s": 60.0,
}


def _line(obj) -> bytes:
    return json.dumps(obj).encode()


def _with(**changes):
    obj = json.loads(json.dumps(GOOD))
    for dotted, value in changes.items():
        *parents, leaf = dotted.split("__")
        node = obj
        for p in parents:
            node = node[p]
        if value is _DELETE:
            del node[leaf]
        else:
            node[leaf] = value
    return obj


_DELETE = object()


def test_encounter_valid_line():
    enc = decode_encounter(_line(GOOD))
    assert isinstance(enc, Encounter)
    assert enc.id == "enc-1" and enc.own.velocity == [40.0, 0.0, 0.0]
    assert enc.volume == Sphere()
    assert enc.reserve_m is msgspec.UNSET and enc.speed_limits_mps is msgspec.UNSET
    full = decode_encounter(
        _line(_with(volume={"kind": "cylinder", "half_height_m": 30.0},
                    reserve_m=200.0, speed_limits_mps=[20, 60]))
    )
    assert full.volume == Cylinder(half_height_m=30.0)
    assert full.reserve_m == 200.0 and full.speed_limits_mps == [20.0, 60.0]
    assert decode_encounter(json.dumps(GOOD)) == enc  # str accepted too


@pytest.mark.parametrize(
    "line, needle",
    [
        (b'{"id": "enc-1", "own": ', "invalid JSON"),
        (b"not json", "invalid JSON"),
        (_line(_with(own=_DELETE)), "`own`"),
        (_line(_with(own__velocity=_DELETE)), "$.own"),
        (_line(_with(own__position="x")), "$.own.position"),
        (_line(_with(intruder__velocity=[1.0, "a", 2.0])), "$.intruder.velocity[1]"),
        (_line(_with(own__position=[1.0, 2.0])), "$.own.position"),
        (_line(_with(own__position=[1.0, 2.0, 3.0, 4.0])), "$.own.position"),
        (_line(_with(separation_m=-1.0)), "$.separation_m"),
        (_line(_with(separation_m=0.0)), "$.separation_m"),
        (_line(_with(lookahead_s=0)), "$.lookahead_s"),
        (_line(_with(reserve_m=0.0)), "$.reserve_m"),
        (_line(_with(speed_limits_mps=[60.0, 20.0])), "$.speed_limits_mps"),
        (_line(_with(speed_limits_mps=[20.0])), "$.speed_limits_mps"),
        (_line(_with(speed_limits_mps=[-1.0, 20.0])), "$.speed_limits_mps[0]"),
        (_line(_with(volume={"kind": "cone"})), "$.volume.kind"),
        (_line(_with(volume={"kind": "cylinder"})), "half_height_m"),
        (_line(_with(extra=1)), "extra"),
        (_line(_with(id=5)), "$.id"),
        (_line(GOOD).replace(b"1010.0", b"1e999"), "$.intruder.position[2]"),
        (_line(GOOD).replace(b"150.0", b"-1e999"), "$.separation_m"),
    ],
)
def test_encounter_errors_name_the_field(line, needle):
    with pytest.raises(EncounterError) as info:
        decode_encounter(line)
    assert needle in str(info.value)
    assert isinstance(info.value, ValueError)


def test_encounter_error_carries_id():
    with pytest.raises(EncounterError) as info:
        decode_encounter(_line(_with(separation_m=-1.0)))
    assert info.value.encounter_id == "enc-1"


@pytest.mark.parametrize(
    "line, expected",
    [
        (_line(GOOD), "enc-1"),
        (_line(_with(separation_m=-1.0)), "enc-1"),
        (b'{"id": "enc-\\"7\\"", "own": {', 'enc-"7"'),
        (b'{"own": {"id": "nested"}, "id": "top"', "top"),
        (b'{"id": 42, "own": 3}', "42"),
        (b'{"own": {"id": "nested"}}', ""),
        (b"[1, 2, 3]", ""),
        (b"garbage", ""),
        (b"", ""),
        (b'{"id": "x", "own": "\xff\xfe', "x"),  # invalid UTF-8 later on
        (b'["id": "x"', ""),  # root is not an object
    ],
)
def test_encounter_id(line, expected):
    assert encounter_id(line) == expected


# --------------------------------------------------------------------------
# Topics
# --------------------------------------------------------------------------

EXPECTED_KEYS = {
    "truth": ("aca/uav1/truth/state", VehicleState),
    "detections": ("aca/uav1/perception/detections", Detections),
    "tracks": ("aca/uav1/estimation/tracks", Tracks),
    "assessment": ("aca/uav1/conflict/assessment", ConflictAssessment),
    "command": ("aca/uav1/avoidance/command", AvoidanceCommand),
    "coordination": ("aca/uav1/avoidance/coordination", Coordination),
}


def test_registry_contents():
    assert set(TOPICS) == set(EXPECTED_KEYS) | {"health", "supervisor", "viz_scene", "viz_log", "viz_tf", "viz_fix",
                                                "viz_route"}
    assert {t.type for t in TOPICS.values()} == set(RECORDED_TYPES)
    assert TOPICS["health"].key("uav1", service="avoidance") == "aca/uav1/health/avoidance"
    assert TOPICS["supervisor"].key("world", service="router") == "aca/world/supervisor/router"


@pytest.mark.parametrize("name", sorted(EXPECTED_KEYS))
def test_key_round_trip(name):
    expected, tp = EXPECTED_KEYS[name]
    k = key(name, "uav1")
    assert k == expected
    topic, vehicle = parse_key(k)
    assert topic is TOPICS[name] and topic.type is tp and vehicle == "uav1"
    ns_key = key(name, "uav-2", namespace="aca/run7")
    assert ns_key == expected.replace("aca/uav1", "aca/run7/uav-2")
    assert parse_key(ns_key, "aca/run7") == (TOPICS[name], "uav-2")
    assert wildcard(name) == expected.replace("uav1", "*")


def test_all_keys():
    assert all_keys() == "aca/**"
    assert all_keys("sim/x") == "sim/x/**"


@pytest.mark.parametrize(
    "bad_key, namespace",
    [
        ("aca/uav1/truth/stat", "aca"),
        ("aca/uav1/truth", "aca"),
        ("aca/uav1/truth/state/extra", "aca"),
        ("other/uav1/truth/state", "aca"),
        ("aca/uav1/truth/state", "aca/run7"),
        ("aca/*/truth/state", "aca"),
        ("aca//truth/state", "aca"),
        ("aca", "aca"),
        ("", "aca"),
    ],
)
def test_parse_unknown_key_raises(bad_key, namespace):
    with pytest.raises(ValueError):
        parse_key(bad_key, namespace)


@pytest.mark.parametrize("vehicle", ["", "a/b", "*", "a b", "x$", "q?", "h#"])
def test_key_rejects_bad_vehicle(vehicle):
    with pytest.raises(ValueError, match="vehicle"):
        key("truth", vehicle)


def test_key_rejects_unknown_topic_and_bad_namespace():
    with pytest.raises(ValueError, match="unknown topic"):
        key("nope", "uav1")
    with pytest.raises(ValueError, match="namespace"):
        key("truth", "uav1", namespace="aca/")
    with pytest.raises(ValueError, match="parts"):
        key("truth", "uav1", service="sim")


def test_topic_with_trailing_parts():
    # The shape a future health topic will take: <ns>/<vehicle>/health/<service>.
    health = Topic("health", "health", VehicleState, parts=("service",))
    k = health.key("uav1", service="avoidance")
    assert k == "aca/uav1/health/avoidance"
    assert health.match(k.split("/")[2:]) == {"service": "avoidance"}
    assert health.match(["health"]) is None
    assert health.wildcard("aca") == "aca/*/health/*"
    with pytest.raises(ValueError, match="parts"):
        health.key("uav1")
    assert split_key("aca/uav1/estimation/tracks") == KeyParts(TOPICS["tracks"], "uav1", {})
