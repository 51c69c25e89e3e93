"""Compile (or load from numba's cache) every kernel a scenario's services use, once, in the launcher.

On a cold cache each service process compiles the kernels it uses on its
first step: started together, four or more processes compile the same
kernels at once on however many cores there are, and the first tick takes
minutes. The launchers (`aca up`, `aca demo`, `aca replay`, the pipeline
bench) therefore fly the scenario's first second in this process before
they start anything: every kernel entry point is called from the first
ticks (a scan at t = 0, an assessment and a decision every tick), with
argument types set by the scenario's services and sensors, not by where the
flight goes, so the services then only load what this compiled. A test
checks that flying each shipped scenario whole after the warm-up compiles
nothing more.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass

import msgspec

from uav_aca.schemas import Scenario
from uav_aca.services.kernels import CACHE_LOCATION
from uav_aca.services.runtime.compiled import CompileMeter

WARMUP_S = 1.0
"""Scenario time flown to reach every kernel the services call."""


@dataclass(frozen=True)
class Warmup:
    compiled: int
    """Functions numba compiled (0: every kernel came from the cache)."""
    seconds: float


def warm(scenario: Scenario, log=sys.stderr, prefix: str = "aca") -> Warmup:
    """Fly the first :data:`WARMUP_S` of ``scenario`` in-process; one line on ``log`` if anything compiles."""
    from uav_aca.services.simulate import fly

    short = msgspec.structs.replace(scenario, duration_s=min(scenario.duration_s, max(WARMUP_S, scenario.dt_s)))

    def first():
        print(f"{prefix}: compiling kernels, first run only (cache: {CACHE_LOCATION})...",
              end="", file=log, flush=True)

    t0 = time.perf_counter()
    with CompileMeter(on_first=first) as meter:
        fly(short)
    took = time.perf_counter() - t0
    if meter.compiled:
        print(f" {meter.compiled} functions in {took:.0f} s", file=log, flush=True)
    return Warmup(meter.compiled, took)
