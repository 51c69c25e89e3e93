"""How much of a process's time went into compiling kernels (numba's compile events).

A cold numba cache makes a service's first step take seconds to minutes;
the shells say so in their logs and the launcher's watchdog leaves that
time out, so a slow first run is told apart from a stalled one.
"""

from __future__ import annotations

import time
from typing import Callable

from numba.core import event


class CompileMeter(event.Listener):
    """Counts the functions numba compiles (cache misses only: a cache load fires no compile event)
    and the wall time of the outermost compilations. ``on_first()`` runs once, when the first starts."""

    def __init__(self, on_first: Callable[[], None] = lambda: None):
        self.compiled = 0
        self.seconds = 0.0
        self._depth = 0
        self._t0 = 0.0
        self._on_first = on_first

    def on_start(self, ev) -> None:
        if self._depth == 0:
            if not self.compiled:
                self._on_first()
            self._t0 = time.perf_counter()
        self._depth += 1

    def on_end(self, ev) -> None:
        self._depth -= 1
        self.compiled += 1
        if self._depth == 0:
            self.seconds += time.perf_counter() - self._t0

    def start(self) -> None:
        event.register("numba:compile", self)

    def stop(self) -> None:
        event.unregister("numba:compile", self)

    def __enter__(self) -> "CompileMeter":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
