"""The perception step and the scenario's [sensors] section."""

import math
import zlib

import msgspec
import numpy as np
import pytest

from uav_aca.schemas import Adsb, Header, Perfect, Radar, ScenarioError, VehicleState, load_scenario
from uav_aca.services.kernels.sensors import radar_apply, radar_draws, radar_scan
from uav_aca.services.perception.step import PerceptionConfig, PerceptionState, address, step

BASE = """
name = "perception"
duration_s = 100.0
dt_s = 0.05
seed = 11
[separation]
minimum_m = 150.0
lookahead_s = 60.0
[[vehicles]]
id = "east"
position = [3000.0, 0.0, 1000.0]
velocity = [-40.0, 0.0, 0.0]
[[vehicles]]
id = "own"
equipped = true
position = [0.0, 0.0, 1000.0]
velocity = [0.0, 40.0, 0.0]
[[vehicles]]
id = "north"
position = [0.0, 4000.0, 1050.0]
velocity = [0.0, -40.0, 0.0]
"""
DT_NS = 50_000_000
POSITIONS = {"east": [3000.0, 0.0, 1000.0], "own": [0.0, 0.0, 1000.0], "north": [0.0, 4000.0, 1050.0]}
VELOCITIES = {"east": [-40.0, 0.0, 0.0], "own": [0.0, 40.0, 0.0], "north": [0.0, -40.0, 0.0]}


def scenario(sensors: str = "", seed: int = 11):
    return load_scenario(BASE.replace("seed = 11", f"seed = {seed}") + sensors)


def truth(vid, position, velocity, stamp_ns=0):
    ve, vn, vu = velocity
    return VehicleState(
        header=Header(stamp_ns=stamp_ns, seq=0, source="sim"), vehicle=vid, position=list(position),
        velocity=list(velocity), speed_mps=math.sqrt(ve * ve + vn * vn + vu * vu),
        heading_rad=math.atan2(ve, vn), flight_path_rad=math.atan2(vu, math.hypot(ve, vn)), roll_rad=0.0,
    )


def truths(stamp_ns=0, positions=POSITIONS, velocities=VELOCITIES):
    return [truth(v, positions[v], velocities[v], stamp_ns) for v in ("east", "own", "north")]


RADAR = "[sensors]\nkind = \"radar\"\nfalse_alarms_per_scan = 2.0\nfov_azimuth_deg = 100.0\n"
ADSB = "[sensors]\nkind = \"adsb\"\n"


def run(config, stamps_truths, state=None):
    state = state or PerceptionState()
    out = []
    for ts in stamps_truths:
        state, det = step(state, ts, config)
        out.append(det)
    return state, out


# --------------------------------------------------------------------------
# Scenario section
# --------------------------------------------------------------------------
def test_sensors_default_and_decoding():
    assert scenario().sensors == Perfect()
    radar = scenario("[sensors]\nkind = \"radar\"\np_detect = 0.8\nperiod_s = 0.2\n").sensors
    assert radar == Radar(p_detect=0.8, period_s=0.2)
    assert (radar.range_std_m, radar.azimuth_std_deg, radar.fov_azimuth_deg, radar.max_range_m) == (
        15.0, 0.3, 110.0, 8000.0)
    assert scenario(ADSB).sensors == Adsb()
    assert (Adsb().position_std_m, Adsb().period_s, Adsb().max_range_m) == (10.0, 1.0, 20000.0)


@pytest.mark.parametrize(
    "section, needle",
    [
        ("kind = \"radar\"\nrange_sd_m = 3.0\n", "range_sd_m"),
        ("kind = \"radar\"\np_detect = 1.5\n", r"\$\.sensors\.p_detect"),
        ("kind = \"radar\"\nfov_azimuth_deg = 190.0\n", r"\$\.sensors\.fov_azimuth_deg"),
        ("kind = \"adsb\"\nperiod_s = 0.0\n", r"\$\.sensors\.period_s"),
        ("kind = \"adsb\"\nmax_range_m = inf\n", "max_range_m"),
        ("kind = \"lidar\"\n", "lidar"),
    ],
)
def test_sensors_errors_name_the_field(section, needle):
    with pytest.raises(ScenarioError, match=needle):
        scenario("[sensors]\n" + section)


def test_config_from_scenario_in_si():
    cfg = PerceptionConfig.from_scenario(scenario(RADAR), "own")
    assert (cfg.sensor, cfg.vehicles, cfg.seed, cfg.dt_ns, cfg.period_ns) == (
        "radar", ["east", "own", "north"], 11, DT_NS, 100_000_000)
    assert cfg.fov_azimuth_rad == math.radians(100.0)
    assert cfg.azimuth_std_rad == math.radians(0.3)
    assert cfg.false_alarms_per_scan == 2.0
    assert PerceptionConfig.from_scenario(scenario(ADSB), "own").period_ns == 1_000_000_000
    assert PerceptionConfig.from_scenario(scenario(), "own").sensor == "perfect"
    with pytest.raises(ValueError, match="ghost"):
        PerceptionConfig.from_scenario(scenario(), "ghost")


# --------------------------------------------------------------------------
# Perfect sensor
# --------------------------------------------------------------------------
def test_perfect_reproduces_truth_exactly():
    cfg = PerceptionConfig.from_scenario(scenario(), "own")
    pos = dict(POSITIONS, east=[0.1 + 0.2, -1e-300, 1234.5678901234567])
    state, (a, b) = run(cfg, [truths(0, pos), truths(DT_NS, pos)])
    assert (a.header.stamp_ns, a.header.seq, a.header.source, b.header.seq) == (0, 0, "perception", 1)
    assert a.vehicle == "own" and a.scan and b.scan
    assert a.observer_position == POSITIONS["own"] and a.observer_velocity == VELOCITIES["own"]
    assert [d.target_id for d in a.detections] == ["east", "north"]  # scenario order, own excluded
    for d in a.detections:
        assert d.sensor == "perfect"
        assert d.position == pos[d.target_id] and d.velocity == VELOCITIES[d.target_id]
    encoded = msgspec.json.decode(msgspec.json.encode(a))
    assert set(encoded["detections"][0]) == {"sensor", "target_id", "position", "velocity"}
    assert state == PerceptionState(seq=2, rejected=0, last_stamp_ns=DT_NS)


# --------------------------------------------------------------------------
# Radar and ADS-B through the step
# --------------------------------------------------------------------------
def test_radar_scans_every_other_tick():
    cfg = PerceptionConfig.from_scenario(scenario(RADAR), "own")
    _, out = run(cfg, [truths(k * DT_NS) for k in range(10)])
    assert [d.scan for d in out] == [True, False] * 5
    assert [d.header.stamp_ns for d in out] == [k * DT_NS for k in range(10)]
    assert [d.header.seq for d in out] == list(range(10))
    for d in out:
        assert d.observer_position == POSITIONS["own"]
        if not d.scan:
            assert d.detections == []
    scans = [d for d in out if d.scan]
    # Own heading north, fov 100 deg: "north" (4 km ahead) is in view, "east" (90 deg off) is too; at
    # p_detect 0.95 both are seen on most scans, anonymously, near their true ranges.
    for d in scans:
        assert all(x.sensor == "radar" and x.target_id is msgspec.UNSET for x in d.detections)
        assert all(x.range_std_m == 15.0 and x.angle_std_rad == math.radians(0.3) for x in d.detections)
        ranges = [x.range_m for x in d.detections]
        assert ranges == sorted(ranges)
    near = lambda d, r: any(abs(x.range_m - r) < 100 for x in d.detections)  # noqa: E731
    assert sum(near(d, math.hypot(4000.0, 50.0)) for d in scans) >= 3
    assert sum(near(d, 3000.0) for d in scans) >= 3


def test_radar_step_uses_the_documented_address():
    cfg = PerceptionConfig.from_scenario(scenario(RADAR), "own")
    stamp = 40 * DT_NS
    _, (det,) = run(cfg, [truths(stamp)])
    assert address(cfg, stamp) == (11, 0, 40, zlib.crc32(b"own"))
    scan = radar_scan(POSITIONS["own"], 0.0, np.array([POSITIONS["east"], POSITIONS["north"]]),
                      (11, 0, 40, zlib.crc32(b"own")),
                      range_std_m=15.0, azimuth_std_rad=math.radians(0.3), elevation_std_rad=math.radians(0.3),
                      fov_azimuth_rad=math.radians(100.0), fov_elevation_rad=math.radians(30.0),
                      max_range_m=8000.0, p_detect=0.95, false_alarms_per_scan=2.0)
    assert [x.range_m for x in det.detections] == sorted(scan.range_m.tolist())


def detections_bytes(det):
    return msgspec.json.encode(det.detections)


def test_radar_step_is_deterministic_and_seeded_by_seed_vehicle_tick():
    cfg = PerceptionConfig.from_scenario(scenario(RADAR), "own")
    a = step(PerceptionState(), truths(0), cfg)
    b = step(PerceptionState(), truths(0), cfg)
    assert msgspec.json.encode(a[1]) == msgspec.json.encode(b[1]) and a[0] == b[0]
    # Another tick, same geometry: other draws.
    later = step(PerceptionState(), truths(2 * DT_NS), cfg)[1]
    assert detections_bytes(later) != detections_bytes(a[1])
    # Another seed: other draws.
    other_seed = PerceptionConfig.from_scenario(scenario(RADAR, seed=12), "own")
    assert detections_bytes(step(PerceptionState(), truths(0), other_seed)[1]) != detections_bytes(a[1])
    # Another observer seeing the very same geometry (ids swapped): other draws.
    swapped = {"east": POSITIONS["east"], "north": POSITIONS["own"], "own": POSITIONS["north"]}
    swapped_v = {"east": VELOCITIES["east"], "north": VELOCITIES["own"], "own": VELOCITIES["north"]}
    north_cfg = PerceptionConfig.from_scenario(scenario(RADAR), "north")
    seen_by_north = step(PerceptionState(), truths(0, swapped, swapped_v), north_cfg)[1]
    assert seen_by_north.observer_position == a[1].observer_position
    assert detections_bytes(seen_by_north) != detections_bytes(a[1])
    # ... and identical draws when the key is the same (ids unchanged): the geometry alone decides.
    assert detections_bytes(step(PerceptionState(), truths(0), cfg)[1]) == detections_bytes(a[1])


def test_adsb_period_and_range():
    far = dict(POSITIONS, east=[25_000.0, 0.0, 1000.0], north=[0.0, 15_000.0, 1000.0])
    cfg = PerceptionConfig.from_scenario(scenario(ADSB), "own")
    _, out = run(cfg, [truths(k * DT_NS, far) for k in range(45)])
    assert [k for k, d in enumerate(out) if d.scan] == [0, 20, 40]
    for k, d in enumerate(out):
        if d.scan:
            (rep,) = d.detections  # east at 25 km is beyond the 20 km range
            assert (rep.sensor, rep.target_id, rep.position_std_m, rep.velocity_std_mps) == (
                "adsb", "north", 10.0, 0.5)
            assert math.dist(rep.position, far["north"]) < 60.0
            assert math.dist(rep.velocity, VELOCITIES["north"]) < 3.0
            assert rep.position != far["north"]
        else:
            assert d.detections == []
    assert out[0].detections[0].position != out[20].detections[0].position


# --------------------------------------------------------------------------
# Bad input
# --------------------------------------------------------------------------
def _no_nan(det) -> bool:
    text = msgspec.json.encode(det)
    return b"null" not in text and b"NaN" not in text and b"Infinity" not in text


@pytest.mark.parametrize("sensors", ["", RADAR, ADSB])
def test_bad_truths_are_skipped_and_counted(sensors):
    cfg = PerceptionConfig.from_scenario(scenario(sensors + ("p_detect = 1.0\n" if sensors == RADAR else "")),
                                         "own")
    ts = truths(0)
    bad = [
        truth("east", [math.nan, 0.0, 1000.0], VELOCITIES["east"]),       # non-finite
        truth("east", POSITIONS["east"], [math.inf, 0.0, 0.0]),           # non-finite
        truth("north", POSITIONS["north"], VELOCITIES["north"], 7),       # stamp mismatch
        truth("ghost", [1.0, 1.0, 1.0], [0.0, 0.0, 0.0]),                 # not in the scenario
        truth("own", POSITIONS["own"], VELOCITIES["own"]),                # duplicate
        msgspec.structs.replace(ts[0], position=[1.0, 2.0]),              # malformed
    ]
    state, det = step(PerceptionState(rejected=3), [bad[0], bad[1], ts[1], bad[2], ts[2], *bad[3:]], cfg)
    assert state.rejected == 3 + 6
    assert det.scan and _no_nan(det) and det.header.stamp_ns == 0
    if sensors != RADAR:  # identified: only north, east's truths were all bad
        assert [d.target_id for d in det.detections] == ["north"]
    else:  # anonymous: north (4000.3 m ahead) is among the detections, seen at p_detect 1
        assert any(abs(d.range_m - math.hypot(4000.0, 50.0)) < 100.0 for d in det.detections)


def test_bad_own_truth_gives_an_empty_frame_at_the_tick_stamp():
    cfg = PerceptionConfig.from_scenario(scenario(RADAR), "own")
    ts = truths(4 * DT_NS)
    ts[1] = msgspec.structs.replace(ts[1], heading_rad=math.nan)
    state, det = step(PerceptionState(seq=4), ts, cfg)
    assert (det.header.stamp_ns, det.header.seq, det.scan, det.detections) == (4 * DT_NS, 4, False, [])
    assert det.observer_position is msgspec.UNSET and det.observer_velocity is msgspec.UNSET
    assert state.rejected == 1 and _no_nan(det)
    # No own truth at all (nor any truth): the stamp continues from the previous output.
    state, det = step(state, [truths(5 * DT_NS)[0]], cfg)
    assert (det.header.stamp_ns, det.scan, state.rejected) == (5 * DT_NS, False, 1)
    state, det = step(state, [truths(5 * DT_NS)[2]], cfg)  # a stale stamp (the tick is now 6)
    assert (det.header.stamp_ns, det.scan, state.rejected) == (6 * DT_NS, False, 2)
    state, det = step(state, [], cfg)
    assert (det.header.stamp_ns, det.header.seq, state.rejected) == (7 * DT_NS, 7, 2)
    _, first = step(PerceptionState(), [], cfg)
    assert first.header.stamp_ns == 0
    # A negative stamp cannot seed the generator: the truth is rejected, nothing crashes.
    state, det = step(PerceptionState(), truths(-DT_NS), cfg)
    assert (state.rejected, det.header.stamp_ns, det.scan) == (3, 0, False)


def test_far_truths_do_not_overflow_into_nan():
    huge = dict(POSITIONS, east=[1.7e308, -1.7e308, 1.7e308])
    for sensors in (RADAR, ADSB):
        cfg = PerceptionConfig.from_scenario(scenario(sensors), "own")
        _, det = step(PerceptionState(), truths(0, huge), cfg)
        assert _no_nan(det)
        assert all(d.target_id != "east" for d in det.detections)


def test_radar_step_publishes_exactly_what_draws_and_apply_compute():
    """What a compiled campaign computes with the two kernels is what the service publishes, in order."""
    cfg = PerceptionConfig.from_scenario(scenario(RADAR + "p_detect = 0.8\n"), "own")
    for k in range(0, 40, 2):
        _, det = step(PerceptionState(), truths(k * DT_NS), cfg)
        targets = np.array([POSITIONS["east"], POSITIONS["north"]])
        draws = radar_draws(address(cfg, k * DT_NS), 2, cfg.sensor_params)
        size = 2 + draws.false_alarms.shape[0]
        out = np.empty(size), np.empty(size), np.empty(size), np.empty(size, dtype=np.int64)
        count = radar_apply(np.array(POSITIONS["own"]), 0.0, targets, *draws, cfg.sensor_params, *out)
        assert [(d.range_m, d.azimuth_rad, d.elevation_rad) for d in det.detections] == list(
            zip(out[0][:count].tolist(), out[1][:count].tolist(), out[2][:count].tolist()))


def test_bad_sensor_parameters_fail_at_construction():
    common = dict(vehicle="own", vehicles=["own", "east"], seed=1, dt_ns=DT_NS, period_ns=DT_NS)
    with pytest.raises(ValueError, match="p_detect"):
        PerceptionConfig(**common, sensor="radar", p_detect=1.5)
    with pytest.raises(ValueError, match="velocity_std_mps"):
        PerceptionConfig(**common, sensor="adsb", velocity_std_mps=-1.0)
    assert PerceptionConfig(**common, sensor="perfect", p_detect=1.5).sensor == "perfect"  # unused fields


def test_a_doppler_radar_adds_the_range_rate_and_changes_nothing_else():
    plain = PerceptionConfig.from_scenario(scenario(RADAR), "own")
    doppler = PerceptionConfig.from_scenario(scenario(RADAR + "range_rate_std_mps = 0.5\n"), "own")
    assert plain.range_rate_std_mps is None and doppler.range_rate_std_mps == 0.5
    _, out_plain = run(plain, [truths(k * DT_NS) for k in range(10)])
    _, out_doppler = run(doppler, [truths(k * DT_NS) for k in range(10)])
    seen = 0
    for a, b in zip(out_plain, out_doppler):
        assert [(x.range_m, x.azimuth_rad, x.elevation_rad) for x in a.detections] == \
            [(x.range_m, x.azimuth_rad, x.elevation_rad) for x in b.detections]
        assert all(x.range_rate_mps is msgspec.UNSET for x in a.detections)
        for x in b.detections:
            assert x.range_rate_std_mps == 0.5
            if abs(x.range_m - 3000.0) < 100:  # "east", 3 km abeam, flying west at 40 m/s: closing at 40 m/s
                assert abs(x.range_rate_mps + 40.0) < 2.5
                seen += 1
            elif abs(x.range_m - math.hypot(4000.0, 50.0)) < 100:  # "north", head-on: 80 m/s
                assert abs(x.range_rate_mps + 80.0 * 4000.0 / math.hypot(4000.0, 50.0)) < 2.5
                seen += 1
            else:
                assert abs(x.range_rate_mps) <= 250.0  # a false alarm
    assert seen >= 6
    with pytest.raises(ValueError, match="range_rate_std_mps"):
        msgspec.structs.replace(doppler, range_rate_std_mps=math.nan)
