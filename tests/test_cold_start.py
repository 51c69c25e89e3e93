"""Cold start: the launcher's warm-up reaches every kernel, where the cache lives, what a failed run says."""

import io
import subprocess
import sys
from pathlib import Path

import msgspec
import pytest

from uav_aca.schemas import Header, Health, key
from uav_aca.services.kernels import cache_dir
from uav_aca.services.launch import Child, HealthWatch
from uav_aca.services.runtime.bus import MemoryBus

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = sorted((ROOT / "deploy" / "scenarios").glob("*.toml"))

@pytest.mark.timeout(600)
@pytest.mark.parametrize("path,extra", [(p, "") for p in SCENARIOS]
                         + [(ROOT / "deploy" / "scenarios" / "paper.toml", '\n[sensors]\nkind = "radar"\n'),
                            (ROOT / "deploy" / "scenarios" / "crossing.toml", '\n[sensors]\nkind = "adsb"\n')],
                         ids=[p.stem for p in SCENARIOS] + ["paper-radar", "crossing-adsb"])
def test_warm_up_reaches_every_kernel_a_whole_flight_calls(path, extra, simulated):
    """Flying a scenario whole after the launcher's warm-up (its first second) needs no kernel signature
    the warm-up did not compile: the services then only load from the cache (``conftest.simulated``)."""
    report, _ = simulated(path, extra)
    assert report["warmed"] > 5 and report["missed"] == [], report


def test_cache_dir_is_numbas_own_unless_nothing_is_writable(tmp_path):
    package, user, temp = tmp_path / "pkg", tmp_path / "home" / ".cache" / "numba", tmp_path / "tmp"
    everything = lambda folder: True  # noqa: E731
    nothing = lambda folder: False  # noqa: E731
    assert cache_dir(package, user, temp, 1000, writable=everything) is None  # in-tree __pycache__
    read_only_install = lambda folder: folder == user  # noqa: E731
    assert cache_dir(package, user, temp, 1000, writable=read_only_install) is None  # numba's user cache
    assert cache_dir(package, user, temp, 1000, writable=nothing) == temp / "uav-aca-numba-1000"


def test_kernels_import_and_cache_with_an_unusable_home(tmp_path):
    """HOME unusable, NUMBA_CACHE_DIR unset: where the package dir is writable numba uses it, and the
    process never fails to import a kernel."""
    env = {"PATH": "/usr/bin:/bin", "HOME": "/nonexistent", "PYTHONPATH": str(ROOT)}
    code = ("import os, uav_aca.services.kernels.geometry as g, numpy as np; from uav_aca.services.kernels import CACHE_LOCATION;"
            "g.detect(np.zeros((1, 3)), np.ones((1, 3)), np.full((1, 3), 100.0), np.zeros((1, 3)), 10.0, 60.0);"
            "print(CACHE_LOCATION)")
    result = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, env=env,
                            timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout.strip()


def health(service, vehicle, stamp_ns, inputs=10):
    return msgspec.json.encode(Health(header=Header(stamp_ns=stamp_ns, seq=1, source=service), service=service,
                                      vehicle=vehicle, inputs=inputs, outputs=inputs, rejects=0))


def test_a_stalled_run_names_the_service_it_waits_for_and_its_log(tmp_path):
    bus = MemoryBus()
    watch = HealthWatch(bus, "aca")
    children = [Child(f"{s}-uav2", None, tmp_path / f"{s}-uav2.log", []) for s in ("perception", "estimation")]
    assert watch.late(100, ["uav2"], children).startswith("waiting for perception of uav2, which never published")
    for service in ("perception", "estimation", "conflict", "avoidance"):
        bus.publish(key("health", "uav2", "aca", service=service), health(service, "uav2", 100))
    bus.publish(key("health", "uav2", "aca", service="estimation"), health("estimation", "uav2", 50))
    bus.publish(key("health", "uav2", "aca", service="conflict"), b"{not json")  # ignored, the last good one stands
    why = watch.late(100, ["uav2"], children)
    assert why.startswith("waiting for estimation of uav2 to process t = 0.00 s: it is at t = 0.00 s"), why
    assert str(tmp_path / "estimation-uav2.log") in why
    bus.publish(key("health", "uav2", "aca", service="estimation"), health("estimation", "uav2", 100))
    assert watch.late(100, ["uav2"], children).startswith("every service processed t = 0.00 s: waiting for the sim")


def test_the_warm_up_says_once_that_it_compiles_and_how_long_it_took():
    from uav_aca.schemas import load_scenario
    from uav_aca.services.runtime.compiled import CompileMeter
    from uav_aca.services.warmup import warm

    log = io.StringIO()
    first = []
    with CompileMeter(on_first=lambda: first.append(1)) as meter:
        result = warm(load_scenario(ROOT / "deploy" / "scenarios" / "crossing.toml"), log)
    assert result.compiled == meter.compiled and len(first) == min(meter.compiled, 1)
    text = log.getvalue()
    if result.compiled:  # a cold cache in this process's view
        assert text.startswith("aca: compiling kernels, first run only") and text.count("\n") == 1
    else:
        assert text == ""


def test_kernels_compile_once_per_argument_type_not_per_constant():
    from numba import types

    from uav_aca.services.kernels.jit import njit

    @njit
    def add(a, k):
        return a + k

    @njit
    def caller(a):
        n = 0
        for _ in range(3):
            n += 1  # typed once as Literal[int](0) on the way to int64 by numba's own dispatcher
        return add(a, -1) + add(a, 5) + add(a, n)

    assert caller(2) == 1 + 7 + 5
    assert add.signatures == [(types.int64, types.int64)]


def test_kernel_cache_files_are_named_after_the_module_the_kernel_was_imported_as():
    from uav_aca.services.kernels.geometry import _detect_loop

    assert _detect_loop._cache._cache_file._index_name.startswith("uav_aca.services.kernels.geometry._detect_loop-")


@pytest.mark.parametrize("verb", ["up", "simulate"])
@pytest.mark.parametrize("text,field", [
    (None, "cannot read scenario"),
    ('name = "x"\nduration_s = "long"\n', "duration_s"),
    ('name = "x"\nduration_s = 10.0\ndt_s = 0.1\n[separation]\nminimum_m = 150.0\nlookahead_s = 60.0\n'
     '[[vehicles]]\nid = "world"\nposition = [0.0, 0.0, 0.0]\nvelocity = [10.0, 0.0, 0.0]\n', "reserved for the sim"),
    ('name = "x"\nduration_s = 10.0\ndt_s = 0.1\n[separation]\nminimum_m = 150.0\nlookahead_s = 60.0\n'
     '[[vehicles]]\nid = "@uav"\nposition = [0.0, 0.0, 0.0]\nvelocity = [10.0, 0.0, 0.0]\n', "vehicles[0].id"),
], ids=["missing", "wrong-type", "world", "verbatim-chunk"])
def test_a_bad_scenario_is_one_line_naming_the_field_and_exit_2(tmp_path, verb, text, field):
    path = tmp_path / "bad.toml"
    if text is not None:
        path.write_text(text)
    args = [verb, str(path)] + (["--out", str(tmp_path / "out")] if verb == "simulate" else [])
    result = subprocess.run([sys.executable, "-m", "uav_aca.services.cli", *args], cwd=tmp_path,
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 2, result.stderr
    assert "Traceback" not in result.stderr and field in result.stderr and result.stderr.count("\n") == 1, \
        result.stderr


def test_a_cached_kernel_is_keyed_by_every_kernel_source(tmp_path):
    """numba re-checks only a function's own file: a caller cached before its callee's file changed would
    run the old callee. The digest in the cache key covers the folder's every source and the caller's."""
    from uav_aca.services.kernels import jit

    (tmp_path / "callee.py").write_text("def f(x):\n    return x + 1\n")
    caller = tmp_path / "caller.py"
    caller.write_text("def g(x):\n    return f(x)\n")
    before = jit.sources_digest(str(caller), tmp_path)
    jit.sources_digest.cache_clear()
    (tmp_path / "callee.py").write_text("def f(x):\n    return x + 2\n")
    assert jit.sources_digest(str(caller), tmp_path) != before
    from uav_aca.services.kernels.angles import wrap_pi_row

    key = wrap_pi_row._cache._index_key((), wrap_pi_row.targetctx.codegen())
    assert key[-1] == jit.sources_digest(wrap_pi_row.py_func.__code__.co_filename)
