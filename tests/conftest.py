"""What the test modules share, the slow subprocess that runs beside the rest, and the workers' numba caches.

- ``simulated``: each shipped scenario is flown once per session, in a fresh process, after the launcher's
  warm-up; ``test_simulate`` checks what ``aca simulate`` writes of it, ``test_cold_start`` that the flight
  needed no kernel signature the warm-up had not compiled (both modules are one xdist group, so one worker
  flies each scenario once).
- ``emulated_replay``: the golden replay on an emulated platform (another OpenBLAS kernel, numba's generic CPU
  target, its own numba cache as on another machine) compiles every kernel again, about two minutes on one
  core. It starts when the session starts and its test waits for it.
- The suite runs on pytest-xdist workers (``-n auto`` in pyproject.toml). Before they start, the controller
  compiles every shipped scenario's kernels into a seed cache, on one core while the emulated replay compiles
  on the other; each worker then works in a copy of its own.
"""

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = ROOT / "tests" / "golden" / "paper_radar_12s.mcap"
EMULATED = {"OPENBLAS_CORETYPE": "Prescott", "NUMBA_CPU_NAME": "generic"}

FLY_AFTER_WARM_UP = textwrap.dedent("""
    import importlib, json, pkgutil, sys
    from pathlib import Path
    from numba.core.registry import CPUDispatcher
    import uav_aca.services.kernels as K
    from uav_aca.schemas import load_scenario
    from uav_aca.services.report import write_report
    from uav_aca.services.simulate import fly
    from uav_aca.services.warmup import warm

    def signatures():
        out = set()
        for m in pkgutil.iter_modules(K.__path__):
            mod = importlib.import_module("uav_aca.services.kernels." + m.name)
            for name, f in vars(mod).items():
                if isinstance(f, CPUDispatcher):
                    out |= {f"{m.name}.{name}{s}" for s in f.signatures}
        return out

    scenario = load_scenario(Path(sys.argv[1]).read_text() + sys.argv[2])
    warm(scenario)
    warmed = signatures()
    flight = fly(scenario)
    missed = sorted(signatures() - warmed)  # before the report, whose figures are no service's
    write_report(Path(sys.argv[3]), scenario, flight.truths, flight.consumed_commands(), flight.assessments)
    print(json.dumps({"warmed": len(warmed), "missed": missed}))
""")

WARM_EVERY_SCENARIO = textwrap.dedent("""
    import sys
    from pathlib import Path
    from uav_aca.schemas import load_scenario
    from uav_aca.services.warmup import warm
    for path in sorted(Path(sys.argv[1]).glob("*.toml")):
        warm(load_scenario(path), prefix=f"tests: {path.stem}")
""")
"""The launcher's warm-up of every shipped scenario, in one process: the kernels the workers then share."""

WORKER = os.environ.get("PYTEST_XDIST_WORKER")
"""This process's xdist worker id (``gw0``...), None in the controller or a session without workers."""


class EmulatedReplay:
    """The golden replay in a subprocess on the emulated platform, with a numba cache of its own.

    Its exit code, stdout and stderr go to files in ``folder``, so that the xdist worker that runs its test can
    wait for them in another process than the one that started it."""

    def __init__(self, folder: Path):
        self.folder = folder
        env = {**os.environ, **EMULATED, "NUMBA_CACHE_DIR": str(folder / "numba")}
        replay = [sys.executable, "-m", "uav_aca.services.cli", "replay", str(GOLDEN), "--in-process", "--json"]
        with open(folder / "out", "w") as out, open(folder / "err", "w") as err:
            self.proc = subprocess.Popen([sys.executable, "-c", EXIT_CODE_TO_FILE, str(folder / "rc"), *replay],
                                         cwd=ROOT, env=env, stdout=out, stderr=err, start_new_session=True)

    @staticmethod
    def wait(folder: Path, timeout_s: float = 600.0) -> tuple[int, str, str]:
        """Its exit code, stdout and stderr, once its exit code is written (-9 after ``timeout_s``)."""
        deadline = time.monotonic() + timeout_s
        while not (folder / "rc").exists() and time.monotonic() < deadline:
            time.sleep(0.5)
        code = int((folder / "rc").read_text()) if (folder / "rc").exists() else -9
        return code, (folder / "out").read_text(), (folder / "err").read_text()

    def stop(self) -> None:
        """Kill it and the replay it waits for (its own process group), and remove its files."""
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        self.proc.wait()
        shutil.rmtree(self.folder, ignore_errors=True)


EXIT_CODE_TO_FILE = ("import os, subprocess, sys; code = subprocess.call(sys.argv[2:]); "
                     "open(sys.argv[1] + '.new', 'w').write(str(code)); os.replace(sys.argv[1] + '.new', sys.argv[1])")
"""Runs the command and then writes its exit code, whole or not at all (a waiter polls for the file)."""
_emulated: EmulatedReplay | None = None


def _seed_the_workers_cache(config) -> None:
    """Compile every shipped scenario's kernels once, into the cache each worker then starts from a copy of.

    A numba cache written by two processes at once can index one signature's entry to the other's code
    (both take the first free file number), so workers never share one: each has its own, kept across runs."""
    cache = getattr(config, "cache", None)  # None under -p no:cacheprovider: then a cold cache per run
    seed = (cache.mkdir("numba") if cache else Path(tempfile.mkdtemp(prefix="aca-numba-"))) / "seed"
    env = {**os.environ, "NUMBA_CACHE_DIR": str(seed)}
    subprocess.run([sys.executable, "-c", WARM_EVERY_SCENARIO, str(ROOT / "deploy" / "scenarios")], cwd=ROOT,
                   env=env, check=True, timeout=900)
    os.environ["ACA_TEST_NUMBA_SEED"] = str(seed)  # the workers, started after this hook, inherit it


def pytest_configure(config):
    """In a worker, before any test module imports numba: its own numba cache, from the controller's seed."""
    seed = os.environ.get("ACA_TEST_NUMBA_SEED")
    if WORKER and seed:
        assert "numba" not in sys.modules, "numba was imported before the worker chose its cache"
        own = Path(seed).parent / WORKER
        shutil.copytree(seed, own, dirs_exist_ok=True, copy_function=_copy_if_newer)
        os.environ["NUMBA_CACHE_DIR"] = str(own)


def _copy_if_newer(src: str, dst: str) -> None:
    """What the seed compiled since the worker's last copy; the worker's own later entries stay (the seed only
    writes before the workers start, so a newer index of the seed's comes with its newer data files)."""
    if not os.path.exists(dst) or os.stat(src).st_mtime_ns > os.stat(dst).st_mtime_ns:
        shutil.copy2(src, dst)


def pytest_sessionstart(session):
    """Start the emulated replay if the session may run its test (the whole suite or its module), then, with
    workers to come, seed their cache: the replay compiles on one core while the seed compiles on the other."""
    global _emulated
    config = session.config
    if WORKER or config.option.collectonly:
        return
    paths = [Path(a.split("::")[0]).resolve() for a in config.args]
    wanted = ROOT / "tests" / "test_recording.py"
    if any(p == wanted or p in wanted.parents for p in paths):
        _emulated = EmulatedReplay(Path(tempfile.mkdtemp(prefix="aca-emulated-")))
        os.environ["ACA_TEST_EMULATED"] = str(_emulated.folder)
    if config.getoption("numprocesses", None):
        _seed_the_workers_cache(config)


def pytest_sessionfinish(session):
    if _emulated is not None:  # the workers are done: whatever is still running is no test's
        _emulated.stop()


def pytest_collection_modifyitems(items):
    """The tests that share ``simulated`` go to one worker (``--dist loadgroup``): each scenario flown once."""
    for item in items:
        if "simulated" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.xdist_group("simulated"))


@pytest.fixture(scope="session")
def emulated_replay(tmp_path_factory) -> tuple[int, str, str]:
    """The emulated platform's golden replay: its exit code, stdout and stderr."""
    started = os.environ.get("ACA_TEST_EMULATED")
    if started:
        return EmulatedReplay.wait(Path(started))
    replay = EmulatedReplay(tmp_path_factory.mktemp("emulated"))
    try:
        return replay.wait(replay.folder)
    finally:
        replay.stop()


@pytest.fixture(scope="session")
def simulated(tmp_path_factory):
    """``simulated(path, extra="")``: the scenario at ``path`` (plus the TOML ``extra``) flown after the warm-up,
    once per session: the warm-up's report (``warmed`` signatures, ``missed`` ones) and the report's folder."""
    done = {}

    def fly(path: Path, extra: str = "") -> tuple[dict, Path]:
        if (path, extra) not in done:
            out = tmp_path_factory.mktemp(path.stem)
            result = subprocess.run([sys.executable, "-c", FLY_AFTER_WARM_UP, str(path), extra, str(out)], cwd=ROOT,
                                    capture_output=True, text=True, timeout=600)
            assert result.returncode == 0, result.stderr[-3000:]
            done[path, extra] = json.loads(result.stdout.strip().splitlines()[-1]), out
        return done[path, extra]

    return fly
