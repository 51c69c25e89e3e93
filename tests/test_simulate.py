"""`aca simulate` on every shipped scenario, determinism, and the unequipped baseline."""

import csv
import json
from pathlib import Path

import msgspec
import pytest

from uav_aca.schemas import load_scenario
from uav_aca.services.alert_timeline import ALERT_FIGURE
from uav_aca.services.report import FIGURES
from uav_aca.services.simulate import fly

SCENARIOS = sorted((Path(__file__).resolve().parents[1] / "deploy" / "scenarios").glob("*.toml"))


def test_scenarios_shipped():
    names = {p.stem for p in SCENARIOS}
    assert {"paper", "crossing", "overtaking", "climbing", "vertical", "cylinder"} <= names


@pytest.mark.timeout(600)
@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.stem)
def test_simulate_every_scenario(path, simulated):
    """What ``aca simulate`` writes of every shipped scenario (flown once, ``conftest.simulated``)."""
    _, tmp_path = simulated(path)
    summary = json.loads((tmp_path / "summary.json").read_text())
    scenario = load_scenario(path)
    assert summary["loss_of_separation"] is False
    assert summary["min_separation_m"] > scenario.separation.minimum_m
    assert summary["max_abs_roll_cmd_deg"] <= scenario.limits.roll_max_deg + 1e-9
    assert summary["max_abs_pitch_rate_cmd_dps"] <= scenario.limits.pitch_rate_max_dps + 1e-9
    for vehicle in summary["vehicles"].values():
        assert vehicle["rejoined_route"], vehicle
        assert vehicle["time_in_mode_s"].get("avoid", 0) > 0  # every scenario is a real conflict
    for name in (*FIGURES, ALERT_FIGURE):
        assert (tmp_path / name).stat().st_size > 10_000
    with open(tmp_path / "trajectory.csv") as f:
        rows = list(csv.DictReader(f))
    ticks = round(scenario.duration_s / scenario.dt_s) + 1
    assert len(rows) == ticks * len(scenario.vehicles)
    assert {"t_s", "vehicle", "x", "y", "z", "vx", "vy", "vz", "mode", "roll_cmd_rad"} <= set(rows[0])
    equipped = {v.id for v in scenario.vehicles if v.equipped}
    assert all(r["mode"] for r in rows[:-len(scenario.vehicles)] if r["vehicle"] in equipped)


def test_unequipped_paper_encounter_loses_separation(tmp_path):
    text = (SCENARIOS[0].parent / "paper.toml").read_text().replace("equipped = true", "equipped = false")
    flight = fly(load_scenario(text))
    assert flight.consumed_commands() == []
    from uav_aca.services.report import summarise

    summary = summarise(flight.scenario, flight.truths, flight.consumed_commands())
    assert summary["loss_of_separation"] and summary["min_separation_m"] == pytest.approx(1000**0.5, rel=1e-3)


def test_flight_is_deterministic():
    scenario = load_scenario(SCENARIOS[0].parent / "paper.toml")
    a, b = fly(scenario), fly(scenario)
    enc = msgspec.json.Encoder()
    for kind in ("truths", "assessments", "commands"):
        assert [enc.encode(m) for m in getattr(a, kind)] == [enc.encode(m) for m in getattr(b, kind)]


def test_recorded_messages_carry_stamps_from_the_scenario_clock():
    scenario = load_scenario(SCENARIOS[0].parent / "paper.toml")
    flight = fly(scenario)
    stamps = sorted({t.header.stamp_ns for t in flight.truths})
    assert stamps[:3] == [0, 50_000_000, 100_000_000]
    assert [c.header.stamp_ns for c in flight.consumed_commands()] == stamps[:-1]


def test_collector_keeps_exactly_the_sim_s_ticks_and_the_commands_it_flew():
    """A truth must be its vehicle's next tick; a command is kept when a truth says the sim flew it, whichever
    came first; a stale or repeated message is counted; a truth ahead of the sequence, a second truth of a
    tick, an answer past the run's end and, in lockstep, a command the sim never flew fail the run."""
    from uav_aca.schemas import AvoidanceCommand, Header, VehicleState, crc32_of, key
    from uav_aca.services.runtime.bus import MemoryBus
    from uav_aca.services.simulate import AHEAD, CONFLICTING, MALFORMED, REPEATED, Collector, Flight

    scenario = load_scenario(SCENARIOS[0])
    dt = round(scenario.dt_s * 1e9)
    bus, flight = MemoryBus(), Flight(scenario)
    Collector(flight, bus, "aca")

    def command(tick, roll=0.0, publish=True):
        msg = AvoidanceCommand(header=Header(stamp_ns=tick * dt, seq=tick, source="avoidance"), vehicle="a",
                               mode="nominal", velocity=[30.0, 0.0, 0.0], roll_cmd_rad=roll,
                               pitch_rate_cmd_radps=0.0, speed_cmd_mps=30.0)
        if publish:
            bus.publish(key("command", "a"), msgspec.json.encode(msg))
        return msg

    def truth(vehicle, tick, x=0.0, source="sim", flew=None):
        msg = VehicleState(header=Header(stamp_ns=tick * dt, seq=tick, source=source), vehicle=vehicle,
                           position=[x, 0.0, 100.0], velocity=[30.0, 0.0, 0.0], speed_mps=30.0, heading_rad=1.5,
                           flight_path_rad=0.0, roll_rad=0.0,
                           command_crc32=-1 if flew is None else crc32_of(command(flew, publish=False)))
        bus.publish(key("truth", vehicle), msgspec.json.encode(msg))

    truth("a", 0), truth("b", 0), command(0)
    truth("a", 1, flew=0), truth("a", 1, flew=0)  # the same bytes again: a repeat
    command(1, roll=0.3)  # never flown
    truth("a", 2, flew=1)  # the sim says it flew command 1 (roll 0): owed until it comes
    assert [c.header.stamp_ns // dt for c in flight.commands] == [0] and not flight.complete()
    command(1)
    assert [(c.header.stamp_ns // dt, c.roll_cmd_rad) for c in flight.commands] == [(0, 0.0), (1, 0.0)]
    command(0)  # a replay of a flown command
    truth("b", 1), truth("a", 4)  # a jump
    truth("a", 1, flew=0)  # a stale one
    truth("a", 2, x=5.0, flew=1)  # a second, different truth of tick 2: from nowhere
    truth("b", 2, source="viz")  # not the sim's
    command(round(scenario.duration_s / scenario.dt_s) + 1)  # past the run's end
    assert [(t.vehicle, t.header.stamp_ns // dt) for t in flight.truths] == [("a", 0), ("b", 0), ("a", 1), ("a", 2),
                                                                             ("b", 1)]
    assert flight.outside == {("truth", REPEATED): 2, ("truth", AHEAD): 1, ("truth", CONFLICTING): 1,
                              ("truth", MALFORMED): 1, ("command", AHEAD): 1, ("command", REPEATED): 1}
    why = flight.untrustworthy()
    assert why.startswith("messages outside the sim's tick sequence: 1 command ahead of the sequence, "
                          "1 command not flown, 1 truth ahead of the sequence, 1 truth conflicting; first seen: "), why
    assert "truth of a at t = 0.20 s after t = 0.10 s" in why
    flight.restarts = 1  # a restarted avoidance answers again what its predecessor had: not flown, not forged
    assert "not flown" not in flight.untrustworthy()