"""``dynamics = "jsbsim"``: the inner loop tracks bank and pitch-rate steps, the paper encounter flown on JSBSim
resolves, the flight is deterministic, and a bad command never reaches JSBSim."""

import math
from pathlib import Path

import msgspec
import numpy as np
import pytest

from uav_aca.schemas import AvoidanceCommand, Geodetic, Header, VehicleLimits, load_scenario
from uav_aca.schemas.geodetic import enu_vector_from_local, local_vector_from_enu
from uav_aca.services.report import summarise
from uav_aca.services.sim import step as sim
from uav_aca.services.sim.jsbsim_fdm import JsbsimVehicle, substeps
from uav_aca.services.simulate import fly

SCENARIOS = Path(__file__).resolve().parents[1] / "deploy" / "scenarios"
DT = 0.05


def _fly(commands, speed=40.0):
    """A c172p trimmed level east at ``speed`` flown through ``commands`` (one per tick): bank, flight path
    (deg), airspeed and altitude per tick, and the vehicle."""
    v = JsbsimVehicle([0.0, 0.0, 1000.0], [speed, 0.0, 0.0], VehicleLimits(), DT)
    rows = []
    for k, cmd in enumerate(commands):
        p, vel, roll = v.fly(k, cmd)
        rows.append((math.degrees(roll), math.degrees(math.atan2(vel[2], math.hypot(vel[0], vel[1]))),
                     v.measured().airspeed, p[2], math.degrees(v.measured().beta)))
    return np.array(rows), v


def test_trimmed_start_is_the_scenario_state():
    v = JsbsimVehicle([100.0, -200.0, 1000.0], [0.0, 45.0, 0.0], VehicleLimits(), DT)
    p, vel, roll = v.state()
    assert np.allclose(p, [100.0, -200.0, 1000.0], atol=0.01) and np.allclose(vel, [0.0, 45.0, 0.0], atol=0.01)
    assert abs(roll) < math.radians(0.1) and substeps(DT) == 6 and v.dt == pytest.approx(DT / 6)


def test_an_untrimmable_start_says_so():
    with pytest.raises(RuntimeError, match="cannot trim its c172p at the vehicle's initial 90.0 m/s"):
        JsbsimVehicle([0.0, 0.0, 1000.0], [90.0, 0.0, 0.0], VehicleLimits(), DT)


def test_bank_step_is_tracked():
    """30 deg from tick 20 for 10 s: 90 % within 2.5 s, overshoot under 2 deg, within 1.5 deg after 4 s, the
    turn coordinated (sideslip under 6 deg on the step) and the altitude held within 5 m."""
    phi = math.radians(30.0)
    rows, _ = _fly([(phi if 20 <= k < 220 else 0.0, 0.0, 40.0) for k in range(220)])
    bank = rows[:, 0]
    assert bank[:20].max() < 0.5
    assert bank[20 + 50] > 27.0
    assert bank[20:].max() < 32.0
    assert np.abs(bank[20 + 80:] - 30.0).max() < 1.5
    assert np.abs(rows[:, 4]).max() < 6.0 and np.abs(rows[:, 3] - 1000.0).max() < 5.0


def test_pitch_rate_step_is_tracked():
    """2 deg/s of flight-path rate for 2 s: the rate within 0.3 deg/s of it from 0.75 s in, then the path
    held at 4 deg within 0.8 deg and its rate back under 0.2 deg/s within 1.5 s."""
    q = math.radians(2.0)
    rows, _ = _fly([(0.0, q if 20 <= k < 60 else 0.0, 40.0) for k in range(140)])
    rate = np.diff(rows[:, 1]) / DT  # rate[k]: over tick k -> k + 1, flying command k + 1
    assert np.abs(rate[20 + 15:59] - 2.0).max() < 0.3
    assert np.abs(rows[60 + 30:, 1] - 4.0).max() < 0.8
    assert np.abs(rate[60 + 30:]).max() < 0.2


def test_stall_protection_holds_a_pull_at_low_speed():
    """At 30 m/s, a 30 deg bank and the full 6 deg/s pitch rate for 20 s (the overtaken encounter's reversal,
    held): the angle of attack stays below the lift table's peak (16 deg) and the airspeed above 25 m/s."""
    v = JsbsimVehicle([0.0, 0.0, 1000.0], [30.0, 0.0, 0.0], VehicleLimits(), DT)
    alpha, speed = [], []
    for k in range(400):
        v.fly(k, (math.radians(30.0), math.radians(6.0), 30.0))
        alpha.append(math.degrees(v.measured().alpha))
        speed.append(v.measured().airspeed)
    assert max(alpha) < 15.0 and min(speed) > 25.0


def test_bad_command_never_reaches_jsbsim():
    rows, v = _fly([(math.radians(20.0), 0.0, 40.0)] * 20)
    before = v.setpoint
    for k, bad in enumerate([(math.nan, 0.0, 40.0), (0.0, math.inf, 40.0), (0.0, 0.0, -math.inf)]):
        p, vel, roll = v.fly(20 + k, bad)
        assert v.setpoint == before and all(math.isfinite(x) for x in (*p, *vel, roll))
    assert v.rejected == 3
    for name in ("fcs/aileron-cmd-norm", "fcs/elevator-cmd-norm", "fcs/rudder-cmd-norm", "fcs/throttle-cmd-norm"):
        assert math.isfinite(v.fdm[name])


def _paper(seconds: float):
    scenario = load_scenario(SCENARIOS / "paper_jsbsim.toml")
    return msgspec.structs.replace(scenario, duration_s=seconds)


def test_sim_state_is_stepped_once_and_nan_is_held():
    scenario = _paper(1.0)
    cfg = sim.SimConfig.from_scenario(scenario)
    assert cfg.jsbsim_rows == [0]
    state, truths = sim.init(scenario, cfg)
    nan = AvoidanceCommand(header=Header(stamp_ns=0, seq=0, source="test"), vehicle="uav2", mode="nominal",
                           velocity=[40.0, 0.0, 0.0], roll_cmd_rad=math.nan, pitch_rate_cmd_radps=0.0,
                           speed_cmd_mps=40.0)
    new, truths = sim.step(state, {"uav2": nan}, cfg)
    assert state.fdm[0].rejected == 1 and all(math.isfinite(x) for x in (*truths[0].position, truths[0].roll_rad))
    with pytest.raises(RuntimeError, match="stepped once"):
        sim.step(state, {}, cfg)
    sim.step(new, {}, cfg)


def test_paper_encounter_on_jsbsim_resolves_and_is_deterministic():
    """60 s of the paper encounter (closest approach at t = 50 s) on JSBSim, twice: no loss of separation,
    bank within its limit, and the same truths bit for bit."""
    scenario = _paper(60.0)
    a, b = fly(scenario), fly(scenario)
    enc = msgspec.json.Encoder()
    assert [enc.encode(t) for t in a.truths] == [enc.encode(t) for t in b.truths]
    summary = summarise(scenario, a.truths, a.consumed_commands())
    assert not summary["loss_of_separation"] and summary["min_separation_m"] > 150.0
    own = summary["vehicles"]["uav2"]
    assert own["dynamics"] == "jsbsim" and own["time_in_mode_s"]["avoid"] > 10.0
    assert own["max_abs_roll_deg"] < scenario.limits.roll_max_deg + 3.0


def test_dynamics_is_for_equipped_vehicles():
    text = (SCENARIOS / "paper.toml").read_text().replace(
        'velocity = [-40.0, 0.0, 0.0]', 'velocity = [-40.0, 0.0, 0.0]\ndynamics = "jsbsim"')
    with pytest.raises(Exception, match="only equipped vehicles"):
        load_scenario(text)


def test_local_vectors_turn_with_the_vertical():
    """A vertical 64 km east of the origin on the equator leans east by 64 km / a = 10.03 mrad in the origin's
    axes; the inverse brings it back."""
    origin = Geodetic(lat_deg=0.0, lon_deg=0.0, alt_m=0.0)
    lon = math.degrees(64_000.0 / 6_378_137.0)
    e, n, u = enu_vector_from_local(0.0, 0.0, 1.0, 0.0, lon, origin)
    assert math.atan2(e, u) == pytest.approx(64_000.0 / 6_378_137.0, rel=1e-9) and abs(n) < 1e-12
    assert np.allclose(local_vector_from_enu(e, n, u, 0.0, lon, origin), (0.0, 0.0, 1.0), atol=1e-12)
