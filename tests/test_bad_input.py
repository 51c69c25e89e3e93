"""Whatever plausible input arrives, the avoidance step commands finite values within the limits."""

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from uav_aca.schemas import Assessment, ConflictAssessment, Header, Track, Tracks, VehicleState, first_invalid, load_scenario
from uav_aca.schemas.validate import BOUNDS
from uav_aca.services.avoidance import step as avoidance

SCENARIO = load_scenario("""
name = "fuzz"
duration_s = 100.0
dt_s = 0.1
[separation]
minimum_m = 150.0
lookahead_s = 60.0
[[vehicles]]
id = "own"
equipped = true
position = [0.0, 0.0, 1000.0]
velocity = [40.0, 0.0, 0.0]
route = [[8000.0, 0.0, 1000.0]]
""")
CONFIG = avoidance.AvoidanceConfig.from_scenario(SCENARIO, "own")

dist = st.floats(-1e8, 1e8, allow_nan=False)
near = st.floats(-5e3, 5e3, allow_nan=False)
speed = st.floats(-1e4, 1e4, allow_nan=False)
slow = st.floats(-80, 80, allow_nan=False)
vec = lambda s: st.lists(s, min_size=3, max_size=3)
angle = st.floats(-1e3, 1e3, allow_nan=False)


@st.composite
def inputs(draw):
    stamp = draw(st.integers(0, 10**12))
    header = Header(stamp_ns=stamp, seq=0, source="fuzz")
    scale = draw(st.sampled_from([(near, slow), (dist, speed)]))
    own = VehicleState(header=header, vehicle="own", position=draw(vec(scale[0])), velocity=draw(vec(scale[1])),
                       speed_mps=draw(st.floats(0, 1e4)), heading_rad=draw(angle), flight_path_rad=draw(angle),
                       roll_rad=draw(angle), equipped=True)
    n = draw(st.integers(0, 4))
    tracks = [Track(track_id=f"T{k}", status="confirmed", position=draw(vec(scale[0])),
                    velocity=draw(vec(scale[1])), covariance=[0.0] * 36) for k in range(n)]
    assessments = [Assessment(track_id=f"T{k}", conflict=draw(st.booleans()), t_cpa_s=0.0, d_cpa_m=0.0,
                              threat_level=draw(st.integers(0, 3)), reserve_m=draw(st.floats(1.0, 1e4)))
                   for k in range(n)]
    return own, Tracks(header=header, vehicle="own", tracks=tracks), \
        ConflictAssessment(header=header, vehicle="own", assessments=assessments)


@st.composite
def states(draw):
    return avoidance.AvoidanceState(
        mode=draw(st.sampled_from(["nominal", "avoid", "emergency", "return"])),
        roll_cmd_rad=draw(st.floats(-1.0, 1.0)), clear_s=draw(st.floats(0, 10)),
        last_stamp_ns=draw(st.sampled_from([-1, 0])))


@settings(max_examples=400, deadline=None)
@given(states(), inputs())
def test_avoidance_command_is_always_finite_and_within_limits(state, msgs):
    own, tracks, assessment = msgs
    for m in msgs:
        assert first_invalid(m) is None  # what the node lets through
    _, cmd = avoidance.step(state, own, tracks, assessment, CONFIG)
    numbers = [*cmd.velocity, cmd.roll_cmd_rad, cmd.pitch_rate_cmd_radps, cmd.speed_cmd_mps, cmd.deviation_mps,
               *cmd.waypoint]
    assert all(math.isfinite(x) for x in numbers), cmd
    assert abs(cmd.roll_cmd_rad) <= CONFIG.roll_max_rad + 1e-12
    assert abs(cmd.pitch_rate_cmd_radps) <= CONFIG.pitch_rate_max_radps + 1e-12
    assert CONFIG.speed_min_mps <= cmd.speed_cmd_mps <= CONFIG.speed_max_mps
    assert cmd.mode in ("nominal", "avoid", "emergency", "return")


anything = st.one_of(st.floats(), st.sampled_from([math.nan, math.inf, -math.inf, 1e300, BOUNDS["m"], BOUNDS["mps"],
                                                   math.nextafter(BOUNDS["m"], math.inf), -BOUNDS["rad"] * 2]))


@settings(max_examples=400, deadline=None)
@given(st.lists(anything, min_size=48, max_size=48), st.integers(0, 3))
def test_first_invalid_names_a_field_exactly_when_one_is_implausible(values, n_tracks):
    """The fast check and the walk that names the field agree: same verdict, and that the walk finds it."""
    header = Header(stamp_ns=0, seq=0, source="fuzz")
    own = VehicleState(header=header, vehicle="own", position=values[0:3], velocity=values[3:6], speed_mps=values[6],
                       heading_rad=values[7], flight_path_rad=values[8], roll_rad=values[9], equipped=True)
    tracks = Tracks(header=header, vehicle="own", tracks=[
        Track(track_id=f"T{k}", status="confirmed", position=values[10:13], velocity=values[13:16],
              covariance=values[12:48]) for k in range(n_tracks)])
    for msg, numbers, limits in (
            (own, values[0:10], [BOUNDS["m"]] * 3 + [BOUNDS["mps"]] * 4 + [BOUNDS["rad"]] * 3),
            (tracks, values[10:48] if n_tracks else [],
             [BOUNDS["m"]] * 3 + [BOUNDS["mps"]] * 3 + [1.8e308] * 32)):
        implausible = any(not (math.isfinite(v) and abs(v) <= lim) for v, lim in zip(numbers, limits))
        reason = first_invalid(msg)
        assert (reason is not None) == implausible, (reason, numbers)
