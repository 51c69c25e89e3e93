"""``aca bench``: the reports' shape and the baselines' correctness (no timing thresholds)."""

import json
import math

import numpy as np
import pytest

from uav_aca.services.bench import bench_core, make_mix, numpy_detect
from uav_aca.services.kernels.geometry import detect


def positive_finite(x):
    return isinstance(x, float) and math.isfinite(x) and x > 0.0


def test_bench_core_quick_reports_positive_finite_figures():
    report = bench_core(quick=True)
    json.dumps(report)  # JSON-ready for the CLI
    sizes = ["1", "1000", "100000"]
    for key in ("detect_pairs_per_s", "resolve_pairs_per_s"):
        assert list(report[key]) == sizes
        assert all(positive_finite(v) for v in report[key].values()), report[key]
    for key in ("single_pair_us", "single_detect_us", "numpy_detect_pairs_per_s", "speedup_vs_numpy"):
        assert positive_finite(report[key]), (key, report[key])
    assert report["quick"] is True
    assert set(report["targets_met"]) == set(report["targets"])
    met = report["targets_met"]  # quick never reaches N = 1e6: those are not measured, not "false"
    assert met["detect_pairs_per_s_at_1e6"] is None and met["resolve_pairs_per_s_at_1e6"] is None
    assert isinstance(met["single_pair_us_max"], bool)
    m = report["machine"]
    assert m["cpu"] and m["python"] and m["numpy"] and m["numba"]
    assert isinstance(m["cores"], int) and m["cores"] >= 1
    assert 0.35 < report["mix"]["conflict_fraction"] < 0.65  # "about half in conflict"


def test_mix_is_seeded_and_half_in_conflict():
    a, b = make_mix(20_000), make_mix(20_000)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    conflict = detect(*a, 150.0, 60.0).conflict
    assert 0.4 < conflict.mean() < 0.6


def test_numpy_baseline_agrees_with_the_kernel():
    p_o, v_o, p_i, v_i = make_mix(20_000, seed=3)
    v_i[:5] = v_o[:5]  # zero relative speed rows
    det = detect(p_o, v_o, p_i, v_i, 150.0, 60.0)
    conflict, t_cpa, d_cpa = numpy_detect(p_o, v_o, p_i, v_i, 150.0, 60.0)
    np.testing.assert_allclose(t_cpa, det.t_cpa_s, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(d_cpa, det.d_cpa_m, rtol=1e-9, atol=1e-6)
    np.testing.assert_array_equal(conflict, det.conflict)


@pytest.mark.timeout(300)
def test_bench_montecarlo_reports_rates_and_the_services_agree():
    from uav_aca.services.montecarlo.bench import bench_montecarlo

    report = bench_montecarlo(n=8, n_single=2, n_services=1)
    for key in ("encounters_per_s", "single_process_encounters_per_s", "services_encounters_per_s"):
        assert math.isfinite(report[key]) and report[key] > 0
    assert report["services_match_engine"] is True
    assert report["encounters"] == 8


@pytest.mark.timeout(240)
def test_bench_pipeline_reports_latency_rate_and_where_the_cpu_goes():
    from uav_aca.services.bench_pipeline import bench_pipeline

    report = bench_pipeline(ticks=90, blocks=3)
    json.dumps(report)
    for key in ("latency_us", "floor_us"):
        assert report[key]["p50"] <= report[key]["p99"] and positive_finite(report[key]["p50"]), report[key]
    assert positive_finite(report["lockstep_ticks_per_s"]) and positive_finite(report["floor_ticks_per_s"])
    assert report["ticks"] == 90
    cpu = report["cpu_us_per_tick"]
    assert set(cpu["pipeline"]) == {"router", "driver", "perception-uav2", "estimation-uav2", "conflict-uav2",
                                    "avoidance-uav2"}
    assert set(cpu["floor"]) == {"router", "driver", "relay-0", "relay-1", "relay-2", "relay-3"}
    assert sum(cpu["pipeline"].values()) > 0 and sum(cpu["floor"].values()) > 0
    assert set(report["step_p50_us"]) == {"perception", "estimation", "conflict", "avoidance"}
    assert all(positive_finite(v) for v in report["step_p50_us"].values()), report["step_p50_us"]
