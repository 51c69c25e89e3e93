"""A threat that steers toward the UAV (kernels/decision.py, ``_pursuit``): measured on its track, then flown
against with the flyable escape's velocity instead of the tangent it would follow; hand-worked cases and
flights through the services."""

import math

import msgspec
import numpy as np
import pytest

from uav_aca.schemas import load_scenario
from uav_aca.services.avoidance import step as avoidance
from uav_aca.services.kernels import decision
from uav_aca.services.simulate import fly

PURSUER = """
name = "pursuer"
duration_s = 150.0
dt_s = 0.1
[separation]
minimum_m = 150.0
lookahead_s = 60.0
[guidance]
pursuit_rate_dps = {rate}
[[vehicles]]
id = "own"
equipped = true
position = [0.0, 0.0, 1000.0]
velocity = [33.0, 0.0, 0.0]
route = [[20000.0, 0.0, 1000.0]]
[[vehicles]]
id = "intruder"
position = [1500.0, 2000.0, 1000.0]
velocity = [{vx}, -40.0, 0.0]
manoeuvres = {manoeuvres}
"""
PURSUIT = "[{ start_s = 0.0, duration_s = 120.0, pursue_turn_rate_dps = 2.5 }]"


def scenario(rate=1.0, vx=-20.0, manoeuvres=PURSUIT):
    return load_scenario(PURSUER.format(rate=rate, vx=vx, manoeuvres=manoeuvres))


def closest_m(flight):
    own = [t.position for t in flight.truths if t.vehicle == "own"]
    intruder = [t.position for t in flight.truths if t.vehicle == "intruder"]
    return min(math.dist(a, b) for a, b in zip(own, intruder))


def rotated(v, deg):
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return v[0] * c - v[1] * s, v[0] * s + v[1] * c, v[2]


@pytest.mark.parametrize("toward", [(0.0, 1000.0, 0.0), (300.0, 1000.0, 50.0)])
def test_the_turn_toward_the_uav_is_signed_by_the_side_it_is_on(toward):
    """East at 50 m/s, then 8 deg to the left (north) in 4 s: 2 deg/s toward a UAV to the north (however far
    ahead of the track it is), -2 deg/s for one to the south; no speed or no time: 0."""
    u0 = (50.0, 0.0, 0.0)
    left, right = rotated(u0, 8.0), rotated(u0, -8.0)
    rate = math.radians(2.0)
    assert decision._turn_toward(*u0, *left, *toward, 4.0) == pytest.approx(rate, rel=1e-12)
    assert decision._turn_toward(*u0, *right, *toward, 4.0) == pytest.approx(-rate, rel=1e-12)
    assert decision._turn_toward(*u0, *left, toward[0], -toward[1], toward[2], 4.0) == pytest.approx(-rate)
    assert decision._turn_toward(*u0, *u0, *toward, 4.0) == 0.0
    assert decision._turn_toward(0.0, 0.0, 0.0, *left, *toward, 4.0) == 0.0
    assert decision._turn_toward(*u0, *left, *toward, 0.0) == 0.0


def test_the_window_is_the_threats_and_starts_again_with_another():
    """The turn is measured over each full window of the threat's track and holds until the next; no threat
    (hint -1) clears it."""
    prm = avoidance.AvoidanceConfig.from_scenario(scenario(), "own").kernel_params
    state_f, state_i = decision.initial_state()
    p_own, p_tr, exact = np.array([0.0, 0.0, 1000.0]), np.array([[0.0, 2000.0, 1000.0]]), np.zeros(1)
    v0 = np.array([[50.0, 0.0, 0.0]])
    window = prm[decision.P_PURSUIT_WINDOW]
    assert window == 4.0 and prm[decision.P_PURSUIT_RATE] == pytest.approx(math.radians(1.0))
    assert not decision._pursuit(p_own, p_tr, v0, exact, 0, 0, prm, state_f, state_i)
    assert state_i[decision.I_PURSUIT] == 0
    turned = np.array([rotated(v0[0], -8.0)])  # toward the UAV, to its south: 2 deg/s
    assert not decision._pursuit(p_own, p_tr, turned, exact, 0, int(3.9e9), prm, state_f, state_i)  # not yet 4 s
    assert decision._pursuit(p_own, p_tr, turned, exact, 0, int(4e9), prm, state_f, state_i)
    assert state_f[decision.F_PURSUIT + 3] == pytest.approx(math.radians(2.0))
    assert state_i[decision.I_PURSUIT] == int(4e9)
    assert decision._pursuit(p_own, p_tr, turned, exact, 0, int(7e9), prm, state_f, state_i)  # until the next window
    assert not decision._pursuit(p_own, p_tr, turned, exact, 0, int(8e9), prm, state_f, state_i)  # it flew straight
    assert not decision._pursuit(p_own, p_tr, turned, exact, -1, int(8.1e9), prm, state_f, state_i)
    assert state_i[decision.I_PURSUIT] == -1 and state_f[decision.F_PURSUIT + 3] == 0.0
    off = msgspec.structs.replace(avoidance.AvoidanceConfig.from_scenario(scenario(), "own"), pursuit_rate_radps=0.0)
    assert not decision._pursuit(p_own, p_tr, turned, exact, 0, int(12e9), off.kernel_params, state_f, state_i)


@pytest.mark.parametrize("sigma_deg, pursuer", [(2.0, True), (3.0, False)])
def test_a_turn_counts_beyond_a_sigma_of_its_estimates_noise(sigma_deg, pursuer):
    """8 deg in 4 s with the direction's sigma 2 deg at both ends: sqrt(2) 2 / 4 = 0.71 deg/s of noise,
    2 - 0.71 >= 1 deg/s, a pursuer; with 3 deg, 2 - 1.06 < 1, not one."""
    prm = avoidance.AvoidanceConfig.from_scenario(scenario(), "own").kernel_params
    state_f, state_i = decision.initial_state()
    p_own, p_tr, sigma = np.array([0.0, 0.0, 1000.0]), np.array([[0.0, 2000.0, 1000.0]]), np.radians([sigma_deg])
    v0 = np.array([[50.0, 0.0, 0.0]])
    decision._pursuit(p_own, p_tr, v0, sigma, 0, 0, prm, state_f, state_i)
    assert decision._pursuit(p_own, p_tr, np.array([rotated(v0[0], -8.0)]), sigma, 0, int(4e9), prm, state_f,
                             state_i) is pursuer
    noise = decision.PURSUIT_SIGMAS * math.sqrt(2.0) * math.radians(sigma_deg) / 4.0
    assert state_f[decision.F_PURSUIT + 3] == pytest.approx(math.radians(2.0) - noise)


def test_the_turn_sigma_is_the_velocity_error_across_it_over_the_speed():
    """Velocity 50 m/s east, variances 4 (east), 9 (north), 1 (up) m^2/s^2: across it sqrt(9 + 1) / 50 rad;
    no speed, or a negative variance: inf."""
    x, P = np.array([0.0, 0.0, 0.0, 50.0, 0.0, 0.0]), np.zeros((6, 6))
    P[3, 3], P[4, 4], P[5, 5] = 4.0, 9.0, 1.0
    assert decision.turn_sigma(x, P) == pytest.approx(math.sqrt(10.0) / 50.0, rel=1e-12)
    out = np.empty(2)
    decision.turn_sigmas(np.array([x, np.zeros(6)]), np.array([P, P]), out)
    assert out[0] == decision.turn_sigma(x, P) and out[1] == math.inf
    P[4, 4] = -20.0
    assert decision.turn_sigma(x, P) == math.inf


def test_a_pursuer_is_kept_out_where_the_tangent_lets_it_in():
    """33 m/s east; a 45 m/s intruder 2.5 km ahead-left pursuing at 2.5 deg/s, perfect perception. The
    tangent, re-aimed at every tick, lets it in: an emergency, and 96 m at the closest. Measured as a pursuer,
    the escape's velocity keeps it out of the protected sphere (180 m), with no emergency."""
    on, off = fly(scenario()), fly(scenario(rate=0.0))
    assert "emergency" in {c.mode for c in off.commands} and closest_m(off) < 150.0
    assert "emergency" not in {c.mode for c in on.commands} and closest_m(on) > 150.0


def test_an_intruder_flying_straight_is_not_a_pursuer():
    """The intruder on a straight collision course (it would hit the UAV at t = 50 s): on or off, the same
    commands, bit for bit."""
    on, off = fly(scenario(vx=3.0, manoeuvres="[]")), fly(scenario(rate=0.0, vx=3.0, manoeuvres="[]"))
    assert {c.mode for c in on.commands} >= {"avoid"}
    assert [msgspec.json.encode(c) for c in on.commands] == [msgspec.json.encode(c) for c in off.commands]


@pytest.mark.parametrize("changes", [dict(pursuit_rate_radps=-0.1), dict(pursuit_rate_radps=math.inf),
                                     dict(pursuit_window_s=0.0), dict(pursuit_window_s=math.nan)])
def test_the_pursuit_parameters_are_validated(changes):
    config = avoidance.AvoidanceConfig.from_scenario(scenario(), "own")
    with pytest.raises(ValueError, match="pursuit_"):
        msgspec.structs.replace(config, **changes)
