"""The implicit cooperative rule (Definition 7): antisymmetric, opposite sides under noise, closed loop, no effect
on non-cooperative tracks."""

import math

import msgspec
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from test_cli_inputs import assert_one_line, run_cli

from uav_aca.schemas import load_scenario
from uav_aca.schemas.scenario import Adsb
from uav_aca.services.avoidance import step as avoidance
from uav_aca.services.kernels.cooperative import DEFAULT_LEAN, cooperative_side
from uav_aca.services.kernels.decision import O_DEV, O_MODE, O_V, OUT, AVOID, avoid_tick, initial_state
from uav_aca.services.montecarlo import cooperative as campaign

RESERVE_M = 200.0


def scenario(a_position, a_velocity, b_position, b_velocity, cooperative=True):
    """Two equipped UAVs ``a`` and ``b`` flying their initial velocities (empty routes)."""
    return load_scenario(f"""
name = "pair"
duration_s = 100.0
dt_s = 0.1
[separation]
minimum_m = 150.0
lookahead_s = 60.0
[[vehicles]]
id = "a"
equipped = true
cooperative = {str(cooperative).lower()}
position = {list(a_position)}
velocity = {list(a_velocity)}
[[vehicles]]
id = "b"
equipped = true
cooperative = {str(cooperative).lower()}
position = {list(b_position)}
velocity = {list(b_velocity)}
""")


def change(sc, own, seen_velocity, lean):
    """The first tick's commanded velocity change of ``own`` against the other, seen at ``seen_velocity``."""
    other = "b" if own == "a" else "a"
    spec = {v.id: v for v in sc.vehicles}
    cfg = avoidance.AvoidanceConfig.from_scenario(sc, own)
    p_own, v_own = np.array(spec[own].position), np.array(spec[own].velocity)
    state_f, state_i = initial_state()
    out = np.empty(OUT)
    avoid_tick(0, 0, 0, 0, p_own, v_own, np.array([spec[other].position]), np.array([seen_velocity], float),
               np.array([RESERVE_M]), 1, -1, cfg.waypoints, len(cfg.route), cfg.kernel_params, state_f, state_i, out,
               np.array([lean]))
    assert out[O_MODE] == AVOID
    return out[O_V:O_V + 3] - v_own


# The noise that splits the paper's law: within side_hold_deg (5 degrees) of head-on each UAV passes right, beyond
# it on its minimum-deviation side. Head-on, 1.5 km apart, b 131 m to a's right (4.99 degrees: both pass right);
# each track of the other drifts 0.3 m/s south (ADS-B's velocity sigma is 0.5 m/s): a now sees 5.1 degrees and
# turns to its natural side, left (north), b sees 4.9 degrees and turns right (north): the same side.
HEAD_ON = scenario([0.0, 0.0, 1000.0], [40.0, 0.0, 0.0], [1500.0, -131.0, 1000.0], [-40.0, 0.0, 0.0])
HEAD_ON_SEEN = {"a": [-40.0, -0.3, 0.0], "b": [40.0, -0.3, 0.0]}
# Crossing at 90 degrees, 4.95 degrees off the line of sight, each track 0.28 m/s off across it.
CROSSING = scenario([0.0, 0.0, 1000.0], [40.0, 0.0, 0.0], [1096.0, -1304.0, 1000.0], [0.0, 40.0, 0.0])
CROSSING_SEEN = {"a": [-0.2, 39.8, 0.0], "b": [39.8, -0.2, 0.0]}


def test_noisy_head_on_noncooperative_sides_agree_and_cooperative_ones_are_opposite():
    a, b = (change(HEAD_ON, v, HEAD_ON_SEEN[v], 0.0) for v in "ab")
    assert a[1] > 1.0 and b[1] > 10.0  # both north: a's turn takes back part of b's (the finding)
    a, b = (change(HEAD_ON, v, HEAD_ON_SEEN[v], DEFAULT_LEAN) for v in "ab")
    assert a[1] < -10.0 and b[1] > 10.0  # a turns right (south), b turns right (north)
    assert abs(a[1] + b[1]) < 0.1 * abs(a[1])


def test_noisy_crossing_noncooperative_sides_agree_and_cooperative_ones_are_opposite():
    right_of_a = np.array([-1.0, -1.0, 0.0]) / math.sqrt(2.0)  # ~ (e_r x z) of a's line of sight to b
    a, b = (change(CROSSING, v, CROSSING_SEEN[v], 0.0) for v in "ab")
    assert a @ right_of_a < -1.0 and b @ right_of_a < -1.0  # a left, b right: the same side
    a, b = (change(CROSSING, v, CROSSING_SEEN[v], DEFAULT_LEAN) for v in "ab")
    assert a @ right_of_a > 5.0 and b @ right_of_a < -5.0  # each passes to its own right
    assert np.linalg.norm(a + b) < 0.1 * np.linalg.norm(a)


vec = st.tuples(*[st.floats(-1000.0, 1000.0, allow_nan=False)] * 3)


@settings(max_examples=200, deadline=None)
@given(r=vec, u=vec, reserve=st.floats(50.0, 400.0), lean=st.floats(1.5, 4.0))
def test_the_rule_is_antisymmetric_under_swapping_the_uavs(r, u, reserve, lean):
    r, u = np.array(r), np.array(u)
    if np.linalg.norm(r) <= reserve:
        return
    mine = np.array(cooperative_side(*r, *u, reserve, lean))
    theirs = np.array(cooperative_side(*-r, *-u, reserve, lean))
    np.testing.assert_allclose(theirs, -mine, rtol=0.0, atol=1e-9 * (1.0 + np.abs(mine).max()))


@settings(max_examples=300, deadline=None)
@given(range_m=st.floats(500.0, 8000.0), bearing=st.floats(-math.pi, math.pi), elevation=st.floats(-0.5, 0.5),
       beta=st.floats(0.0, 0.999), phase=st.floats(-math.pi, math.pi), speed=st.floats(10.0, 150.0),
       noise=st.tuples(*[st.floats(-1.0, 1.0)] * 6))
def test_noise_below_the_margin_never_puts_the_two_on_the_same_side(range_m, bearing, elevation, beta, phase, speed,
                                                                     noise):
    """In a conflict (u_d within the cone, beta < alpha), velocity errors of either view up to
    (lean - 1) |u| sin(alpha) / (1 + lean) leave both planes leaning right of the line of sight."""
    e = np.array([math.cos(elevation) * math.sin(bearing), math.cos(elevation) * math.cos(bearing),
                  math.sin(elevation)])
    r = range_m * e
    sin_a = RESERVE_M / range_m
    normal = np.array([e[1], -e[0], 0.0]) / math.hypot(e[0], e[1])  # e_r x z, normalised
    other = np.cross(e, normal)
    angle = beta * math.asin(sin_a)
    u = speed * (math.cos(angle) * e + math.sin(angle) * (math.cos(phase) * normal + math.sin(phase) * other))
    bound = 0.999 * (DEFAULT_LEAN - 1.0) * speed * sin_a / (1.0 + DEFAULT_LEAN)
    err_a, err_b = (bound * np.array(noise[i:i + 3]) / max(1.0, np.linalg.norm(noise[i:i + 3])) for i in (0, 3))
    mine = np.array(cooperative_side(*r, *(u + err_a), RESERVE_M, DEFAULT_LEAN))
    theirs = np.array(cooperative_side(*-r, *(-u + err_b), RESERVE_M, DEFAULT_LEAN))
    assert mine @ normal > 0.0 and theirs @ -normal > 0.0


def test_a_non_cooperative_track_gets_the_papers_law_bit_for_bit():
    sc = scenario([0.0, 0.0, 1000.0], [40.0, 0.0, 0.0], [4000.0, 30.0, 1010.0], [-38.0, 0.5, 0.0])
    cfg = avoidance.AvoidanceConfig.from_scenario(sc, "a")
    outs = []
    for lean in (None, np.zeros(1)):
        state_f, state_i = initial_state()
        out = np.empty(OUT)
        avoid_tick(0, 0, 0, 0, np.array(sc.vehicles[0].position), np.array(sc.vehicles[0].velocity),
                   np.array([sc.vehicles[1].position]), np.array([sc.vehicles[1].velocity]), np.array([RESERVE_M]), 1,
                   -1, cfg.waypoints, len(cfg.route), cfg.kernel_params, state_f, state_i, out, lean)
        outs.append(out)
    assert outs[0][O_DEV] > 1.0 and outs[0].tobytes() == outs[1].tobytes()
    assert avoidance.AvoidanceConfig.from_scenario(
        msgspec.structs.replace(sc, vehicles=[msgspec.structs.replace(sc.vehicles[0], cooperative=False),
                                              sc.vehicles[1]]), "a").cooperative_ids == []


def test_shipped_two_equipped_with_adsb_keeps_separation_and_both_share_the_deviation():
    """Both cooperative: separated, each deviates and less than it would alone (the other unequipped)."""
    shipped = load_scenario("deploy/scenarios/two_equipped.toml")
    assert all(v.cooperative for v in shipped.vehicles)
    pair = msgspec.structs.replace(shipped, duration_s=90.0, dt_s=0.1, sensors=Adsb())
    both = campaign.fly_one(pair)
    alone = campaign.fly_one(msgspec.structs.replace(pair, vehicles=[
        pair.vehicles[0], msgspec.structs.replace(pair.vehicles[1], equipped=False, cooperative=False, route=[])]))
    assert both["min_m"] >= campaign.SEPARATION_M and alone["min_m"] >= campaign.SEPARATION_M
    assert min(both["deviation_m"]) > 10.0 and alone["deviation_m"][1] == 0.0
    assert both["first_side"] == [1, 1] and alone["first_side"] == [1, 0]  # each first turns right
    assert max(both["deviation_m"]) < alone["deviation_m"][0]


def test_the_campaign_counts_induced_losses_against_the_unequipped_pair():
    def row(uneq_m, noncoop_m, coop_m, nmac=False, sides=(1, -1)):
        return {"class": "head-on", "unequipped": {"min_m": uneq_m, "nmac": True},
                "noncoop": {"min_m": noncoop_m, "nmac": nmac, "deviation_m": [10.0, 30.0], "first_side": list(sides)},
                "coop": {"min_m": coop_m, "nmac": False, "deviation_m": [20.0, 20.0], "first_side": [-1, -1]},
                "explicit": {"min_m": coop_m, "nmac": False, "deviation_m": [20.0, 20.0], "first_side": [-1, -1],
                             "bases": {"announced": 7, "no announcement": 1}}}

    s = campaign.summary([row(100.0, 120.0, 200.0, nmac=True), row(160.0, 140.0, 200.0, sides=(0, 1)),
                          row(50.0, 190.0, 149.0, sides=(1, 1))])
    assert s["unequipped"]["los"]["count"] == 2
    counts = {mode: tuple(s[mode][what]["count"] for what in ("los", "induced_los", "nmac")) for mode in campaign.MODES}
    assert counts == {"noncoop": (2, 1, 1), "coop": (1, 0, 0), "explicit": (1, 0, 0)}
    assert s["explicit"]["follower_ticks"] == {"announced": 21, "no announcement": 3}
    assert "follower_ticks" not in s["coop"]
    assert "b's ticks against a: announced 21, no announcement 3" in campaign.format_report(s)
    old = campaign.summary([{k: v for k, v in row(100.0, 120.0, 200.0).items() if k != "explicit"}])
    assert "explicit" not in old and "coop" in old  # rows of campaigns run before the explicit mode
    assert s["noncoop"]["mean_deviation_m"] == s["coop"]["mean_deviation_m"] == 20.0
    assert s["coop"]["los"]["wilson95"][0] < 1 / 3 < s["coop"]["los"]["wilson95"][1]
    assert s["noncoop"]["both_turned"] == 2 and s["noncoop"]["mutually_exclusive"]["count"] == 1  # (0, 1): one turned
    assert s["coop"]["both_turned"] == 3 and s["coop"]["mutually_exclusive"]["count"] == 3
    _, first = campaign.encounter(7, 0, "coop")
    assert first == campaign.encounter(7, 0, "coop")[1] and all(v.cooperative for v in first.vehicles)
    assert not any(v.coordinates for v in first.vehicles)
    assert all(v.coordinates for v in campaign.encounter(7, 0, "explicit")[1].vehicles)


def test_two_equipped_options_out_of_range_are_one_line_exit_2():
    for argv in (["--n", "0"], ["--workers", "0"], ["--velocity-std-mps", "nan"], ["--position-std-m", "inf"],
                 ["--position-std-m", "-1"]):
        rc, _, err = run_cli("two-equipped", *argv)
        assert_one_line(rc, err, 2, "aca two-equipped: invalid options")


def test_a_third_aircraft_joins_the_same_pair_unequipped_and_closes_on_a_within_the_spread():
    for i in range(40):
        kind, pair = campaign.encounter(3, i, "explicit")
        kind3, trio = campaign.encounter(3, i, "explicit", third=True)
        assert kind3 == kind and trio.vehicles[:2] == pair.vehicles
        a, c = trio.vehicles[0], trio.vehicles[2]
        assert c.id == "c" and not (c.equipped or c.cooperative or c.coordinates)
        u, r = np.subtract(c.velocity, a.velocity), np.subtract(c.position, a.position)
        t_cpa = -float(r @ u) / float(u @ u)
        assert abs(t_cpa - campaign.T_CPA_S) <= campaign.THIRD_SPREAD_S + 1e-9
        miss = r + t_cpa * u
        assert math.hypot(miss[0], miss[1]) < campaign.MISS_H_M + 1e-9 and abs(miss[2]) <= campaign.MISS_V_M
        heading_a, heading_c = (math.degrees(math.atan2(v[0], v[1])) for v in (a.velocity, c.velocity))
        assert abs((heading_c - heading_a + 180.0) % 360.0 - 180.0) >= 45.0 - 1e-9  # from a side or ahead


def test_separation_and_nmac_are_judged_over_every_pair_of_aircraft():
    t = np.arange(11.0)[:, None]
    a = np.zeros((11, 3)) + [0.0, 0.0, 1000.0]
    b = a + [400.0, 0.0, 0.0]
    c = b + [0.0, 300.0, 20.0] - t * [0.0, 30.0, 0.0]  # passes 20 m above b at t = 10: an NMAC with b only
    assert campaign._closest({"a": a, "b": b}) == (400.0, False, {"a-b": 400.0})
    min_m, nmac, pairs = campaign._closest({"a": a, "b": b, "c": c})
    assert min_m == 20.0 and nmac and pairs == {"a-b": 400.0, "a-c": math.hypot(400.0, 20.0), "b-c": 20.0}
    _, trio = campaign.encounter(3, 0, "noncoop", third=True)
    straight = campaign._unequipped_min_m(trio)
    assert straight[0] <= campaign._unequipped_min_m(msgspec.structs.replace(trio, vehicles=trio.vehicles[:2]))[0]
    s = campaign.summary([{"class": "head-on", "third": True, "unequipped": {"min_m": 90.0, "nmac": True},
                           **{m: {"min_m": 160.0, "nmac": False, "deviation_m": [5.0, 7.0], "first_side": None}
                              for m in campaign.MODES}}])
    assert s["third_aircraft"] == 1 and "both_turned" not in s["coop"]
    assert "1 with a third aircraft" in campaign.format_report(s)
