"""Monte Carlo campaigns: the engine against the services, batch independence, dumps, statistics."""

import json
import math
import subprocess
import sys

import msgspec
import numpy as np
import pytest

from uav_aca.schemas import Adsb, Perfect, Radar, load_scenario
from uav_aca.services.montecarlo import campaign, engine, generator, stats
from uav_aca.services.report import summarise
from uav_aca.services.simulate import fly

SHORT = dict(model="classes", duration_s=45.0, time_to_cpa_s=(20.0, 35.0))
"""Short flights for the tests: the closest approach still inside the flight."""


def summary_of(scenario):
    flight = fly(scenario)
    return summarise(scenario, flight.truths, flight.consumed_commands())


@pytest.mark.parametrize("sensors", [Perfect(), Radar(), Radar(range_rate_std_mps=1.0), Adsb()],
                         ids=["perfect", "radar", "doppler", "adsb"])
def test_the_engine_flies_what_the_services_fly(sensors):
    """Bit for bit: the compiled closed loop and the message pipeline give the same minimum separation."""
    config = generator.GeneratorConfig(sensors=sensors, manoeuvring_fraction=0.5, **SHORT)
    for index in range(3):
        scenario, _ = generator.encounter(7, index, config)
        result = engine.fly([scenario])[0]
        summary = summary_of(scenario)
        assert result["min_separation_equipped_m"] == summary["min_separation_m"]
        assert bool(result["los_equipped"]) == summary["loss_of_separation"]
        assert result["intruders"] == len(scenario.vehicles) - 1
        assert not result["track_overflow"]


def test_the_unequipped_twin_flies_straight():
    config = generator.GeneratorConfig(sensors=Perfect(), max_intruders=1, manoeuvring_fraction=0.0, **SHORT)
    for index in range(5):
        g = generator.generate(3, index, config)
        result = engine.fly([g.scenario])[0]
        # Straight flight: the sampled miss distance at the sampled time, up to the tick grid.
        drawn = g.intruders[0]
        own, intruder = g.scenario.vehicles
        rel_p = np.subtract(intruder.position, own.position)
        rel_v = np.subtract(intruder.velocity, own.velocity)
        ticks = np.arange(round(g.scenario.duration_s / g.scenario.dt_s) + 1) * g.scenario.dt_s
        sampled = np.linalg.norm(rel_p + ticks[:, None] * rel_v, axis=1).min()
        assert result["min_separation_unequipped_m"] == pytest.approx(sampled, rel=1e-9)
        assert result["min_separation_unequipped_m"] >= drawn.miss_distance_m - 1e-6


def test_a_shipped_scenario_matches_aca_simulate():
    scenario = load_scenario("deploy/scenarios/manoeuvring.toml")
    assert engine.fly([scenario])[0]["min_separation_equipped_m"] == summary_of(scenario)["min_separation_m"]
    two = load_scenario("deploy/scenarios/two_equipped.toml")
    with pytest.raises(ValueError, match="one equipped vehicle"):
        engine.fly([two])


@pytest.mark.timeout(300)
def test_results_do_not_depend_on_batches_or_workers():
    encounters = msgspec.structs.replace(generator.GeneratorConfig(), **SHORT)
    a, _ = campaign.run(campaign.CampaignConfig(n=18, seed=5, encounters=encounters, batch_size=4), workers=1,
                        progress=False)
    b, _ = campaign.run(campaign.CampaignConfig(n=18, seed=5, encounters=encounters, batch_size=7), workers=2,
                        progress=False)
    assert a.tobytes() == b.tobytes()
    assert list(a["id"]) == list(range(18))
    alone = campaign.fly_batch(campaign.CampaignConfig(n=18, seed=5, encounters=encounters), 11, 12)
    assert alone.tobytes() == a[11:12].tobytes()


@pytest.mark.timeout(300)
def test_dumped_encounters_refly_with_aca_simulate(tmp_path):
    encounters = msgspec.structs.replace(generator.GeneratorConfig(), **SHORT)
    config = campaign.CampaignConfig(n=3, seed=9, encounters=encounters)
    results = campaign.fly_batch(config, 0, 3)
    campaign.dump(config, results, tmp_path)
    lines = [json.loads(line) for line in (tmp_path / "results.jsonl").read_text().splitlines()]
    assert [line["id"] for line in lines] == [0, 1, 2]
    assert {"class", "min_separation_unequipped_m", "min_separation_equipped_m", "nmac_equipped"} <= set(lines[0])
    line = lines[2]
    out = tmp_path / "refly"
    done = subprocess.run([sys.executable, "-m", "uav_aca.services.cli", "simulate", str(tmp_path / line["scenario"]),
                           "--out", str(out)], capture_output=True, text=True)
    assert done.returncode in (0, 1), done.stderr
    assert json.loads((out / "summary.json").read_text())["min_separation_m"] == line["min_separation_equipped_m"]


@pytest.mark.timeout(600)
def test_ten_thousand_straight_single_intruders_with_perfect_sensing_lose_no_separation():
    """The issue's first must-show: 10,000 encounters, 120 s each, perfect sensing, straight intruders."""
    encounters = generator.GeneratorConfig(model="classes", sensors=Perfect(), max_intruders=1, manoeuvring_fraction=0.0)
    results, _ = campaign.run(campaign.CampaignConfig(n=10_000, seed=2026, encounters=encounters, batch_size=500),
                              progress=False)
    summary = stats.summary(results)
    assert summary["encounters"] == 10_000
    assert summary["los_unequipped"] > 3000  # the set is a hard one: most would lose separation unequipped
    assert summary["los_equipped"] == 0 and summary["nmac_equipped"] == 0


def test_cli_writes_json_dump_and_plots(tmp_path):
    done = subprocess.run(
        [sys.executable, "-m", "uav_aca.services.cli", "montecarlo", "--n", "4", "--seed", "1", "--workers", "1",
         "--sensors", "adsb", "--intruders", "2", "--json", str(tmp_path / "r.json"), "--dump",
         str(tmp_path / "dump"), "--plots", str(tmp_path / "plots"), "--no-progress"],
        capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    report = json.loads((tmp_path / "r.json").read_text())
    for key in ("encounters", "los_unequipped", "los_equipped", "nmac_unequipped", "nmac_equipped", "risk_ratio",
                "risk_ratio_ci", "induced_los", "route", "encounters_per_s", "by_class"):
        assert key in report
    assert report["encounters"] == 4 and report["encounters_per_s"] > 0
    assert len(list((tmp_path / "dump").glob("*.toml"))) == 4
    assert all((tmp_path / "plots" / name).stat().st_size > 0 for name in ("min_separation.png", "risk_ratio.png"))


# --------------------------------------------------------------------------
# Statistics
# --------------------------------------------------------------------------
def test_wilson_interval_hand_worked():
    z2n = stats.Z95 ** 2 / 100
    low, high = stats.wilson(0, 100)
    assert low == 0.0 and high == pytest.approx(z2n / (1 + z2n))  # 0.0370: the known 0/100 upper limit
    low, high = stats.wilson(50, 100)
    assert (low + high) / 2 == pytest.approx(0.5) and high - low == pytest.approx(2 * 0.0958, abs=1e-3)


def test_risk_ratio_interval_cases():
    assert stats.risk_ratio(3, 0, 100) == (None, None)
    ratio, (low, high) = stats.risk_ratio(0, 40, 1000)
    assert ratio == 0.0 and low == 0.0 and 0.0 < high < 0.2
    ratio, (low, high) = stats.risk_ratio(40, 40, 1000)
    assert ratio == 1.0 and low < 1.0 < high


def test_risk_ratio_interval_covers_the_truth():
    """95 % intervals cover the true ratio of independent proportions at least ~95 % of the time."""
    rng = np.random.default_rng(12)
    n, p1, p2 = 2000, 0.01, 0.2
    draws = zip(rng.binomial(n, p1, 2000), rng.binomial(n, p2, 2000))
    covered = [low <= p1 / p2 <= high for a, b in draws for low, high in [stats.risk_ratio(int(a), int(b), n)[1]]]
    assert np.mean(covered) >= 0.93


def test_summary_counts_and_induced_losses():
    results = engine.empty(4)
    results["los_unequipped"] = [True, True, False, False]
    results["los_equipped"] = [False, True, True, False]
    results["nmac_unequipped"] = [True, True, False, False]
    results["nmac_equipped"] = [False, True, False, False]
    results["class_index"] = [0, 0, 1, 1]
    s = stats.summary(results)
    assert (s["los_unequipped"], s["los_equipped"], s["induced_los"]) == (2, 2, 1)
    assert s["induced_los_rate"] == 0.5 and s["risk_ratio"] == 0.5
    by = stats.by_class(results, list(generator.CLASSES))
    assert set(by) == {"head_on", "crossing"} and by["crossing"]["risk_ratio"] is None
    assert math.isclose(by["head_on"]["risk_ratio"], 0.5)
