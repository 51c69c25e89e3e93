"""`aca two-equipped`: the campaign class "two equipped", without coordination, with the implicit rule, and explicit.

Each encounter is two equipped UAVs with ADS-B In (each tracks the other by
its id, with the sensor's noise: its defaults, or the accuracy given), flown twice by the in-process services
(:func:`services.simulate.fly`; the compiled engine flies one equipped
vehicle): ``noncoop``, each treating the other as a non-cooperative
intruder (the paper's law), ``coop``, both ``cooperative`` (the
implicit rule of :mod:`services.kernels.cooperative`), and ``explicit``,
both cooperative and ``coordinates`` (:mod:`services.avoidance.coordination`:
``b`` flies the complement of ``a``'s announced side, heard one tick
late over the in-process bus, else the implicit rule; ``announced`` counts
``b``'s ticks that heeded it). The unequipped pair
(both straight) is the closed-form reference of induced losses.

The geometry of encounter ``i`` is a function of ``(seed, i)`` only:

============  ===========================================================
class         UAV ``b``'s course relative to ``a``'s (``a`` flies east)
============  ===========================================================
head-on       180° ± 15°, uniform
crossing      ±(45°..135°), uniform, side uniform
overtaking    0° ± 10°, ``b`` 10..20 m/s faster, from behind
============  ===========================================================

Speeds uniform in 30..50 m/s (``a``), the same range for ``b`` except when
overtaking; closest approach of the straight lines at ``T_CPA_S`` (70 s,
beyond the 60 s look-ahead), at a horizontal miss uniform in
``[0, MISS_H_M)`` across the relative velocity, side uniform, and a
vertical miss uniform in ``[-MISS_V_M, MISS_V_M]``: near collision courses,
where the two UAVs' noisy views of the side of passage may differ.

With ``third`` (``aca two-equipped --third-aircraft``) the same pair
meets a third aircraft ``c``: unequipped, non-cooperative (it has no
cooperative id, so both UAVs give it the paper's law) and straight, on a
course ±(45°..180°) from ``a``'s, uniform (from a side or ahead, never
along ``a``), at 30..50 m/s, with its own closest approach to ``a`` at
``T_CPA_S`` ± ``THIRD_SPREAD_S`` (15 s), uniform, and its own misses drawn
as the pair's. ``c`` is drawn after the pair from the same generator, so
encounter ``i`` is the same pair with and without it. This is where the
implicit rule alone may fail (the union of ``a``'s two cones may fly
another side than the rule gives ``a``) and the explicit announcement is
meant to help.

NMAC is the ACAS one (within 500 ft horizontally and 100 ft vertically);
LoS the scenario's separation sphere (150 m); both are judged over every
pair of aircraft (``a``–``b``, and with ``c`` also ``a``–``c`` and
``b``–``c``). An induced LoS is a LoS equipped where the unequipped
aircraft (all straight) had none. Deviation: each UAV's
``|v_cmd - v_desired|`` integrated over the run (m), the mean over UAVs.
"""

from __future__ import annotations

import math
from collections import Counter
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from uav_aca.schemas import Scenario
from uav_aca.schemas.scenario import Adsb, Separation, VehicleSpec
from uav_aca.services.montecarlo.stats import wilson

CLASSES = ("head-on", "crossing", "overtaking")
MODES = ("noncoop", "coop", "explicit")
T_CPA_S = 70.0
AFTER_CPA_S = 30.0
DT_S = 0.1
SEPARATION_M = 150.0
LOOKAHEAD_S = 60.0
MISS_H_M = 120.0
MISS_V_M = 20.0
THIRD_SPREAD_S = 15.0
ALTITUDE_M = 1000.0
NMAC_HORIZONTAL_M = 152.4
NMAC_VERTICAL_M = 30.48


def _velocity(speed: float, course_rad: float) -> np.ndarray:
    """ENU velocity of a course clockwise from north."""
    return np.array([speed * math.sin(course_rad), speed * math.cos(course_rad), 0.0])


def _miss(rng: np.random.Generator, u: np.ndarray) -> np.ndarray:
    """A miss vector at closest approach: horizontal across the relative velocity ``u``, side uniform, and vertical."""
    across = np.array([-u[1], u[0], 0.0]) / math.hypot(u[0], u[1])
    return rng.choice((-1.0, 1.0)) * rng.uniform(0.0, MISS_H_M) * across + [0.0, 0.0, rng.uniform(-MISS_V_M, MISS_V_M)]


def encounter(seed: int, i: int, mode: str, sensors: Adsb = Adsb(), third: bool = False) -> tuple[str, Scenario]:
    """Encounter ``i`` of the campaign ``seed``: its class and scenario, both UAVs flown as ``mode`` says."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    rng = np.random.default_rng((seed, i))
    kind = CLASSES[int(rng.integers(len(CLASSES)))]
    speed_a = rng.uniform(30.0, 50.0)
    if kind == "head-on":
        relative, speed_b = math.pi + math.radians(rng.uniform(-15.0, 15.0)), rng.uniform(30.0, 50.0)
    elif kind == "crossing":
        relative, speed_b = rng.choice((-1.0, 1.0)) * math.radians(rng.uniform(45.0, 135.0)), rng.uniform(30.0, 50.0)
    else:
        relative, speed_b = math.radians(rng.uniform(-10.0, 10.0)), speed_a + rng.uniform(10.0, 20.0)
    v_a, v_b = _velocity(speed_a, math.pi / 2), _velocity(speed_b, math.pi / 2 + relative)
    p_a = np.array([0.0, 0.0, ALTITUDE_M])
    p_b = p_a + T_CPA_S * v_a + _miss(rng, v_b - v_a) - T_CPA_S * v_b
    vehicles = [VehicleSpec(id=name, equipped=True, cooperative=mode != "noncoop", coordinates=mode == "explicit",
                            position=p.tolist(), velocity=v.tolist())
                for name, p, v in (("a", p_a, v_a), ("b", p_b, v_b))]
    if third:
        course_c = math.pi / 2 + rng.choice((-1.0, 1.0)) * math.radians(rng.uniform(45.0, 180.0))
        v_c, t_c = _velocity(rng.uniform(30.0, 50.0), course_c), T_CPA_S + rng.uniform(-THIRD_SPREAD_S, THIRD_SPREAD_S)
        p_c = p_a + t_c * v_a + _miss(rng, v_c - v_a) - t_c * v_c
        vehicles.append(VehicleSpec(id="c", equipped=False, position=p_c.tolist(), velocity=v_c.tolist()))
    return kind, Scenario(name=f"two-equipped-{seed}-{i}", duration_s=T_CPA_S + AFTER_CPA_S, dt_s=DT_S,
                          seed=(seed * 1_000_003 + i) % 2**63, separation=Separation(minimum_m=SEPARATION_M,
                                                                                     lookahead_s=LOOKAHEAD_S),
                          vehicles=vehicles, sensors=sensors)


def _unequipped_min_m(scenario: Scenario) -> tuple[float, bool, dict]:
    """The straight-line aircraft's minimum distance over the run's ticks, whether any pair is an NMAC, and the
    minimum distance of each pair."""
    t = np.arange(round(scenario.duration_s / scenario.dt_s) + 1)[:, None] * scenario.dt_s
    return _closest({v.id: np.asarray(v.position) + t * np.asarray(v.velocity) for v in scenario.vehicles})


def _closest(paths: dict[str, np.ndarray]) -> tuple[float, bool, dict]:
    """Over every pair of the aircraft's positions (ticks × 3 each, by id): the minimum distance, whether any is
    an NMAC, and each pair's minimum distance (``"a-b"``: m)."""
    ids = list(paths)
    rels = {f"{j}-{k}": paths[k] - paths[j] for n, j in enumerate(ids) for k in ids[n + 1:]}
    pairs = {name: float(np.linalg.norm(rel, axis=1).min()) for name, rel in rels.items()}
    return min(pairs.values()), any(_nmac(rel) for rel in rels.values()), pairs


def _nmac(rel: np.ndarray) -> bool:
    return bool(np.any((np.hypot(rel[:, 0], rel[:, 1]) < NMAC_HORIZONTAL_M) & (np.abs(rel[:, 2]) < NMAC_VERTICAL_M)))


def _first_side(truths: list[dict], commands: list, own: int) -> int:
    """The side UAV ``own`` first turns to: +1 right of its line of sight to the other, -1 left, 0 never."""
    first = next((c for c in commands if c.mode == "avoid"), None)
    if first is None:
        return 0
    mine, theirs = truths[own][first.header.stamp_ns], truths[1 - own][first.header.stamp_ns]
    rx, ry = theirs.position[0] - mine.position[0], theirs.position[1] - mine.position[1]
    turn = np.subtract(first.velocity, mine.velocity)
    return int(np.sign(turn[0] * ry - turn[1] * rx))


def fly_one(scenario: Scenario) -> dict:
    """Minimum separation, NMAC, the pair's integrated deviations and first sides (in vehicle order; 0 for one
    unequipped) of the encounter.

    The two first sides are equal (both right or both left of their lines of sight) when the strategies are
    mutually exclusive; different, both turned to the same side of the sky. With a third aircraft a first turn
    may be against it, so the sides are not kept.
    """
    from uav_aca.services.simulate import fly

    told = []
    flight = fly(scenario, on_coordination=told.append)
    ids = [v.id for v in scenario.vehicles]
    truths = [{t.header.stamp_ns: t for t in flight.truths if t.vehicle == v} for v in ids]
    commands = [[c for c in flight.commands if c.vehicle == v] for v in ids[:2]]  # the pair's (a third has none)
    min_m, nmac, pairs = _closest({v: np.array([t.position for t in mine.values()]) for v, mine in zip(ids, truths)})
    return {"min_m": min_m, "nmac": nmac, "pair_min_m": pairs,
            "deviation_m": [sum(c.deviation_mps for c in mine) * scenario.dt_s for mine in commands],
            "first_side": [_first_side(truths, commands[k], k) for k in range(2)] if len(ids) == 2 else None,
            "bases": dict(Counter(c.basis for c in told if c.vehicle == ids[1]))}


def fly_encounter(seed: int, i: int, sensors: Adsb = Adsb(), third: bool = False) -> dict:
    """Encounter ``i`` flown unequipped (closed form), non-cooperative, cooperative and explicit."""
    kind, scenario = encounter(seed, i, "noncoop", sensors, third)
    min_m, nmac, pairs = _unequipped_min_m(scenario)
    row = {"id": i, "class": kind, "third": third, "unequipped": {"min_m": min_m, "nmac": nmac, "pair_min_m": pairs}}
    for mode in MODES:
        row[mode] = fly_one(encounter(seed, i, mode, sensors, third)[1])
    return row


def run(n: int, seed: int, workers: int = 1, sensors: Adsb = Adsb(), third: bool = False):
    """Every encounter's row, in id order as each is flown (the same rows for any number of workers)."""
    if workers <= 1:
        yield from (fly_encounter(seed, i, sensors, third) for i in range(n))
        return
    with ProcessPoolExecutor(workers) as pool:
        yield from pool.map(fly_encounter, [seed] * n, range(n), [sensors] * n, [third] * n)


def _rate(count: int, n: int) -> dict:
    lo, hi = wilson(count, n)
    return {"count": count, "rate": count / n if n else 0.0, "wilson95": [lo, hi]}


def summary(rows: list[dict]) -> dict:
    """Per mode: NMAC, LoS and induced LoS counts with rates and Wilson intervals, and the mean deviation."""
    n = len(rows)
    out = {"n": n, "classes": {k: sum(r["class"] == k for r in rows) for k in CLASSES},
           "third_aircraft": sum(r.get("third", False) for r in rows),
           "unequipped": {"nmac": _rate(sum(r["unequipped"]["nmac"] for r in rows), n),
                          "los": _rate(sum(r["unequipped"]["min_m"] < SEPARATION_M for r in rows), n)}}
    for mode in _modes(rows):
        los = [r[mode]["min_m"] < SEPARATION_M for r in rows]
        out[mode] = {
            "nmac": _rate(sum(r[mode]["nmac"] for r in rows), n),
            "los": _rate(sum(los), n),
            "induced_los": _rate(sum(lo and r["unequipped"]["min_m"] >= SEPARATION_M for lo, r in zip(los, rows)), n),
            "min_separation_m": min(r[mode]["min_m"] for r in rows) if rows else None,
            "mean_deviation_m": float(np.mean([r[mode]["deviation_m"] for r in rows])) if rows else None,
        }
        sides = [r[mode].get("first_side") for r in rows]
        both = [sd for sd in sides if sd and 0 not in sd]
        if both:  # rows of campaigns run before the side was kept have none
            out[mode]["both_turned"] = len(both)
            out[mode]["mutually_exclusive"] = _rate(sum(sd[0] == sd[1] for sd in both), len(both))
        bases = Counter()
        for r in rows:
            bases.update(r[mode].get("bases", {}))
        if mode == "explicit" and bases:
            out[mode]["follower_ticks"] = dict(sorted(bases.items()))
    return out


def _modes(rows: list[dict]) -> list[str]:
    """The modes every row has (rows of campaigns run before ``explicit`` have two)."""
    return [m for m in MODES if all(m in r for r in rows)]


def format_report(s: dict) -> str:
    """The summary as text: counts, rates and their 95 % Wilson intervals (%)."""
    def rate(r):
        return f"{r['count']:>4} ({100 * r['rate']:.1f} % [{100 * r['wilson95'][0]:.1f}, {100 * r['wilson95'][1]:.1f}])"

    third = f", {s['third_aircraft']} with a third aircraft" if s.get("third_aircraft") else ""
    lines = [f"two equipped: {s['n']} encounters ({', '.join(f'{k} {v}' for k, v in s['classes'].items())}{third}), "
             f"unequipped: NMAC {rate(s['unequipped']['nmac'])}, LoS {rate(s['unequipped']['los'])}"]
    for mode in (m for m in MODES if m in s):
        m = s[mode]
        lines.append(f"  {mode:>8}: NMAC {rate(m['nmac'])}, LoS {rate(m['los'])}, "
                     f"induced LoS {rate(m['induced_los'])}, min separation {m['min_separation_m']:.1f} m, "
                     f"mean deviation {m['mean_deviation_m']:.1f} m")
        if "both_turned" in m:
            lines.append(f"           both turned in {m['both_turned']}: opposite sides (mutually exclusive) "
                         f"{rate(m['mutually_exclusive'])}")
        if "follower_ticks" in m:
            ticks = ", ".join(f"{k} {v}" for k, v in m["follower_ticks"].items())
            lines.append(f"           b's ticks against a: {ticks}")
    return "\n".join(lines)

