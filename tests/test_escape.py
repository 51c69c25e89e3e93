"""The flyable escape (kernels/escape.py), the held reserve and the ghost (kernels/decision.py), by hand-worked
cases, and campaign encounters they change."""

import math

import msgspec
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uav_aca.schemas import load_scenario
from uav_aca.services.avoidance import step as avoidance
from uav_aca.services.kernels import decision
from uav_aca.services.kernels.angles import heading_flight_path_row, velocity_from_row, wrap_pi_row
from uav_aca.services.kernels.dynamics import point_mass_row
from uav_aca.services.kernels.escape import STEP_S, _pursue_step, escape_row
from uav_aca.services.kernels.guidance import guidance_row
from uav_aca.services.kernels.manoeuvre import intruder_row
from uav_aca.services.kernels.multi import MAX_CONES
from uav_aca.services.kernels.resolution import reserve_radius_row
from uav_aca.services.montecarlo import engine, generator

_GHOST_SCENARIO = """
name = "ghost"
duration_s = 60.0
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
position = [2000.0, 100.0, 1000.0]
velocity = [-40.0, 0.0, 0.0]
"""


def _avoid_config(**changes):
    config = avoidance.AvoidanceConfig.from_scenario(load_scenario(_GHOST_SCENARIO), "own")
    return msgspec.structs.replace(config, **changes) if changes else config


def _tick(config, stamp_ns, rows, reserve, hint, state):
    p_tr = np.array([p for p, _ in rows], dtype=float).reshape(-1, 3)
    v_tr = np.array([v for _, v in rows], dtype=float).reshape(-1, 3)
    own_t = stamp_ns * 1e-9
    out = np.zeros(decision.OUT)
    decision.avoid_tick(stamp_ns, stamp_ns, stamp_ns, stamp_ns, np.array([40.0 * own_t, 0.0, 1000.0]),
                        np.array([40.0, 0.0, 0.0]), p_tr, v_tr, np.array(reserve, dtype=float), len(rows), hint,
                        config.waypoints, len(config.route), config.kernel_params, *state, out)
    return out


def test_the_held_floor_is_the_reserve_without_k_sigma_plus_the_margin():
    config = _avoid_config()
    assert avoidance.HOLD_MARGIN_M == 30.0
    res = load_scenario(_GHOST_SCENARIO).reserve
    assert config.core_m == reserve_radius_row(150.0, res.intruder_accel_mps2, res.response_s, 0.0, res.k_sigma,
                                               res.extra_m) + avoidance.HOLD_MARGIN_M == 205.0


def test_inside_a_reserve_by_its_uncertainty_only_the_uav_flies_the_nearest_non_closing_velocity():
    """A stationary track 30 deg left of the nose 20 m beyond the held floor (core + 30 m), its reserve the
    floor + 60 m (a grown k sigma), the route closing on it: the held reserve flies the tangent of the sphere
    through the UAV (no closure, mode avoid); without it (core_m 0) the escape; below the floor, the flyable
    escape (:func:`escape_row` on the tick's parameters), at V_max."""
    config = _avoid_config()
    core = config.core_m
    d = core + 20.0
    rows = [([d * math.cos(math.radians(30)), d * math.sin(math.radians(30)), 1000.0], [0.0, 0.0, 0.0])]
    out = _tick(config, 0, rows, [core + 60.0], -1, decision.initial_state())
    assert out[decision.O_MODE] == decision.AVOID and out[decision.O_CHOSEN] == 0
    r = np.array(rows[0][0]) - np.array([0.0, 0.0, 1000.0])
    v = out[decision.O_V:decision.O_V + 3]
    assert r @ v / np.linalg.norm(r) <= 0.01  # does not close (the sphere is just inside the UAV: 1 mm/s)
    assert np.linalg.norm(v - [40.0, 0.0, 0.0]) < 40.0 * math.sin(math.radians(60)) + 0.01  # the nearest such
    old = _tick(_avoid_config(core_m=0.0), 0, rows, [core + 60.0], -1, decision.initial_state())
    assert old[decision.O_MODE] == decision.EMERGENCY
    d = core - 5.0
    inner = [([d * math.cos(math.radians(30)), d * math.sin(math.radians(30)), 1000.0], [0.0, 0.0, 0.0])]
    below = _tick(config, 0, inner, [core + 60.0], -1, decision.initial_state())
    assert below[decision.O_MODE] == decision.EMERGENCY
    flyable = escape_row(0.0, 0.0, 1000.0, 40.0, 0.0, 0.0, 40.0, 0.0, 0.0, np.array([inner[0][0]]),
                         np.zeros((1, 3)), np.array([core + 60.0]), 1, config.lookahead_s, config.speed_min_mps,
                         config.speed_max_mps, config.tau_s, config.roll_max_rad, config.pitch_rate_max_radps,
                         config.flight_path_max_rad, config.escape_pursuit_rate_radps)
    np.testing.assert_allclose(below[decision.O_V:decision.O_V + 3], flyable, atol=1e-9)
    assert np.linalg.norm(flyable) == pytest.approx(config.speed_max_mps)


def test_a_deleted_threat_is_flown_on_as_a_ghost_for_ghost_s():
    """Head-on, 100 m off the route, 2 km: the UAV turns. Its track is then deleted (the tracker's coast
    ended): for ghost_s the last estimate flown straight on keeps the turn (the command is the one the track
    itself would give, mode avoid, no track named); without the ghost the UAV turns back to v_d at once;
    after ghost_s the ghost is forgotten."""
    config = _avoid_config(core_m=0.0)
    row = ([2000.0, 100.0, 1000.0], [-40.0, 0.0, 0.0])
    state = decision.initial_state()
    first = _tick(config, 0, [row], [200.0], -1, state)
    assert first[decision.O_MODE] == decision.AVOID and first[decision.O_CHOSEN] == 0
    assert state[1][decision.I_GHOST] == 0 and state[1][decision.I_GHOST_LIVE] == 1
    lag = 0.1
    moved = ([2000.0 - 40.0 * lag, 100.0, 1000.0], row[1])
    with_track = _tick(config, 100_000_000, [moved], [200.0], -1, tuple(s.copy() for s in state))
    ghost_state = tuple(s.copy() for s in state)
    ghost = _tick(config, 100_000_000, [], [], -1, ghost_state)
    assert ghost[decision.O_MODE] == decision.AVOID and ghost[decision.O_CHOSEN] == -1
    assert ghost_state[1][decision.I_GHOST_LIVE] == 0
    np.testing.assert_allclose(ghost[decision.O_V:decision.O_V + 3], with_track[decision.O_V:decision.O_V + 3],
                               atol=1e-9)
    assert np.linalg.norm(ghost[decision.O_V:decision.O_V + 3] - [40.0, 0.0, 0.0]) > 1.0
    no_ghost = _tick(_avoid_config(core_m=0.0, ghost_s=0.0), 100_000_000, [], [], -1,
                     tuple(s.copy() for s in state))
    np.testing.assert_allclose(no_ghost[decision.O_V:decision.O_V + 3], [40.0, 0.0, 0.0], atol=1e-6)
    late = _tick(config, int((config.ghost_s + 0.2) * 1e9), [], [], -1, ghost_state)
    assert ghost_state[1][decision.I_GHOST] == -1  # forgotten
    np.testing.assert_allclose(late[decision.O_V:decision.O_V + 3], [40.0, 0.0, 0.0], atol=1e-6)  # v_d again


def _own(t_s):
    from uav_aca.schemas import Header, VehicleState
    return VehicleState(header=Header(stamp_ns=int(t_s * 1e9), seq=0, source="test"), vehicle="own",
                        position=[40.0 * t_s, 0.0, 1000.0], velocity=[40.0, 0.0, 0.0], speed_mps=40.0,
                        heading_rad=0.0, flight_path_rad=0.0, roll_rad=0.0)


def _tracks(t_s, rows):
    from uav_aca.schemas import Header, Track, Tracks
    return Tracks(header=Header(stamp_ns=int(t_s * 1e9), seq=0, source="test"), vehicle="own",
                  tracks=[Track(track_id="t0", status="confirmed", position=list(p), velocity=list(v),
                                covariance=[0.0] * 36) for p, v in rows])


def test_the_service_keeps_the_ghost_in_its_state_and_flies_what_the_kernel_flies():
    """The same head-on as above through :func:`avoidance.step`: the threat's last estimate travels in
    ``AvoidanceState`` (``ghost``, ``ghost_stamp_ns``, ``ghost_live``) and, once its track is gone, the
    command is the kernel's ghost command: mode avoid, no threat track named, the turn kept."""
    from uav_aca.services.conflict import step as conflict
    config = _avoid_config(core_m=0.0)
    conflict_config = conflict.ConflictConfig.from_scenario(load_scenario(_GHOST_SCENARIO))

    def run(state, t_s, rows):
        own, trk = _own(t_s), _tracks(t_s, rows)
        return avoidance.step(state, own, trk, conflict.step(conflict.ConflictState(), own, trk,
                                                             conflict_config)[1], config)

    state, cmd = run(avoidance.AvoidanceState(), 0.0, [([2000.0, 100.0, 1000.0], [-40.0, 0.0, 0.0])])
    assert cmd.mode == "avoid" and cmd.threat_track_id == "t0"
    assert state.ghost_stamp_ns == 0 and state.ghost_live == 1 and len(state.ghost) == 7
    state, cmd = run(state, 0.1, [])
    assert cmd.mode == "avoid" and cmd.threat_track_id is msgspec.UNSET and state.ghost_live == 0
    kernel_state = decision.initial_state()
    _tick(config, 0, [([2000.0, 100.0, 1000.0], [-40.0, 0.0, 0.0])], [state.ghost[6]], -1, kernel_state)
    kernel = _tick(config, 100_000_000, [], [], -1, kernel_state)
    np.testing.assert_allclose(cmd.velocity, kernel[decision.O_V:decision.O_V + 3], atol=1e-9)
    assert math.dist(cmd.velocity, [40.0, 0.0, 0.0]) > 1.0


@pytest.mark.parametrize("index", [4, 20])
def test_campaign_encounters_that_escaped_now_hold_the_coasting_track(index):
    """Encounters 4 (climbing) and 20 (overtaking) of seed 4, the classes model: under the paper's escape
    alone both flew V_max away from a track coasting out of the radar's view, whose reserve had grown over
    the UAV beyond the held floor as it passed (measured: main at b850275 escaped in both, 229 m and 227 m
    of separation). The held reserve flies on: avoiding, no escape, separation kept."""
    scenario, _ = generator.encounter(4, index, generator.GeneratorConfig(model="classes"))
    result = engine.fly([scenario])[0]
    assert result["alerted"] and not result["emergency"]
    assert not result["los_equipped"] and result["min_separation_equipped_m"] > 205.0


V_MIN, V_MAX, TAU, ROLL, Q_MAX, GAMMA_MAX = 20.0, 60.0, 1.0, math.radians(30), math.radians(6), math.radians(20)
PURSUIT = math.radians(3.0)


def escape(p_own, v_own, v_d, rows, reserve, horizon=60.0, pursuit=PURSUIT):
    p_tr = np.array([p for p, _ in rows], dtype=float)
    v_tr = np.array([v for _, v in rows], dtype=float)
    return np.array(escape_row(*p_own, *v_own, *v_d, p_tr, v_tr, np.array(reserve, dtype=float), len(rows),
                               horizon, V_MIN, V_MAX, TAU, ROLL, Q_MAX, GAMMA_MAX, pursuit))


def paper_escape(p_own, p_int):
    """The paper's escape: V_max straight away from the intruder."""
    r = np.asarray(p_int, float) - np.asarray(p_own, float)
    return -V_MAX * r / np.linalg.norm(r)


def flown_min(p_own, v_own, v_cmd, p_int, v_int, *, cylinder=False, pursue_dps=0.0, seconds=40.0, dt=0.1):
    """The smallest distance (``cylinder``: the smallest ``max(h / 152.4, |dz| / 30.48)``, below 1 inside the
    NMAC cylinder) when the point-mass UAV flies the guidance law toward the fixed ``v_cmd``; the intruder flies
    straight, or with ``pursue_dps`` the simulator's lead pursuit at that rate."""
    x, y, z = p_own
    psi, gamma = heading_flight_path_row(*v_own)
    speed, roll, roll_cmd = float(np.linalg.norm(v_own)), 0.0, 0.0
    vx, vy, vz = v_own
    table = np.array([[0.0, 1e15, 0.0, 0.0, 0.0, math.radians(pursue_dps)]]) if pursue_dps else np.zeros((0, 6))
    p_i, v_i = tuple(p_int), tuple(v_int)
    best = math.inf
    for tick in range(int(seconds / dt) + 1):
        h, dz = math.hypot(x - p_i[0], y - p_i[1]), z - p_i[2]
        best = min(best, max(h / 152.4, abs(dz) / 30.48) if cylinder else math.hypot(h, dz))
        moved = intruder_row(*p_i, *v_i, tick, round(dt * 1e9), table, x, y, z, vx, vy, vz)
        p_i, v_i = moved[:3], moved[3:]
        roll_cmd, q, v_c = guidance_row(vx, vy, vz, *v_cmd, roll_cmd, dt, TAU, ROLL, ROLL, Q_MAX, 0.0, 0.0, 1e-6)
        x, y, z, speed, psi, gamma, roll = point_mass_row(x, y, z, speed, psi, gamma, roll, roll_cmd, q, v_c, dt,
                                                          0.5, 3.0, ROLL, GAMMA_MAX, V_MIN, V_MAX, 1.0)
        vx, vy, vz = velocity_from_row(speed, psi, gamma)
    return best


def heading_change_deg(v_own, v):
    return math.degrees(wrap_pi_row(heading_flight_path_row(*v)[0] - heading_flight_path_row(*v_own)[0]))


def test_a_turn_away_is_flown_where_the_paper_reverses():
    # North at 40 m/s; an intruder 150 m ahead, 20 deg left, flying south-east across our nose, inside its
    # 200 m reserve. Away from it is heading 160 deg: a 160 deg right turn, ~20 s at 30 deg of bank.
    p_own, v_own = (0.0, 0.0, 1000.0), (0.0, 40.0, 0.0)
    p_int = (150 * math.sin(math.radians(-20)), 150 * math.cos(math.radians(-20)), 1000.0)
    v_int = (15.0, -30.0, 0.0)
    new = escape(p_own, v_own, v_own, [(p_int, v_int)], [200.0])
    old = paper_escape(p_own, p_int)
    assert heading_change_deg(v_own, old) == pytest.approx(160.0)
    assert abs(heading_change_deg(v_own, new)) <= 120.0 + 1e-9  # not a reversal
    assert np.linalg.norm(new) == pytest.approx(V_MAX)
    # Flown by the guidance law and the point-mass model, the new escape (a 90 deg right turn and a descent)
    # stays further out of the NMAC cylinder (0.23 of its size against 0.17: both inside, 150 m is too late).
    assert flown_min(p_own, v_own, new, p_int, v_int, cylinder=True) > flown_min(p_own, v_own, old, p_int, v_int,
                                                                            cylinder=True)


def test_overtaken_from_behind_the_escape_leaves_the_intruders_line():
    # North at 40 m/s; an intruder 150 m behind on our line at 70 m/s, inside its 200 m reserve: holding
    # the route lets it run through us; the escape turns off its line, and flown keeps more distance.
    p_own, v_own = (0.0, 0.0, 1000.0), (0.0, 40.0, 0.0)
    p_int, v_int = (0.0, -150.0, 1000.0), (0.0, 70.0, 0.0)
    new = escape(p_own, v_own, v_own, [(p_int, v_int)], [200.0])
    assert abs(heading_change_deg(v_own, new)) >= 30.0 - 1e-9 or abs(new[2]) > 1.0
    held = flown_min(p_own, v_own, v_own, p_int, v_int)
    assert held < 1.0 and flown_min(p_own, v_own, new, p_int, v_int) > 50.0


def test_the_escape_does_not_fly_into_a_second_intruders_cylinder():
    # North at 40 m/s. A, inside its 200 m reserve, 160 m west and closing at 20 m/s: away from it is due
    # east, toward B, 580 m out ahead-right, flying west, level. Flown (the turn takes 11 s), the paper's
    # escape passes inside B's NMAC cylinder; the flyable escape turns 30 deg right and descends, passes B
    # 146 m away (inside its 200 m sphere) but below its NMAC cylinder, and A as the paper's escape does.
    p_own, v_own = np.array([0.0, 0.0, 1000.0]), np.array([0.0, 40.0, 0.0])
    a = ((-160.0, 0.0, 1000.0), (20.0, 0.0, 0.0))
    b = ((500.0, 300.0, 1000.0), (-40.0, 0.0, 0.0))
    new = escape(p_own, v_own, v_own, [a, b], [200.0, 200.0])
    old = paper_escape(p_own, a[0])
    assert new[2] < -1.0  # the vertical gap
    flown_new = [flown_min(p_own, v_own, new, *x, cylinder=True) for x in (a, b)]
    flown_old = [flown_min(p_own, v_own, old, *x, cylinder=True) for x in (a, b)]
    assert flown_old[1] < 1.0 < flown_new[1]
    assert flown_new[0] > flown_old[0] - 0.01


def test_a_pursuer_from_astern_is_turned_away_from_not_run_from():
    # North at 40 m/s; a pursuer 180 m dead astern, 15 m below, at 65 m/s, aimed at the UAV and flown by the
    # simulator's lead pursuit at 3 deg/s. The paper's escape (V_max straight away: straight on) and the escape
    # scored against the straight track (straight on, descending off its line) are run down inside the NMAC
    # cylinder; the escape that predicts the pursuit turns 90 deg and climbs, and is passed outside its core.
    p_own, v_own = (0.0, 0.0, 1000.0), (0.0, 40.0, 0.0)
    p_int = (0.0, -180.0, 985.0)
    aim = -np.array(p_int, float) + p_own
    v_int = tuple(65.0 * aim / np.linalg.norm(aim))
    new = escape(p_own, v_own, v_own, [(p_int, v_int)], [200.0])
    straight = escape(p_own, v_own, v_own, [(p_int, v_int)], [200.0], pursuit=0.0)
    assert abs(heading_change_deg(v_own, new)) == pytest.approx(90.0) and new[2] > 1.0
    flown = [flown_min(p_own, v_own, c, p_int, v_int, cylinder=True, pursue_dps=3.0)
             for c in (new, straight, paper_escape(p_own, p_int))]
    assert flown[0] > 0.7 and flown[1] < 0.01 and flown[2] < 0.01


def test_against_pursuers_the_pursuit_prediction_is_the_better_escape():
    """300 pursuers inside their 200 m reserve (120-200 m out, any bearing, +-20 deg of elevation, 45-80 m/s,
    aimed at the UAV, flown by the simulator's lead pursuit at 3 deg/s): where the two predictions choose
    differently, the escape predicting the pursuit stays further out of the NMAC cylinder in most cases."""
    rng = np.random.default_rng(1)
    p_own, v_own = (0.0, 0.0, 1000.0), (0.0, 40.0, 0.0)
    better = worse = 0
    for _ in range(300):
        d, bearing, elevation = rng.uniform(120, 200), math.radians(rng.uniform(-180, 180)), math.radians(
            rng.uniform(-20, 20))
        p_int = (d * math.cos(elevation) * math.sin(bearing), d * math.cos(elevation) * math.cos(bearing),
                 1000.0 + d * math.sin(elevation))
        aim = -np.array(p_int) + p_own
        v_int = tuple(rng.uniform(45, 80) * aim / np.linalg.norm(aim))
        new = escape(p_own, v_own, v_own, [(p_int, v_int)], [200.0])
        straight = escape(p_own, v_own, v_own, [(p_int, v_int)], [200.0], pursuit=0.0)
        if not np.allclose(new, straight):
            gain = (flown_min(p_own, v_own, new, p_int, v_int, cylinder=True, pursue_dps=3.0)
                    - flown_min(p_own, v_own, straight, p_int, v_int, cylinder=True, pursue_dps=3.0))
            better, worse = better + (gain > 0), worse + (gain < 0)
    assert better + worse > 100 and better > 5 * worse  # measured: 150 better, 13 worse of 189 that differ


def test_the_predicted_track_steers_toward_the_uav_at_most_at_the_pursuit_rate():
    p, v = np.array([0.0, 0.0, 0.0]), np.array([50.0, 0.0, 0.0])
    _pursue_step(p, v, 0.0, 1000.0, 0.0, PURSUIT * STEP_S)  # the UAV 90 deg left of the track
    assert math.degrees(math.atan2(v[1], v[0])) == pytest.approx(3.0 * STEP_S)
    assert np.linalg.norm(v) == pytest.approx(50.0) and np.allclose(p, v * STEP_S)
    p, v = np.array([0.0, 0.0, 0.0]), np.array([50.0, 0.0, 0.0])
    _pursue_step(p, v, 1000.0, 1e-3, 0.0, PURSUIT * STEP_S)  # nearly on its nose: it aims exactly
    assert math.atan2(v[1], v[0]) == pytest.approx(1e-6) and np.linalg.norm(v) == pytest.approx(50.0)


@pytest.mark.parametrize("v_own", [(0.0, 0.0, 0.0), (1e-300, 0.0, 0.0), (0.0, 0.0, 60.0)])
def test_degenerate_states_give_finite_escapes(v_own):
    for p_int in [(0.0, 0.0, 1000.0), (10.0, 0.0, 1000.0)]:
        new = escape((0.0, 0.0, 1000.0), v_own, (0.0, 40.0, 0.0), [(p_int, (0.0, 0.0, 0.0))], [175.0])
        assert np.isfinite(new).all() and np.linalg.norm(new) <= V_MAX + 1e-9


finite = st.floats(-1e4, 1e4, allow_nan=False)
velocity = st.floats(-80.0, 80.0, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(finite, finite, finite, velocity, velocity, velocity, st.floats(1.0, 2e3)), min_size=1,
                max_size=4), st.tuples(velocity, velocity, velocity), st.tuples(velocity, velocity, velocity))
def test_the_escape_is_finite_and_within_the_speeds(rows, v_own, v_d):
    new = escape((0.0, 0.0, 0.0), v_own, v_d, [(r[:3], r[3:6]) for r in rows], [r[6] for r in rows])
    assert np.isfinite(new).all()
    assert np.linalg.norm(new) <= max(V_MAX, np.linalg.norm(v_d)) * (1 + 1e-12)


def test_beyond_max_cones_tracks_the_escape_scores_the_nearest():
    """12 tracks, 4 of them nearer than the rest: the tick's escape is the kernel's against the 8 nearest."""
    config = _avoid_config()
    rng = np.random.default_rng(3)
    far = [([rng.uniform(2000, 3000), rng.uniform(-500, 500), 1000.0], [-30.0, 0.0, 0.0]) for _ in range(8)]
    near = [([120.0 + 10 * k, 15.0 * k - 20.0, 1000.0 + 5 * k], [-20.0, 0.0, 0.0]) for k in range(4)]
    rows = far[:3] + near[:2] + far[3:] + near[2:]  # near rows scattered among the far ones
    reserves = [150.0 + k for k in range(len(rows))]
    out = _tick(config, 0, rows, reserves, -1, decision.initial_state())
    assert out[decision.O_MODE] == decision.EMERGENCY
    order = np.argsort([math.dist(p, (0.0, 0.0, 1000.0)) for p, _ in rows], kind="stable")[:MAX_CONES]
    kept = sorted(order.tolist())
    assert {3, 4, 10, 11} <= set(kept)
    expected = escape_row(0.0, 0.0, 1000.0, 40.0, 0.0, 0.0, 40.0, 0.0, 0.0, np.array([rows[k][0] for k in kept]),
                          np.array([rows[k][1] for k in kept]), np.array([reserves[k] for k in kept]), MAX_CONES,
                          config.lookahead_s, config.speed_min_mps, config.speed_max_mps, config.tau_s,
                          config.roll_max_rad, config.pitch_rate_max_radps, config.flight_path_max_rad,
                          config.escape_pursuit_rate_radps)
    np.testing.assert_array_equal(out[decision.O_V:decision.O_V + 3], expected)
