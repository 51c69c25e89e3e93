"""Physical plausibility of a decoded message: finite numbers within the bounds of flight.

msgspec checks types and shapes; this checks values, by what the field is:
vectors named ``position``/``waypoint``/``observer_position`` and fields in
``_m`` are distances, ``velocity``/``observer_velocity`` and ``_mps`` are
speeds, ``_rad``/``_radps`` angles and rates, ``_s`` durations. A value
that no aircraft could have (a 10⁹ m/s speed, a position beyond the Moon)
is as wrong as a NaN, and both would poison a filter or a command.
"""

import math
import sys

from msgspec import Struct

__all__ = ["BOUNDS", "first_invalid"]

BOUNDS = {
    "m": 1.0e8,       # 100,000 km
    "mps": 1.0e4,     # 10 km/s
    "rad": 1.0e3,     # angles are wrapped; a sane kernel never gets near this
    "radps": 1.0e2,
    "s": 1.0e7,       # ~4 months of look-ahead or age
}
"""Largest magnitude accepted per unit."""

_VECTOR_UNITS = {"position": "m", "waypoint": "m", "observer_position": "m", "velocity": "mps",
                 "observer_velocity": "mps"}


def _unit(name: str) -> str | None:
    if name in _VECTOR_UNITS:
        return _VECTOR_UNITS[name]
    for suffix in ("radps", "mps", "rad", "m", "s"):
        if name.endswith("_" + suffix):
            return suffix
    return None


_FINITE = sys.float_info.max
_LIMITS: dict[type, tuple[tuple[str, float], ...]] = {}


def _limits(cls: type) -> tuple[tuple[str, float], ...]:
    """Each field of ``cls`` with the largest magnitude it may hold (the largest float when unbounded)."""
    limits = _LIMITS.get(cls)
    if limits is None:
        limits = _LIMITS[cls] = tuple((name, BOUNDS.get(_unit(name), _FINITE)) for name in cls.__struct_fields__)
    return limits


def _plausible(msg: Struct) -> bool:
    """Whether every number in ``msg`` is finite and within its bound: the check alone, no message built.

    ``-limit <= v <= limit`` is False for NaN and for ±inf, so one comparison
    is the whole test; every message on every hop goes through here.
    """
    for name, limit in _limits(type(msg)):
        value = getattr(msg, name)
        if isinstance(value, float):
            if not -limit <= value <= limit:
                return False
        elif isinstance(value, list):
            for item in value:
                if isinstance(item, float):
                    if not -limit <= item <= limit:
                        return False
                elif isinstance(item, Struct) and not _plausible(item):
                    return False
        elif isinstance(value, Struct) and not _plausible(value):
            return False
    return True


def first_invalid(msg: Struct) -> str | None:
    """The first field with a non-finite or implausible number, as ``"`$.field` = value: why"``; None if fine."""
    return None if _plausible(msg) else _first_invalid(msg, "$")


def _first_invalid(msg: Struct, path: str) -> str | None:
    for name in msg.__struct_fields__:
        value = getattr(msg, name)
        where = f"{path}.{name}"
        if isinstance(value, Struct):
            bad = _first_invalid(value, where)
        elif isinstance(value, list):
            bad = _check_list(value, where, _unit(name))
        elif isinstance(value, float):
            bad = _check_number(value, where, _unit(name))
        else:
            bad = None
        if bad:
            return bad
    return None


def _check_list(values: list, path: str, unit: str | None) -> str | None:
    for i, item in enumerate(values):
        if isinstance(item, Struct):
            bad = _first_invalid(item, f"{path}[{i}]")
        elif isinstance(item, float):
            bad = _check_number(item, f"{path}[{i}]", unit)
        else:
            bad = None
        if bad:
            return bad
    return None


def _check_number(value: float, path: str, unit: str | None) -> str | None:
    if not math.isfinite(value):
        return f"`{path}` = {value!r}: not finite"
    limit = BOUNDS.get(unit) if unit else None
    if limit is not None and abs(value) > limit:
        return f"`{path}` = {value!r}: beyond ±{limit:g} {unit}"
    return None
