"""The held reserve and the ghost (kernels/decision.py), by hand-worked cases, and campaign encounters they
change."""

import math

import msgspec
import numpy as np
import pytest

from uav_aca.schemas import load_scenario
from uav_aca.services.avoidance import step as avoidance
from uav_aca.services.kernels import decision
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
    through the UAV (no closure, mode avoid); without it (core_m 0) the escape; below the floor, the paper's
    escape, V_max straight away from the track."""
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
    away = -(np.array(inner[0][0]) - [0.0, 0.0, 1000.0]) / d * config.speed_max_mps
    np.testing.assert_allclose(below[decision.O_V:decision.O_V + 3], away, atol=1e-9)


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
