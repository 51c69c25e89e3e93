"""The pure service steps: conflict assessment, avoidance mode machine, sim."""

import math

import pytest

from uav_aca.schemas import (
    THREAT_CLEAR, THREAT_CONFLICT, THREAT_EMERGENCY, THREAT_PROXIMATE, Header, Track, Tracks, VehicleState,
    load_scenario,
)
from uav_aca.services.avoidance import step as avoidance
from uav_aca.services.conflict import step as conflict
from uav_aca.services.sim import step as sim

SCENARIO = load_scenario("""
name = "unit"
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
[[vehicles]]
id = "intruder"
position = [4000.0, 0.0, 1000.0]
velocity = [-40.0, 0.0, 0.0]
""")
CONFLICT = conflict.ConflictConfig.from_scenario(SCENARIO)
AVOID = avoidance.AvoidanceConfig.from_scenario(SCENARIO, "own")


def state(pos, vel, stamp_ns=0, vehicle="own"):
    return VehicleState(header=Header(stamp_ns=stamp_ns, seq=0, source="test"), vehicle=vehicle,
                        position=list(map(float, pos)), velocity=list(map(float, vel)),
                        speed_mps=math.hypot(*vel), heading_rad=0.0, flight_path_rad=0.0, roll_rad=0.0)


def tracks(*rows, stamp_ns=0, sigma_m=0.0):
    cov = [0.0] * 36
    cov[0] = cov[7] = cov[14] = sigma_m**2 / 3
    return Tracks(header=Header(stamp_ns=stamp_ns, seq=0, source="test"), vehicle="own",
                  tracks=[Track(track_id=f"t{k}", status="confirmed", position=list(map(float, p)),
                                velocity=list(map(float, v)), covariance=cov) for k, (p, v) in enumerate(rows)])


def assess(own, trk):
    return conflict.step(conflict.ConflictState(), own, trk, CONFLICT)[1]


def test_threat_levels():
    own = state([0, 0, 1000], [40, 0, 0])
    trk = tracks(
        ([4000, 0, 1000], [-40, 0, 0]),      # head-on: conflict
        ([4000, 160, 1000], [-40, 0, 0]),    # misses by 160 m: inside the 175 m reserve only
        ([4000, 2000, 1000], [-40, 0, 0]),   # far abeam: clear
        ([100, 0, 1000], [40, 0, 0]),        # 100 m ahead: inside the reserve
    )
    out = assess(own, trk)
    assert [a.threat_level for a in out.assessments] == [THREAT_CONFLICT, THREAT_PROXIMATE, THREAT_CLEAR,
                                                         THREAT_EMERGENCY]
    head_on = out.assessments[0]
    assert head_on.conflict and head_on.t_cpa_s == 50.0 and head_on.t_in_s == pytest.approx(48.125)
    assert head_on.reserve_m == pytest.approx(175.0) and head_on.range_m == 4000.0
    assert out.assessments[2].t_in_s is not None and not out.assessments[2].conflict
    assert "t_in_s" not in __import__("msgspec").json.encode(out.assessments[2]).decode()


def test_reserve_inflated_by_track_uncertainty():
    out = assess(state([0, 0, 1000], [40, 0, 0]), tracks(([4000, 0, 1000], [-40, 0, 0]), sigma_m=20.0))
    assert out.assessments[0].reserve_m == pytest.approx(175.0 + 2 * 20.0)  # k_sigma 2 by default


def run_avoidance(st, own, trk):
    return avoidance.step(st, own, trk, assess(own, trk), AVOID)


def test_nominal_flies_the_route():
    st, cmd = run_avoidance(avoidance.AvoidanceState(), state([0, 0, 1000], [40, 0, 0]), tracks())
    assert cmd.mode == "nominal" and cmd.velocity == [40.0, 0.0, 0.0] and cmd.roll_cmd_rad == 0.0
    assert cmd.deviation_mps == 0.0 and cmd.waypoint == [500.0, 0.0, 1000.0]


def test_head_on_avoids_to_the_right_with_a_right_bank():
    st, cmd = run_avoidance(avoidance.AvoidanceState(), state([0, 0, 1000], [40, 0, 0]),
                            tracks(([4000, 0, 1000], [-40, 0, 0])))
    assert cmd.mode == "avoid" and cmd.threat_track_id == "t0"
    assert cmd.velocity[1] < 0  # east-bound: right is south
    assert cmd.roll_cmd_rad > 0  # positive roll = right turn
    assert cmd.deviation_mps == pytest.approx(80 * 175 / 4000, rel=1e-9)
    assert st.side[1] < 0


def test_emergency_inside_reserve():
    # 100 m short of a standing intruder: the flyable escape, at V_max, leaving its altitude at the path
    # angle limit (20 deg) (the paper's V_max straight back would be a 22 s reversal through it).
    _, cmd = run_avoidance(avoidance.AvoidanceState(), state([0, 0, 1000], [40, 0, 0]),
                           tracks(([100, 0, 1000], [0, 0, 0])))
    assert cmd.mode == "emergency" and math.hypot(*cmd.velocity) == pytest.approx(60.0)
    assert abs(cmd.velocity[2]) == pytest.approx(60.0 * math.sin(math.radians(20.0)))


def _track_with_velocity_sigma(position, velocity, velocity_sigma_mps):
    cov = [0.0] * 36
    cov[21] = cov[28] = cov[35] = velocity_sigma_mps**2
    return Tracks(header=Header(stamp_ns=0, seq=0, source="test"), vehicle="own",
                  tracks=[Track(track_id="t0", status="confirmed", position=list(map(float, position)),
                                velocity=list(map(float, velocity)), covariance=cov)])


@pytest.mark.parametrize("velocity_sigma_mps, mode", [(1.0, "avoid"), (30.0, "emergency")])
def test_a_passed_reserve_is_held_when_the_opening_is_trusted(velocity_sigma_mps, mode):
    # 170 m behind (inside the 175 m reserve, below the 205 m floor, beyond S = 150 m), flying away at 20 m/s: the
    # route's 40 m/s east opens at 60 m/s. Known to 1 m/s along the line of sight (a Doppler track), that is 60
    # sigmas: the reserve is held (the route flown, the mode kept on avoid); to 30 m/s, 2 sigmas, short of
    # passed_sigmas = 3: the escape, V_max straight away.
    own = state([0, 0, 1000], [40, 0, 0])
    trk = _track_with_velocity_sigma([-170, 0, 1000], [-20, 0, 0], velocity_sigma_mps)
    st, cmd = run_avoidance(avoidance.AvoidanceState(), own, trk)
    assert cmd.mode == mode
    assert cmd.velocity == pytest.approx([40.0, 0.0, 0.0] if mode == "avoid" else [60.0, 0.0, 0.0])
    assert st.threat == "t0"


@pytest.mark.parametrize("height_m, climb", [(0.0, 1.0), (20.0, -1.0), (-20.0, 1.0)])
def test_inside_the_protected_sphere_a_passed_track_is_left_by_the_vertical_break(height_m, climb):
    # The same opening track, known to 1 m/s, 100 m behind (inside S): the route's heading and speed at the 20 deg
    # path-angle limit away from its altitude (a climb from one level with the UAV), the mode avoid; known to
    # 30 m/s only: the escape.
    own = state([0, 0, 1000], [40, 0, 0])
    st, cmd = run_avoidance(avoidance.AvoidanceState(), own,
                            _track_with_velocity_sigma([-100, 0, 1000 + height_m], [-20, 0, 0], 1.0))
    g = math.radians(20.0)
    assert cmd.mode == "avoid" and st.threat == "t0"
    assert cmd.velocity == pytest.approx([40.0 * math.cos(g), 0.0, climb * 40.0 * math.sin(g)])
    _, cmd = run_avoidance(avoidance.AvoidanceState(), own,
                           _track_with_velocity_sigma([-100, 0, 1000 + height_m], [-20, 0, 0], 30.0))
    assert cmd.mode == "emergency"


def test_a_vertical_break_that_would_close_is_not_flown():
    # 100 m behind and 5 m above, following at 36 m/s: the route's level 40 m/s opens by 4.0 m/s (3 sigmas are
    # 3 m/s); the 20 deg descent away from it gives up 2.4 m/s of the along-track speed for 13.7 m/s down, which
    # opens by only 2.3 m/s here: the route is flown.
    own = state([0, 0, 1000], [40, 0, 0])
    st, cmd = run_avoidance(avoidance.AvoidanceState(), own,
                            _track_with_velocity_sigma([-100, 0, 1005], [36, 0, 0], 1.0))
    assert cmd.mode == "avoid" and cmd.velocity == pytest.approx([40.0, 0.0, 0.0])


def test_hysteresis_then_return_then_nominal():
    st = avoidance.AvoidanceState(mode="avoid", last_stamp_ns=0, leg_start=[0.0, 0.0, 1000.0])
    own_off = state([1000, -100, 1000], [40, 0, 0], stamp_ns=100_000_000)
    st, cmd = run_avoidance(st, own_off, tracks())
    assert cmd.mode == "avoid" and st.clear_s == pytest.approx(0.1)  # clear, but not for hold_s yet
    t = 100_000_000
    while cmd.mode == "avoid":
        t += 100_000_000
        st, cmd = run_avoidance(st, state([1000, -100, 1000], [40, 0, 0], stamp_ns=t), tracks())
    assert cmd.mode == "return" and t == pytest.approx(2.0e9, abs=1.5e8)
    assert cmd.velocity[1] > 0  # back toward the route (north)
    st, cmd = run_avoidance(st, state([1100, 0.0, 1000], [40, 0, 0], stamp_ns=t + 100_000_000), tracks())
    assert cmd.mode == "nominal"


def test_hysteresis_keeps_avoiding_inside_the_inflated_reserve():
    # Desired velocity misses by 180 m: clear of the 175 m reserve, inside 175 * 1.1 = 192.5 m.
    own = state([0, 0, 1000], [40, 0, 0], stamp_ns=100_000_000)
    trk = tracks(([4000, 180, 1000], [-40, 0, 0]))
    _, fresh = run_avoidance(avoidance.AvoidanceState(), own, trk)
    _, held = run_avoidance(avoidance.AvoidanceState(mode="avoid", last_stamp_ns=0), own, trk)
    assert fresh.mode == "nominal" and held.mode == "avoid" and held.deviation_mps > 0


def test_commands_respect_limits():
    st = avoidance.AvoidanceState()
    _, cmd = run_avoidance(st, state([0, 0, 1000], [0, 40, 0]), tracks(([100, 0, 1000], [0, 0, 0])))
    assert abs(cmd.roll_cmd_rad) <= AVOID.roll_max_rad * AVOID.dt_s + 1e-12  # rate limit from level
    assert abs(cmd.pitch_rate_cmd_radps) <= AVOID.pitch_rate_max_radps
    assert AVOID.speed_min_mps <= cmd.speed_cmd_mps <= AVOID.speed_max_mps


def test_sim_straight_and_answering():
    cfg = sim.SimConfig.from_scenario(SCENARIO)
    st, truths = sim.init(SCENARIO, cfg)
    assert [t.vehicle for t in truths] == ["own", "intruder"] and truths[0].header.stamp_ns == 0
    st, truths = sim.step(st, {}, cfg)
    assert truths[1].position == [3996.0, 0.0, 1000.0] and truths[1].header.stamp_ns == 100_000_000
    assert truths[0].position == pytest.approx([4.0, 0.0, 1000.0])


def test_a_second_track_the_single_turn_would_meet_is_cleared_too():
    from uav_aca.services.kernels.geometry import in_collision_cone

    own = state([0, 0, 1000], [40, 0, 0])
    # Head-on, and a second intruder 300 m to the right: the single turn right for the first meets the second.
    trk = tracks(([4000, 0, 1000], [-40, 0, 0]), ([4000, -300, 1000], [-40, 0, 0]))
    _, single = run_avoidance(avoidance.AvoidanceState(), own, tracks(([4000, 0, 1000], [-40, 0, 0])))
    assert in_collision_cone(own.position, single.velocity, [4000, -300, 1000], [-40, 0, 0], 175.0)[0]
    _, cmd = run_avoidance(avoidance.AvoidanceState(), own, trk)
    assert cmd.mode == "avoid" and cmd.threat_track_id == "t0"
    for t in trk.tracks:
        assert not in_collision_cone(own.position, cmd.velocity, t.position, t.velocity, 175.0 * (1 - 1e-9))[0]
    assert cmd.deviation_mps >= single.deviation_mps
