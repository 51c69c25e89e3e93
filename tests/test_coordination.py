"""The explicit coordination (services/avoidance/coordination.py): the follower's own side kept where it agrees,
the complement taken where it does not, fallback to the implicit rule, forged and stale announcements rejected,
and a forged side never flies into a conflict."""

import math

import msgspec
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from uav_aca.schemas import Header, Track, Tracks, VehicleState, key, load_scenario
from uav_aca.services.avoidance import coordination, step as avoidance
from uav_aca.services.conflict import step as conflict
from uav_aca.services.graph import Slot, make_core
from uav_aca.services.kernels.cooperative import DEFAULT_LEAN
from uav_aca.services.kernels.decision import AVOID, O_MODE, O_V, OUT, avoid_tick, initial_state
from uav_aca.services.kernels.geometry import INF, detect_row
from uav_aca.services.runtime.bus import MemoryBus
from uav_aca.services.runtime.node import Node, stale_reason, unawaited_reason, wrong_source_reason

DT_NS = 100_000_000
PAIR = load_scenario("""
name = "pair"
duration_s = 100.0
dt_s = 0.1
[separation]
minimum_m = 150.0
lookahead_s = 60.0
[[vehicles]]
id = "a"
equipped = true
cooperative = true
coordinates = true
position = [0.0, 0.0, 1000.0]
velocity = [40.0, 0.0, 0.0]
[[vehicles]]
id = "b"
equipped = true
cooperative = true
coordinates = true
position = [1500.0, -50.0, 1000.0]
velocity = [-40.0, 0.0, 0.0]
""")
SPEC = {v.id: v for v in PAIR.vehicles}
CONFLICT = conflict.ConflictConfig.from_scenario(PAIR)
CONFIG = {v: avoidance.AvoidanceConfig.from_scenario(PAIR, v) for v in "ab"}
IMPLICIT_B = msgspec.structs.replace(CONFIG["b"], coordinates=False)
# a sees b climbing at 5 m/s: its plane tilts ~13 degrees out of the horizontal, b's (exact view) does not.
SEEN = {"a": [-40.0, 0.0, 5.0], "b": [40.0, 0.0, 0.0]}


def own(vehicle, stamp_ns):
    s = SPEC[vehicle]
    return VehicleState(header=Header(stamp_ns=stamp_ns, seq=0, source="sim"), vehicle=vehicle,
                        position=list(s.position), velocity=list(s.velocity), speed_mps=40.0, heading_rad=0.0,
                        flight_path_rad=0.0, roll_rad=0.0)


def tracks_of(vehicle, stamp_ns):
    other = "b" if vehicle == "a" else "a"
    return Tracks(header=Header(stamp_ns=stamp_ns, seq=0, source="estimation"), vehicle=vehicle,
                  tracks=[Track(track_id=other, status="confirmed", position=list(SPEC[other].position),
                                velocity=SEEN[vehicle], covariance=[0.0] * 36)])


def tick(vehicle, stamp_ns, config=None, announcements={}):
    """``vehicle``'s first tick at ``stamp_ns``: its state, command and announcement."""
    config = config or CONFIG[vehicle]
    me, trk = own(vehicle, stamp_ns), tracks_of(vehicle, stamp_ns)
    assessment = conflict.step(conflict.ConflictState(), me, trk, CONFLICT)[1]
    state, command = avoidance.step(avoidance.AvoidanceState(), me, trk, assessment, config,
                                    announcements=announcements)
    assert command.mode == "avoid"
    return state, command, avoidance.announce(state, command, me, trk, config)


def side(vehicle, command):
    """The side ``vehicle`` flies against the other (what it would announce): the unit normal part, to its line of
    sight, of the relative velocity it commands."""
    return np.array(coordination.announcement(own(vehicle, 0), tracks_of(vehicle, 0).tracks[0], command.velocity,
                                              "lead", 0).side)


def angle_deg(u, v):
    return math.degrees(math.acos(max(-1.0, min(1.0, float(u @ v)))))


def same_command(command, other):
    return msgspec.structs.replace(command, header=other.header, answers_crc32=other.answers_crc32) == other


def test_the_follower_keeps_its_own_side_when_it_agrees_and_takes_the_complement_when_it_does_not():
    _, lead, told = tick("a", 0)
    assert told.vehicle == "a" and told.with_vehicle == "b" and told.basis == "lead"
    assert np.allclose(side("a", lead), told.side)
    _, implicit, _ = tick("b", DT_NS, IMPLICIT_B)
    # the views differ (planes 17 degrees apart) but the senses agree: b keeps its own minimum, bit for bit
    assert 5.0 < angle_deg(side("a", lead), -side("b", implicit)) < 90.0
    state, explicit, mine = tick("b", DT_NS, announcements={"a": told})
    assert state.basis == mine.basis == "announced" and mine.with_vehicle == "a" and same_command(explicit, implicit)
    # the leader passes on b's side of the sky (another side than the implicit rule's): b takes the complement
    same_side = msgspec.structs.replace(told, side=side("b", implicit).tolist())
    state, flipped, mine = tick("b", DT_NS, announcements={"a": same_side})
    assert state.basis == "announced" and angle_deg(side("b", flipped), -side("b", implicit)) < 0.5
    assert np.allclose(mine.side, side("b", flipped))
    assert tick("b", DT_NS, IMPLICIT_B)[2] is None  # a vehicle that does not coordinate announces nothing
    assert clear_state_announces_clear()


def test_a_leader_forced_off_the_implicit_side_by_a_third_aircraft_is_complemented():
    """A third aircraft c, head-on on a's right, which only a sees: a's union-of-cones answer passes b below and
    right, 70-odd degrees off the implicit rule's plane; b, alone, would pass it level. With the announcement b
    flies a's plane, on the other side."""
    me = own("a", 0)
    seen = tracks_of("a", 0)
    seen = msgspec.structs.replace(seen, tracks=seen.tracks + [Track(
        track_id="c", status="confirmed", position=[1500.0, -250.0, 1000.0], velocity=[-40.0, 0.0, 0.0],
        covariance=[0.0] * 36)])
    state, lead = avoidance.step(avoidance.AvoidanceState(), me, seen,
                                 conflict.step(conflict.ConflictState(), me, seen, CONFLICT)[1], CONFIG["a"])
    told = avoidance.announce(state, lead, me, seen, CONFIG["a"])
    assert lead.threat_track_id == told.with_vehicle == "b" and told.side[2] < -0.9  # below
    implicit = tick("b", DT_NS, IMPLICIT_B)[1]
    assert angle_deg(np.array(told.side), -side("b", implicit)) > 60.0
    explicit = tick("b", DT_NS, announcements={"a": told})[1]
    assert angle_deg(np.array(told.side), -side("b", explicit)) < 0.5


def clear_state_announces_clear():
    """Off a conflict, a coordinating vehicle still announces, "clear": the follower's tick waits for it."""
    me = own("a", 0)
    far = Tracks(header=me.header, vehicle="a", tracks=[])
    state, command = avoidance.step(avoidance.AvoidanceState(), me, far,
                                    conflict.step(conflict.ConflictState(), me, far, CONFLICT)[1], CONFIG["a"])
    told = avoidance.announce(state, command, me, far, CONFIG["a"])
    return command.mode == "nominal" and told.basis == "clear" and told.side == [0.0, 0.0, 0.0]


def test_without_a_fresh_consistent_announcement_the_follower_flies_the_implicit_rule_and_says_why():
    told = tick("a", 0)[2]
    implicit = tick("b", DT_NS, IMPLICIT_B)[1]
    e_r = np.subtract(SPEC["a"].position, SPEC["b"].position)
    clear = coordination.announcement(own("a", 0), None, [40.0, 0.0, 0.0], "", 0)
    cases = [
        ("no announcement", {}),
        ("no announcement", {"a": clear}),
        ("stale", {"a": told}),  # heard at 1.2 s, older than coordination_max_age_s (1 s)
        ("ahead", {"a": msgspec.structs.replace(told, header=Header(stamp_ns=DT_NS, seq=0, source="avoidance"))}),
        ("another pair", {"a": msgspec.structs.replace(told, with_vehicle="c")}),
        ("inconsistent", {"a": msgspec.structs.replace(told, side=(e_r / np.linalg.norm(e_r)).tolist())}),
    ]
    for why, announcements in cases:
        state, command, mine = tick("b", 12 * DT_NS if why == "stale" else DT_NS, announcements=announcements)
        assert state.basis == mine.basis == why
        assert same_command(command, implicit), why
    # the leader heeds no one: a's own announcement, even "for" it, changes nothing
    fake = msgspec.structs.replace(told, vehicle="b", with_vehicle="a")
    assert tick("a", DT_NS, announcements={"b": fake})[1].velocity == tick("a", DT_NS)[1].velocity


def publish(bus, msg, vehicle="a"):
    bus.publish(key("coordination", vehicle, "aca"), msgspec.json.encode(msg))


def inputs_of_b(bus, stamp_ns):
    me, trk = own("b", stamp_ns), tracks_of("b", stamp_ns)
    for topic, msg in (("truth", me), ("tracks", trk), ("assessment",
                                                       conflict.step(conflict.ConflictState(), me, trk, CONFLICT)[1])):
        bus.publish(key(topic, "b", "aca"), msgspec.json.encode(msg))


def test_the_follower_waits_for_the_leaders_announcement_of_the_tick_before_and_refuses_forged_ones():
    core = make_core("avoidance", PAIR, "b")
    assert core.lagged == (Slot("coordination", "a"),) and core.lagged[0] in core.inputs
    assert "coordination" in core.outputs and make_core("avoidance", PAIR, "a").lagged == ()  # a leads: hears none
    bus = MemoryBus()
    node = Node(core, bus, "aca")
    given, real = [], core.step

    def step(state, inputs):
        given.append(inputs.get(Slot("coordination", "a")))
        return real(state, inputs)

    core.step = step
    told = tick("a", 0)[2]
    inputs_of_b(bus, 0)
    assert given == [None]  # the first tick has no tick before it
    publish(bus, msgspec.structs.replace(told, header=Header(stamp_ns=0, seq=0, source="sim")))
    publish(bus, msgspec.structs.replace(told, vehicle="c"))
    publish(bus, msgspec.structs.replace(told, header=Header(stamp_ns=DT_NS * 50, seq=1, source="avoidance")))
    assert node.rejects[wrong_source_reason("coordination")] == 1
    assert node.rejects["coordination: `vehicle` is not 'a', the key's"] == 1
    assert node.rejects[unawaited_reason("coordination")] == 1  # ahead of the lockstep window
    inputs_of_b(bus, DT_NS)
    assert len(given) == 1  # b's tick 1 waits for a's announcement of tick 0
    publish(bus, told)
    assert given[-1] == told and node.state.basis == "announced"
    publish(bus, told)  # its tick is past: stale
    assert node.rejects[stale_reason("coordination")] == 1
    clear = coordination.announcement(own("a", DT_NS), None, [40.0, 0.0, 0.0], "", 1)
    publish(bus, clear)
    publish(bus, clear)
    assert node.rejects["coordination: `header.stamp_ns` duplicate"] == 1
    inputs_of_b(bus, 2 * DT_NS)
    assert given[-1] == clear and clear.basis == "clear" and node.state.basis == "no announcement"
    assert sum(node.rejects.values()) == 5


vec = st.tuples(*[st.floats(-1.0, 1.0, allow_nan=False)] * 3)


@settings(max_examples=200, deadline=None)
@given(range_m=st.floats(800.0, 1500.0), bearing=st.floats(-math.pi, math.pi), elevation=st.floats(-0.3, 0.3),
       miss=st.floats(0.0, 0.9), phase=st.floats(-math.pi, math.pi), closing=st.floats(30.0, 90.0), side=vec)
def test_any_announced_side_keeps_the_follower_out_of_the_others_reserve(range_m, bearing, elevation, miss, phase,
                                                                          closing, side):
    """Whatever side a forger announces (any direction, along the line of sight too), the follower's command,
    like the implicit rule's, does not enter the other's reserve within the look-ahead: a forged side can only
    choose another of the conflict-free tangents."""
    cfg = CONFIG["b"]
    reserve = 200.0
    e = np.array([math.cos(elevation) * math.sin(bearing), math.cos(elevation) * math.cos(bearing),
                  math.sin(elevation)])
    p_own, v_own = np.array(SPEC["b"].position), np.array(SPEC["b"].velocity)  # on its route: v_d = v_own
    # the other flies so that the desired relative velocity points within the cone: a conflict
    normal = np.cross(e, [0.0, 0.0, 1.0])
    normal /= np.linalg.norm(normal)
    other = np.cross(e, normal)
    a = miss * math.asin(reserve / range_m)
    u = closing * (math.cos(a) * e + math.sin(a) * (math.cos(phase) * normal + math.sin(phase) * other))
    v_tr = (v_own - u)[None, :]
    p_tr = (p_own + range_m * e)[None, :]
    results = []
    for sense in (None, np.array([side], float)):
        state_f, state_i = initial_state()
        out = np.empty(OUT)
        avoid_tick(0, 0, 0, 0, p_own, v_own, p_tr, v_tr, np.array([reserve]), 1, -1, cfg.waypoints, len(cfg.route),
                   cfg.kernel_params, state_f, state_i, out, np.array([DEFAULT_LEAN]), sense)
        c = out[O_V:O_V + 3]
        r = p_tr[0] - p_own
        results.append((out[O_MODE], detect_row(*r, *(c - v_tr[0]), reserve * (1.0 - 1e-6), cfg.lookahead_s, INF)[0]))
    (implicit_mode, implicit_enters), (forged_mode, forged_enters) = results
    assert implicit_mode == forged_mode == AVOID
    assert not implicit_enters and not forged_enters
