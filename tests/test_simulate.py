"""`aca simulate` on every shipped scenario, determinism, and the unequipped baseline."""

import csv
import json
from pathlib import Path

import msgspec
import pytest

from uav_aca.schemas import load_scenario
from uav_aca.services.cli import main
from uav_aca.services.report import FIGURES
from uav_aca.services.simulate import fly

SCENARIOS = sorted((Path(__file__).resolve().parents[1] / "deploy" / "scenarios").glob("*.toml"))


def test_scenarios_shipped():
    names = {p.stem for p in SCENARIOS}
    assert {"paper", "crossing", "overtaking", "climbing", "vertical", "cylinder"} <= names


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.stem)
def test_simulate_every_scenario(path, tmp_path):
    assert main(["simulate", str(path), "--out", str(tmp_path)]) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    scenario = load_scenario(path)
    assert summary["loss_of_separation"] is False
    assert summary["min_separation_m"] > scenario.separation.minimum_m
    assert summary["max_abs_roll_cmd_deg"] <= scenario.limits.roll_max_deg + 1e-9
    assert summary["max_abs_pitch_rate_cmd_dps"] <= scenario.limits.pitch_rate_max_dps + 1e-9
    for vehicle in summary["vehicles"].values():
        assert vehicle["rejoined_route"], vehicle
        assert vehicle["time_in_mode_s"].get("avoid", 0) > 0  # every scenario is a real conflict
    for name in FIGURES:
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


def test_collector_keeps_only_rising_stamps_per_key():
    """A stale, replayed or far-future message on a collected key never reaches the report."""
    from uav_aca.schemas import Header, VehicleState, key
    from uav_aca.services.runtime.bus import MemoryBus
    from uav_aca.services.runtime.node import MAX_STAMP_JUMP_NS
    from uav_aca.services.simulate import Collector, Flight

    bus, flight = MemoryBus(), Flight(load_scenario(SCENARIOS[0]))
    collector = Collector(flight, bus, "aca")

    def truth(vehicle, stamp):
        msg = VehicleState(header=Header(stamp_ns=stamp, seq=0, source="sim"), vehicle=vehicle,
                           position=[0.0, 0.0, 100.0], velocity=[30.0, 0.0, 0.0], speed_mps=30.0, heading_rad=1.5,
                           flight_path_rad=0.0, roll_rad=0.0)
        bus.publish(key("truth", vehicle), msgspec.json.encode(msg))

    for vehicle, stamp in [("a", 0), ("b", 0), ("a", 100), ("a", 100), ("a", 50), ("b", 100),
                           ("a", 100 + MAX_STAMP_JUMP_NS + 1), ("a", 200)]:
        truth(vehicle, stamp)
    assert [(t.vehicle, t.header.stamp_ns) for t in flight.truths] == [("a", 0), ("b", 0), ("a", 100), ("b", 100),
                                                                        ("a", 200)]
    assert collector.rejected == 3
