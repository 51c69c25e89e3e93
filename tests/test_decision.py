"""The decision kernels (conflict assessment, avoidance tick) against the services' steps, and the contingency."""

import math

import msgspec
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from msgspec import UNSET
from numba import njit

from uav_aca import schemas
from uav_aca.schemas import (
    TOPICS, Assessment, ConflictAssessment, Header, Track, Tracks, VehicleState, key, load_scenario, wildcard,
)
from uav_aca.schemas.foxglove import LOG_ERROR
from uav_aca.services.avoidance import step as avoidance
from uav_aca.services.conflict import step as conflict
from uav_aca.services.graph import make_core
from uav_aca.services.kernels import decision
from uav_aca.services.kernels.decision import (
    A_CONFLICT, A_RANGE, A_RESERVE, A_THREAT, A_T_CPA, A_T_IN, A_T_OUT, O_CHOSEN, O_DEV, O_MODE, O_Q, O_ROLL,
    O_SPEED, O_V, O_WP, OUT, assess_tracks, avoid_tick, initial_state,
)
from uav_aca.services.kernels.geometry import detect
from uav_aca.services.kernels.resolution import reserve_radius
from uav_aca.services.kernels.wellclear import PRESETS, wcv_interval
from uav_aca.services.runtime.bus import MemoryBus
from uav_aca.services.runtime.node import Node
from uav_aca.services.sim import step as sim

SCENARIO = load_scenario("""
name = "decision"
duration_s = 100.0
dt_s = 0.1
[separation]
minimum_m = 150.0
lookahead_s = 60.0
[guidance]
stale_after_s = 0.5
contingency_hold_s = 1.0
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
AVOID = avoidance.AvoidanceConfig.from_scenario(SCENARIO, "own")
CONFLICT = conflict.ConflictConfig.from_scenario(SCENARIO)
DT_NS = 100_000_000


def header(stamp_ns):
    return Header(stamp_ns=stamp_ns, seq=0, source="test")


def own_state(pos, vel, stamp_ns=0):
    return VehicleState(header=header(stamp_ns), vehicle="own", position=[float(c) for c in pos],
                        velocity=[float(c) for c in vel], speed_mps=math.hypot(*vel), heading_rad=0.0,
                        flight_path_rad=0.0, roll_rad=0.0)


def track_list(rows, ids=None, sigma=0.0):
    cov = [0.0] * 36
    cov[0] = cov[7] = cov[14] = sigma ** 2 / 3
    return [Track(track_id=ids[k] if ids else f"t{k}", status="confirmed", position=[float(c) for c in p],
                  velocity=[float(c) for c in v], covariance=cov) for k, (p, v) in enumerate(rows)]


def test_threat_levels_are_the_schemas():
    assert (decision.THREAT_CLEAR, decision.THREAT_PROXIMATE, decision.THREAT_CONFLICT, decision.THREAT_EMERGENCY) == (
        schemas.THREAT_CLEAR, schemas.THREAT_PROXIMATE, schemas.THREAT_CONFLICT, schemas.THREAT_EMERGENCY)
    assert decision.COMMAND_MODES == schemas.COMMAND_MODES


def test_parameter_blocks_need_every_name_and_no_other():
    names = dict(zip(decision.ASSESS_PARAMS, range(len(decision.ASSESS_PARAMS))))
    assert decision.assess_params(**names).tolist() == list(range(len(decision.ASSESS_PARAMS)))
    with pytest.raises(ValueError, match="missing \\['extra_m'\\]"):
        decision.assess_params(**{k: v for k, v in names.items() if k != "extra_m"})
    with pytest.raises(ValueError, match="unknown \\['typo'\\]"):
        decision.assess_params(**names, typo=1.0)


coord = st.floats(-6e3, 6e3, allow_nan=False)
speed = st.floats(-70.0, 70.0, allow_nan=False)
vec = lambda s: st.lists(s, min_size=3, max_size=3)


@settings(max_examples=150, deadline=None)
@given(vec(coord), vec(speed), st.lists(st.tuples(vec(coord), vec(speed), st.floats(0.0, 80.0)), max_size=5),
       st.sampled_from([math.inf, 60.0, "do365_phase1", "sUAS"]))
def test_assess_tracks_is_the_batch_wrappers_row_by_row(p_own, v_own, rows, volume):
    """Every column against the public batch kernels (detect on S and on S', reserve_radius, wcv_interval
    for a well-clear volume), exactly."""
    k = len(rows)
    p_tr = np.array([r[0] for r in rows]).reshape(k, 3)
    v_tr = np.array([r[1] for r in rows]).reshape(k, 3)
    sigma = np.array([r[2] for r in rows])
    wc = PRESETS.get(volume)
    half_height = math.inf if wc else volume
    prm = decision.assess_params(separation_m=150.0, lookahead_s=60.0, half_height_m=half_height,
                                 intruder_accel_mps2=2.0, response_s=5.0, k_sigma=3.0, extra_m=7.0,
                                 well_clear=float(wc is not None),
                                 **dict(zip(("dthr_m", "zthr_m", "tthr_s", "tcoa_s"), wc or (0.0,) * 4)))
    out = np.full((k + 1, 8), -1.0)  # one padding row more than n: left alone
    assess_tracks(np.array(p_own), np.array(v_own), p_tr, v_tr, sigma, k, prm, out)
    assert (out[k] == -1.0).all()
    if not k:
        return
    own_p, own_v = np.tile(p_own, (k, 1)), np.tile(v_own, (k, 1))
    det = detect(own_p, own_v, p_tr, v_tr, 150.0, 60.0, half_height)
    reserve = reserve_radius(150.0, 2.0, 5.0, sigma, 3.0, 7.0)
    proximate = detect(own_p, own_v, p_tr, v_tr, reserve, 60.0).conflict
    distance = np.sqrt(((p_tr - own_p) ** 2).sum(axis=1))
    conflict, t_in, t_out = det.conflict, det.t_in_s, det.t_out_s
    if wc:
        conflict, t_in, t_out = wcv_interval(own_p, own_v, p_tr, v_tr, *wc, 60.0)
    level = np.where(distance < reserve, 3, np.where(conflict, 2, np.where(proximate, 1, 0)))
    np.testing.assert_array_equal(out[:k, A_CONFLICT], conflict)
    np.testing.assert_array_equal(out[:k, A_T_CPA], det.t_cpa_s)
    np.testing.assert_array_equal(out[:k, decision.A_D_CPA], det.d_cpa_m)
    np.testing.assert_array_equal(out[:k, A_T_IN], t_in)
    np.testing.assert_array_equal(out[:k, A_T_OUT], t_out)
    np.testing.assert_array_equal(out[:k, A_RESERVE], reserve)
    np.testing.assert_array_equal(out[:k, A_THREAT], level)
    np.testing.assert_array_equal(out[:k, A_RANGE], distance)


@njit
def fly_ticks(stamps, data_stamps, p_own, v_own, p_tr, v_tr, cov, reserve, n, ids, waypoints, n_wp, prm, out):
    """What an engine does: avoid_tick tick after tick, the threat remembered by id across reorderings, the
    tracks' line-of-sight and turn sigmas from their covariances (``cov`` (T, K, 6, 6))."""
    state_f, state_i = initial_state()
    threat = -1
    for t in range(stamps.shape[0]):
        hint = -1
        for k in range(n[t]):
            if ids[t, k] == threat:
                hint = k
                break
        los_sigma, turn_sigma = np.empty(n[t]), np.empty(n[t])
        states = np.concatenate((p_tr[t, :n[t]], v_tr[t, :n[t]]), axis=1)
        decision.line_of_sight_sigmas(p_own[t], states, cov[t, :n[t]], los_sigma)
        decision.turn_sigmas(states, cov[t, :n[t]], turn_sigma)
        avoid_tick(stamps[t], stamps[t], data_stamps[t], data_stamps[t], p_own[t], v_own[t], p_tr[t], v_tr[t],
                   reserve[t], n[t], hint, waypoints, n_wp, prm, state_f, state_i, out[t], None, None, los_sigma,
                   turn_sigma)
        chosen = int(out[t, O_CHOSEN])
        if chosen >= 0:
            threat = ids[t, chosen]


@st.composite
def flights(draw):
    """Ticks of random traffic about the own route: mostly closing, some inside a reserve, tracks reordered,
    some unassessed, the data sometimes stale; clear spells long enough for ``return``."""
    ticks = draw(st.integers(1, 10))
    n_ids = draw(st.integers(0, 4))
    stamp = 0
    out = []
    for _ in range(ticks):
        stamp += draw(st.sampled_from([DT_NS, 5 * DT_NS]))
        own = own_state(draw(vec(st.floats(-300, 300))), [draw(st.floats(20, 60)), draw(st.floats(-15, 15)),
                                                           draw(st.floats(-5, 5))], stamp)
        present = draw(st.permutations(range(n_ids)))[:draw(st.integers(0, n_ids))]
        rows = [(own.position[0] + draw(st.floats(50, 5000)), own.position[1] + draw(st.floats(-500, 500)),
                 own.position[2] + draw(st.floats(-100, 100))) for _ in present]
        vels = [[draw(st.floats(-60, 10)), draw(st.floats(-20, 20)), draw(st.floats(-5, 5))] for _ in present]
        trk = track_list(list(zip(rows, vels)), ids=[f"id{j}" for j in present])
        assessed = [t for t in trk if draw(st.integers(0, 5)) > 0]
        reserves = [draw(st.floats(100.0, 400.0)) for _ in assessed]
        age = draw(st.sampled_from([0] * 5 + [7 * DT_NS]))
        tracks = Tracks(header=header(stamp - age), vehicle="own", tracks=trk)
        assessment = ConflictAssessment(header=header(stamp - age), vehicle="own", assessments=[
            Assessment(track_id=t.track_id, conflict=False, t_cpa_s=0.0, d_cpa_m=0.0, threat_level=0, reserve_m=r)
            for t, r in zip(assessed, reserves)])
        out.append((own, tracks, assessment))
    return out


@settings(max_examples=200, deadline=None)
@given(flights())
def test_avoid_tick_from_njit_is_the_step(ticks):
    """The step (messages, ids, Struct state) and an njit loop over avoid_tick (arrays) fly the same ticks."""
    t = len(ticks)
    k_max = max(1, max(len(a.assessments) for _, _, a in ticks))
    stamps = np.array([own.header.stamp_ns for own, _, _ in ticks], dtype=np.int64)
    data_stamps = np.array([tr.header.stamp_ns for _, tr, _ in ticks], dtype=np.int64)
    p_own = np.array([own.position for own, _, _ in ticks])
    v_own = np.array([own.velocity for own, _, _ in ticks])
    p_tr, v_tr = np.zeros((t, k_max, 3)), np.zeros((t, k_max, 3))
    reserve, n, ids = np.zeros((t, k_max)), np.zeros(t, np.int64), np.full((t, k_max), -1, np.int64)
    cov = np.zeros((t, k_max, 6, 6))
    for i, (_, tracks, assessment) in enumerate(ticks):
        by_id = {tr.track_id: tr for tr in tracks.tracks}
        rows = [(by_id[a.track_id], a.reserve_m) for a in assessment.assessments]
        rows.sort(key=lambda row: tracks.tracks.index(row[0]))  # the tracks' order, as the step takes them
        n[i] = len(rows)
        for k, (tr, r) in enumerate(rows):
            p_tr[i, k], v_tr[i, k], reserve[i, k], ids[i, k] = tr.position, tr.velocity, r, int(tr.track_id[2:])
            cov[i, k] = np.reshape(tr.covariance, (6, 6))
    out = np.zeros((t, OUT))
    fly_ticks(stamps, data_stamps, p_own, v_own, p_tr, v_tr, cov, reserve, n, ids, AVOID.waypoints, len(AVOID.route),
              AVOID.kernel_params, out)
    state = avoidance.AvoidanceState()
    for i, (own, tracks, assessment) in enumerate(ticks):
        state, cmd = avoidance.step(state, own, tracks, assessment, AVOID)
        o = out[i].tolist()
        assert cmd.mode == decision.COMMAND_MODES[int(o[O_MODE])]
        assert cmd.velocity == o[O_V:O_V + 3] and cmd.waypoint == o[O_WP:O_WP + 3]
        assert (cmd.roll_cmd_rad, cmd.pitch_rate_cmd_radps, cmd.speed_cmd_mps, cmd.deviation_mps) == (
            o[O_ROLL], o[O_Q], o[O_SPEED], o[O_DEV])
        chosen = int(o[O_CHOSEN])
        assert cmd.threat_track_id == (f"id{ids[i, chosen]}" if chosen >= 0 else UNSET)


def test_late_tracks_are_flown_forward_to_the_own_state_stamp():
    """Tracks 0.3 s older than the own state (live data arriving late) are resolved where their velocities
    have taken them by the own state's time: the command equals the one on tracks of that time."""
    stamp, lag_ns = 50 * DT_NS, 3 * DT_NS
    own = own_state([200.0, 0.0, 1000.0], [40.0, 0.0, 0.0], stamp)
    rows = [([1500.0, 60.0, 1000.0], [-40.0, 0.0, 0.0]), ([1900.0, -300.0, 1010.0], [-30.0, 20.0, 0.0])]
    lag = lag_ns * 1e-9
    moved = [([p + lag * v for p, v in zip(pos, vel)], vel) for pos, vel in rows]

    def command(track_rows, tracks_stamp):
        trk = Tracks(header=header(tracks_stamp), vehicle="own", tracks=track_list(track_rows))
        assessment = ConflictAssessment(header=header(stamp - lag_ns), vehicle="own", assessments=[
            Assessment(track_id=t.track_id, conflict=True, t_cpa_s=0.0, d_cpa_m=0.0, threat_level=2,
                       reserve_m=180.0) for t in trk.tracks])
        return avoidance.step(avoidance.AvoidanceState(), own, trk, assessment, AVOID)[1]

    late, current = command(rows, stamp - lag_ns), command(moved, stamp)
    assert late.mode == current.mode == "avoid"
    assert late == current
    assert command(rows, stamp).velocity != late.velocity  # the 0.3 s matter: 12 m of closure


# --- stale data: the contingency ------------------------------------------------------------------------------------

HEAD_ON = [([4000.0, 0.0, 1000.0], [-40.0, 0.0, 0.0])]
OWN_V = [39.0, -9.0, 0.0]  # a little off the route's direction, so "level" and "route" differ


def fresh_inputs(stamp_ns, data_stamp_ns=None):
    """The own UAV on its route at ``stamp_ns`` and the head-on track as seen at ``data_stamp_ns``."""
    t = stamp_ns * 1e-9
    own = own_state([40.0 * t, 0.0, 1000.0], OWN_V, stamp_ns)
    data = stamp_ns if data_stamp_ns is None else data_stamp_ns
    trk = Tracks(header=header(data), vehicle="own", tracks=track_list(HEAD_ON))
    assessment = conflict.step(conflict.ConflictState(), own_state([40.0 * data * 1e-9, 0.0, 1000.0],
                                                                   [40.0, 0.0, 0.0], data), trk, CONFLICT)[1]
    return own, trk, assessment


def fly(config, first, last, data_stamp=None, state=None):
    """Ticks ``first..last`` (DT_NS apart) with fresh data, or data frozen at ``data_stamp``."""
    state = state or avoidance.AvoidanceState()
    commands = []
    for tick in range(first, last + 1):
        state, cmd = avoidance.step(state, *fresh_inputs(tick * DT_NS, data_stamp), config)
        commands.append(cmd)
    return state, commands


@pytest.mark.parametrize("fallback", ["route", "level"])
def test_stale_tracks_hold_the_last_safe_velocity_then_the_fallback_and_fresh_ones_resume(fallback):
    config = msgspec.structs.replace(AVOID, contingency_fallback=fallback)
    state, cmds = fly(config, 0, 10)
    assert {c.mode for c in cmds} == {"avoid"} and state.alerts == []
    # The data stop at tick 10: 0.5 s later they are still fresh enough, then the contingency.
    state, cmds = fly(config, 11, 40, data_stamp=10 * DT_NS, state=state)
    assert [c.mode for c in cmds[:5]] == ["avoid"] * 5 and {c.mode for c in cmds[5:]} == {"contingency"}
    safe = cmds[4].velocity  # commanded on the last tick whose data were fresh enough
    held, after = cmds[5:5 + 10], cmds[5 + 10:]  # contingency_hold_s = 1 s = 10 ticks
    assert all(c.velocity == safe and c.threat_track_id is UNSET for c in held)
    if fallback == "route":
        assert all(c.deviation_mps == 0.0 and c.velocity != OWN_V for c in after)
    else:
        assert all(c.velocity == OWN_V and c.deviation_mps > 0.0 for c in after)
    assert len(after) == 15 and state.mode == "avoid" and state.contingency_since_ns == 16 * DT_NS
    assert state.alerts == ["contingency: tracks/assessment 3.00 s old (stale after 0.5 s)"]
    # Fresh data again: resolved at once, the alert gone.
    state, cmds = fly(config, 41, 41, state=state)
    assert cmds[0].mode == "avoid" and cmds[0].threat_track_id == "t0" and cmds[0].deviation_mps > 0
    assert state.alerts == [] and state.contingency_since_ns == -1 and state.safe_velocity == cmds[0].velocity


def test_a_timer_tick_commands_the_contingency_once_the_own_state_is_stale():
    state, cmds = fly(AVOID, 0, 10)
    inputs = fresh_inputs(10 * DT_NS)
    assert avoidance.step(state, *inputs, AVOID, now_ns=15 * DT_NS) == (state, None)  # 0.5 s: not stale yet
    timed, cmd = avoidance.step(state, *inputs, AVOID, now_ns=16 * DT_NS)
    assert cmd.mode == "contingency" and cmd.header.stamp_ns == 16 * DT_NS and cmd.velocity == cmds[-1].velocity
    assert timed.alerts == ["contingency: own state 0.60 s old (stale after 0.5 s)",
                            "contingency: tracks/assessment 0.60 s old (stale after 0.5 s)"]
    assert timed.last_stamp_ns == 10 * DT_NS and timed.timer_ns == 16 * DT_NS
    # The own state comes back behind the timer's stamp: stepped (by 0 s), not refused.
    back, cmd = avoidance.step(timed, *fresh_inputs(12 * DT_NS), AVOID)
    assert cmd.mode == "avoid" and cmd.roll_cmd_rad == timed.roll_cmd_rad and back.alerts == []
    with pytest.raises(ValueError):
        avoidance.step(back, *fresh_inputs(11 * DT_NS), AVOID)  # an own state older than the last one is


LIVE = msgspec.structs.replace(SCENARIO, name="live", duration_s=60.0, vehicles=[
    SCENARIO.vehicles[0], msgspec.structs.replace(SCENARIO.vehicles[1], position=[4000.0, 30.0, 1010.0])])



def test_live_nodes_turn_lost_tracks_into_the_contingency_alert_and_back():
    """In process, the sim paced by the test as a real-time sim would be: estimation goes quiet for 3 s."""
    bus, ns = MemoryBus(), "live"
    seen = {"command": [], "viz_log": []}
    for topic, box in seen.items():
        decoder = msgspec.json.Decoder(TOPICS[topic].type)
        bus.subscribe(wildcard(topic, ns), lambda k, p, box=box, d=decoder: box.append(d.decode(p)))
    quiet = [False]
    estimation = make_core("estimation", LIVE, "own")
    inner = estimation.step

    def muted(state, inputs):  # estimation keeps tracking, its tracks are lost while quiet
        state, out = inner(state, inputs)
        return state, [] if quiet[0] else out

    estimation.step = muted
    nodes = {name: Node(make_core(name, LIVE, "own") if name != "estimation" else estimation, bus, ns, live=True)
             for name in ("perception", "estimation", "conflict", "avoidance", "viz")}
    cfg = sim.SimConfig.from_scenario(LIVE)
    state, truths = sim.init(LIVE, cfg)
    enc = msgspec.json.Encoder()
    alerts = {}
    for tick in range(80):
        quiet[0] = 20 <= tick < 50
        for t in truths:
            bus.publish(key("truth", t.vehicle, ns), enc.encode(t))
        alerts[tick] = nodes["avoidance"].health().alerts
        latest = {c.vehicle: c for c in seen["command"][-1:]}
        state, truths = sim.step(state, latest, cfg)
    modes = {c.header.stamp_ns // DT_NS: c.mode for c in seen["command"]}
    assert sorted(modes) == list(range(80))  # a command for every tick, the quiet ones included
    # The last tracks are of tick 19: they are too old (> 0.5 s) from tick 25, fresh again at 50.
    assert [modes[k] for k in (19, 24, 25, 49, 50)] == ["avoid", "avoid", "contingency", "contingency", "avoid"]
    # With the truth of tick 40 out, the quiet tick 39 has been stepped (on tick 19's data).
    assert alerts[19] == [] and alerts[40] == ["contingency: tracks/assessment 2.00 s old (stale after 0.5 s)"]
    assert alerts[79] == []
    logs = [(log.level, log.message) for log in seen["viz_log"]]
    assert any(m.startswith("avoid -> contingency: stale data") and level == LOG_ERROR for level, m in logs), logs
    assert any(m.startswith("contingency -> avoid") for _, m in logs), logs
    # The own state stops too: the shell's clock ticks the avoidance into the contingency, stamped on.
    stamp, wall = nodes["avoidance"].clock_seen
    nodes["avoidance"].tick(wall + 400_000_000)
    assert seen["command"][-1].header.stamp_ns == 79 * DT_NS  # 0.4 s silent: nothing to say yet
    nodes["avoidance"].tick(wall + 700_000_000)
    assert seen["command"][-1].header.stamp_ns == stamp + 700_000_000 and seen["command"][-1].mode == "contingency"
    assert nodes["avoidance"].health().alerts[0] == "contingency: own state 0.70 s old (stale after 0.5 s)"


def test_a_full_tracks_message_of_converging_tracks_is_one_bounded_tick():
    """The attack of many tracks at the schema maximum: every track converging, one tick of bounded work."""
    import time

    rng = np.random.default_rng(12)
    own = own_state([0.0, 0.0, 1000.0], [40.0, 0.0, 0.0])
    v_i = rng.uniform(-40, 40, (schemas.MAX_TRACKS, 3)) * [1.0, 1.0, 0.2]
    p_i = own.position + ([40.0, 0.0, 0.0] - v_i) * rng.uniform(10, 55, (schemas.MAX_TRACKS, 1))
    trk = track_list(list(zip((p_i + rng.normal(scale=60, size=p_i.shape)).tolist(), v_i.tolist())))
    tracks = msgspec.json.decode(msgspec.json.encode(Tracks(header=header(0), vehicle="own", tracks=trk)),
                                 type=Tracks)  # as many as a message may hold
    _, assessment = conflict.step(conflict.ConflictState(), own, tracks, CONFLICT)
    assert sum(a.conflict for a in assessment.assessments) > schemas.MAX_TRACKS // 2
    avoidance.step(avoidance.AvoidanceState(), own, tracks, assessment, AVOID)  # compiled, cache loaded
    t0 = time.perf_counter()
    _, cmd = avoidance.step(avoidance.AvoidanceState(), own, tracks, assessment, AVOID)
    assert time.perf_counter() - t0 < 1.0  # ~5 ms here; it hung before the bound
    assert cmd.mode in ("avoid", "emergency") and all(math.isfinite(c) for c in cmd.velocity)


def test_line_of_sight_sigma_hand_worked():
    P = np.zeros((6, 6))
    P[3, 3], P[4, 4], P[5, 5] = 4.0, 9.0, 16.0
    x = np.array([3.0, 4.0, 0.0, 0.0, 0.0, 0.0])
    assert decision.line_of_sight_sigma(np.zeros(3), x, P) == pytest.approx(math.sqrt(0.36 * 4 + 0.64 * 9))
    assert decision.line_of_sight_sigma(x[:3].copy(), x, P) == math.inf  # at the own position: no line of sight
    P[4, 4] = math.nan
    assert decision.line_of_sight_sigma(np.zeros(3), x, P) == math.inf  # a covariance not to trust
    P[4, 4] = -20.0
    assert decision.line_of_sight_sigma(np.zeros(3), x, P) == math.inf
