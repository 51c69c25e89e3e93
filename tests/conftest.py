"""Work two test modules share, and the one slow subprocess that runs beside the collection.

- ``simulated``: each shipped scenario is flown once per session, in a fresh process, after the launcher's
  warm-up; ``test_simulate`` checks what ``aca simulate`` writes of it, ``test_cold_start`` that the flight
  needed no kernel signature the warm-up had not compiled.
- ``emulated_replay``: the golden replay on an emulated platform (another OpenBLAS kernel, numba's generic CPU
  target, its own numba cache as on another machine) compiles every kernel again, about two minutes on one
  core. It starts when the session starts, so that it compiles beside the collection's own first compile on
  the other core, and its test waits for it.
"""

import json
import os
import shutil
import subprocess
import sys
import tempfile
import textwrap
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

class EmulatedReplay:
    """The golden replay in a subprocess on the emulated platform, with a numba cache of its own, removed after."""

    def __init__(self):
        self.cache = tempfile.mkdtemp(prefix="aca-emulated-numba-")
        env = {**os.environ, **EMULATED, "NUMBA_CACHE_DIR": self.cache}
        self.proc = subprocess.Popen([sys.executable, "-m", "uav_aca.services.cli", "replay", str(GOLDEN),
                                      "--in-process", "--json"], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True)
        self.result = None

    def wait(self) -> tuple[int, str, str]:
        """Its exit code, stdout and stderr (killed after 600 s)."""
        if self.result is None:
            try:
                out, err = self.proc.communicate(timeout=600)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                out, err = self.proc.communicate()
            self.result = self.proc.returncode, out, err
            shutil.rmtree(self.cache, ignore_errors=True)
        return self.result

    def stop(self) -> None:
        if self.result is None:
            self.proc.kill()
            self.wait()


_emulated: EmulatedReplay | None = None


def pytest_sessionstart(session):
    """Start the emulated replay now if the session may run its test (the whole suite or its module)."""
    global _emulated
    config = session.config
    if config.option.collectonly:
        return
    paths = [Path(a.split("::")[0]).resolve() for a in config.args]
    wanted = ROOT / "tests" / "test_recording.py"
    if any(p == wanted or p in wanted.parents for p in paths):
        _emulated = EmulatedReplay()


def pytest_sessionfinish(session):
    if _emulated is not None:  # its test was deselected or failed early: nothing more to wait for
        _emulated.stop()


@pytest.fixture(scope="session")
def emulated_replay() -> tuple[int, str, str]:
    """The emulated platform's golden replay: its exit code, stdout and stderr."""
    return (_emulated or EmulatedReplay()).wait()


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
