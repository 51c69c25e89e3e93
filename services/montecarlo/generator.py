"""Encounter generator: random encounter scenarios, each a pure function of (seed, index).

Two models (``GeneratorConfig.model``): ``uncorrelated``, the default, is
:mod:`uncorrelated` (MIT LL-style, importance-weighted, with the hard
classes; its docstring lists its distributions and their sources); this
docstring is the ``classes`` model, the generator before issue 14, kept for
comparison. Steps 1-2 are both models'.

Encounter ``index`` of campaign ``seed`` draws every number, in the order
below, from ``numpy.random.default_rng([seed, index])``: it does not depend
on which batch or worker generates it, and ``encounter(seed, index, config)``
always returns the same :class:`~schemas.Scenario`. ``U[a, b]`` is uniform,
``±`` a fair sign (``random() < 0.5`` is minus), angles in degrees are
config values, ranges are ``[low, high]`` fields of :class:`GeneratorConfig`.

1. Scenario seed (all sensor noise): an integer uniform in [0, 2^63).
2. Own UAV (``own``, equipped): speed ``U[own_speed_mps]``, heading
   ``U[-180°, 180°)``, level at ``altitude_m`` from the origin; its route is
   one waypoint straight ahead along its initial velocity, where it would be
   at ``duration_s`` (the last leg goes on).
3. Number of intruders: an integer uniform in ``1..max_intruders``.
4. For each intruder in turn (``intruder1``, ``intruder2``, ...), with Vo and
   ψo the own speed and heading:

   a. Geometry class, with probabilities proportional to ``class_weights``.
   b. Its velocity, by class (ψ is the intruder's heading; level unless said):

      * ``head_on``: speed ``U[intruder_speed_mps]``, then
        ψ = ψo + 180° + ``U[-head_on_spread_deg, +head_on_spread_deg]``.
      * ``crossing``: speed ``U[intruder_speed_mps]``, angle
        ``U[crossing_angle_deg]``, then ψ = ψo ± angle.
      * ``overtaking`` (the own UAV overtakes a slower intruder ahead, so a
        forward radar sees it): closure ``U[overtaking_closure_mps]``, speed
        Vo − closure, then ψ = ψo + ``U[-overtaking_spread_deg, +overtaking_spread_deg]``.
      * ``climbing`` (climbing or descending through the own altitude): speed
        ``U[intruder_speed_mps]``, angle ``U[climbing_track_angle_deg]``,
        ψ = ψo ± angle, then vertical speed ± ``U[climbing_rate_mps]``.
      * ``vertical`` (vertical convergence at a slow horizontal closure): the
        own horizontal velocity plus a horizontal closure of magnitude
        ``U[vertical_closure_mps]`` toward ψo + 180° +
        ``U[-vertical_spread_deg, +vertical_spread_deg]`` (the intruder comes
        from ahead), then vertical speed ± ``U[vertical_rate_mps]``.

   c. Miss distance d ``U[miss_distance_m]``, time to closest approach t
      ``U[time_to_cpa_s]``, and the miss direction: angle φ ``U[0°, 360°)``
      about the relative velocity Vr = V_intruder − V_own, from e1 (the
      horizontal unit vector perpendicular to Vr, Vr × up; east if Vr is
      vertical) toward e2 = e1 × Vr/|Vr|. The intruder starts at
      own position + m − Vr·t with m = d (cos φ e1 + sin φ e2), so, both
      flying straight, their closest approach is exactly d at exactly t.
      (The initial range is therefore at least |Vr|·t.)
   d. Manoeuvring with probability ``manoeuvring_fraction`` (one uniform draw).
      A manoeuvring intruder gets ``1..manoeuvres.max_count`` manoeuvres
      (integer uniform), with start times the sorted draws of that many
      ``U[0, t]`` (before the unmanoeuvred closest approach), flown one
      after the other: each stops at the next one's start at the latest.
      Each has a kind, uniform among turn, climb and speed change:

      * turn: heading change ``U[manoeuvres.turn_angle_deg]``, at rate
        ``U[manoeuvres.turn_rate_dps]``, then its direction ±;
      * climb: new vertical speed ``U[-vertical_speed_max_mps, +vertical_speed_max_mps]``
        reached at ``U[manoeuvres.vertical_accel_mps2]``;
      * speed change: new ground speed ``U[intruder_speed_mps]`` reached at
        ``U[manoeuvres.along_track_accel_mps2]``.

      A manoeuvre cut to nothing by the next start (equal draws) is dropped.

The encounter's class is its first intruder's. Intruders that do not
manoeuvre fly straight; all of them are non-cooperative (unequipped). A
``climbing`` intruder crosses the own altitude at t − m_z/v_z, which the
miss direction may put before the start. The miss distance is the 3D
distance at closest approach, not a separate horizontal and vertical miss.

Defaults (:class:`GeneratorConfig`, the default campaign): radar with its
defaults and a pulse-Doppler range rate of σ :data:`CAMPAIGN_RANGE_RATE_STD_MPS`
(a DAA radar measures the radial velocity; ``Radar()`` alone does not), 1–3 intruders, 30 % of them manoeuvring (1–2 manoeuvres each),
120 s at 0.1 s, S = 150 m, look-ahead 60 s, own UAV at 1000 m and
30–50 m/s, intruders 20–60 m/s, miss distance 0–300 m, closest approach at
40–80 s, the five classes equally likely; head-on within ±15° of
reciprocal; crossing 15–165°; overtaking closure 8–20 m/s within ±5°;
climbing track angle 30–180° at 2–8 m/s vertical; vertical convergence at
8–15 m/s with a 30–45 m/s horizontal closure from within ±60° of ahead
(so the vertical closure over the 40 s to CPA, at least 320 m, exceeds any
miss distance: the intruder starts above and descends, or below and
climbs; and it is at most 27° from the horizontal: a steeper descent onto the UAV is outside
what the forward radar's ±30° elevation field of view can see, a limit of
the sensor, not of the logic); turns of 15–90° at
1.5–3 °/s, new vertical speeds within ±8 m/s at 0.3–1 m/s², new ground
speeds 20–60 m/s at 0.3–1.5 m/s².
:func:`scenario_toml` writes a scenario in the TOML that
:func:`~schemas.load_scenario` reads, every float exactly.
"""

from __future__ import annotations

import json
import math
from typing import Annotated, Literal, NamedTuple

import msgspec
import numpy as np
from msgspec import Meta, Struct

from uav_aca.schemas import (
    GuidanceConfig, Radar, ReserveDesign, Scenario, SensorModel, Separation, VehicleLimits,
    VehicleSpec, check_finite,
)
from uav_aca.services.montecarlo import uncorrelated
from uav_aca.services.montecarlo.draws import (
    IntruderDraw, ManoeuvreModel, Mix, Range, Weight, check_range, horizontal, sign, uniform,
)
from uav_aca.services.montecarlo.draws import manoeuvres as draw_manoeuvres

__all__ = [
    "CLASSES",
    "ClassWeights",
    "GeneratedEncounter",
    "GeneratorConfig",
    "IntruderDraw",
    "ManoeuvreModel",
    "encounter",
    "generate",
    "scenario_toml",
]

CLASSES = ("head_on", "crossing", "overtaking", "climbing", "vertical")
"""The geometry classes, in the order of :class:`ClassWeights`."""

OWN_ID = "own"

class ClassWeights(Mix):
    """Relative probability of each geometry class (they need not sum to 1)."""

    names = CLASSES
    head_on: Weight = 1.0
    crossing: Weight = 1.0
    overtaking: Weight = 1.0
    climbing: Weight = 1.0
    vertical: Weight = 1.0


CAMPAIGN_RANGE_RATE_STD_MPS = 1.0
"""The campaign radar's Doppler range-rate sigma, m/s: an assumption, conservative for a pulse-Doppler radar
(a 10 Hz X-band radar resolves radial velocity to a fraction of a m/s), not a product's data sheet."""


class GeneratorConfig(Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """What the generated encounters are made of (SI units; angles in degrees). Defaults: the default campaign.

    ``model`` picks the encounter model: ``uncorrelated`` (the default,
    :mod:`uncorrelated`, its distributions in ``uncorrelated``) or
    ``classes`` (this module's docstring, the model before issue 14, for
    comparison). The fields from ``duration_s`` and ``time_to_cpa_s`` on to
    ``vertical_spread_deg`` (but ``dt_s``, ``separation_m``, ``lookahead_s``,
    ``altitude_m`` and ``own_speed_mps``) are the ``classes`` model's only:
    setting one with the other model is an error, not ignored.
    """

    model: Literal["uncorrelated", "classes"] = "uncorrelated"
    uncorrelated: uncorrelated.UncorrelatedModel = uncorrelated.UncorrelatedModel()
    sensors: SensorModel = Radar(range_rate_std_mps=CAMPAIGN_RANGE_RATE_STD_MPS)
    max_intruders: Annotated[int, Meta(ge=1, le=9, description="Intruders per encounter: 1..K.")] = 3
    manoeuvring_fraction: Annotated[
        float, Meta(ge=0, le=1, description="Probability that an intruder manoeuvres.")
    ] = 0.3
    duration_s: Annotated[float, Meta(gt=0, description="Flight duration, s.")] = 120.0
    dt_s: Annotated[float, Meta(gt=0, description="Simulation step, s.")] = 0.1
    separation_m: Annotated[float, Meta(gt=0, description="Separation minimum S, m.")] = 150.0
    lookahead_s: Annotated[float, Meta(gt=0, description="Conflict look-ahead, s.")] = 60.0
    altitude_m: Annotated[float, Meta(description="Own UAV altitude, m.")] = 1000.0
    own_speed_mps: Range = (30.0, 50.0)
    intruder_speed_mps: Range = (20.0, 60.0)
    miss_distance_m: Range = (0.0, 300.0)
    time_to_cpa_s: Range = (40.0, 80.0)
    class_weights: ClassWeights = ClassWeights()
    head_on_spread_deg: Annotated[float, Meta(ge=0, le=90)] = 15.0
    crossing_angle_deg: Range = (15.0, 165.0)
    overtaking_closure_mps: Range = (8.0, 20.0)
    overtaking_spread_deg: Annotated[float, Meta(ge=0, le=90)] = 5.0
    climbing_track_angle_deg: Range = (30.0, 180.0)
    climbing_rate_mps: Range = (2.0, 8.0)
    vertical_rate_mps: Range = (8.0, 15.0)
    vertical_closure_mps: Range = (30.0, 45.0)
    vertical_spread_deg: Annotated[float, Meta(ge=0, le=180)] = 60.0
    manoeuvres: ManoeuvreModel = ManoeuvreModel()
    limits: VehicleLimits = VehicleLimits()
    reserve: ReserveDesign = ReserveDesign()
    guidance: GuidanceConfig = GuidanceConfig()

    def __post_init__(self) -> None:
        check_finite(self)
        lim = self.limits
        check_range("own_speed_mps", self.own_speed_mps, lim.speed_min_mps, lim.speed_max_mps)
        check_range("intruder_speed_mps", self.intruder_speed_mps, positive=True)
        check_range("miss_distance_m", self.miss_distance_m, 0.0)
        check_range("time_to_cpa_s", self.time_to_cpa_s, high=self.duration_s, positive=True)
        check_range("crossing_angle_deg", self.crossing_angle_deg, 0.0, 180.0)
        check_range("overtaking_closure_mps", self.overtaking_closure_mps, 0.0)
        check_range("climbing_track_angle_deg", self.climbing_track_angle_deg, 0.0, 180.0)
        check_range("climbing_rate_mps", self.climbing_rate_mps, 0.0)
        check_range("vertical_rate_mps", self.vertical_rate_mps, 0.0)
        if not self.own_speed_mps[0] - self.overtaking_closure_mps[1] > 0.0:
            raise ValueError("`overtaking_closure_mps`: high must be below the lowest own speed "
                             f"({self.own_speed_mps[0]}) so that the overtaken intruder moves")
        if self.dt_s > self.duration_s:
            raise ValueError(f"`dt_s` ({self.dt_s}) must not exceed `duration_s` ({self.duration_s})")
        if self.model == "uncorrelated":
            self.uncorrelated.check_turn(self.manoeuvres.turn_rate_dps)
            for name in CLASSES_ONLY:
                if getattr(self, name) != getattr(_CLASSES_DEFAULTS, name):
                    raise ValueError(f"`{name}` is the `classes` model's; set `model = \"classes\"` to use it")

    def classes(self) -> tuple[str, ...]:
        """The class names of the encounter model, in their result ``class_index`` order."""
        return CLASSES if self.model == "classes" else uncorrelated.CLASSES


CLASSES_ONLY = ("duration_s", "intruder_speed_mps", "miss_distance_m", "time_to_cpa_s", "class_weights",
                "head_on_spread_deg", "crossing_angle_deg", "overtaking_closure_mps", "overtaking_spread_deg",
                "climbing_track_angle_deg", "climbing_rate_mps", "vertical_rate_mps", "vertical_closure_mps",
                "vertical_spread_deg")
"""The :class:`GeneratorConfig` fields only the ``classes`` model reads."""
_CLASSES_DEFAULTS = GeneratorConfig(model="classes")


class GeneratedEncounter(NamedTuple):
    """A generated scenario, its draws, its class (the first intruder's) and its importance weight
    (nominal / proposal density; 1 for the ``classes`` model, whose figures are unweighted counts)."""

    scenario: Scenario
    intruders: list[IntruderDraw]
    geometry: str
    weight: float = 1.0


def _intruder_velocity(rng: np.random.Generator, geometry: str, v_own: np.ndarray, speed_own: float,
                       heading_own: float, c: GeneratorConfig) -> np.ndarray:
    """Step 4b of the module docstring."""
    if geometry == "head_on":
        speed = uniform(rng, c.intruder_speed_mps)
        spread = math.radians(c.head_on_spread_deg)
        return horizontal(speed, heading_own + math.pi + float(rng.uniform(-spread, spread)))
    if geometry == "crossing":
        speed = uniform(rng, c.intruder_speed_mps)
        angle = math.radians(uniform(rng, c.crossing_angle_deg))
        return horizontal(speed, heading_own + sign(rng) * angle)
    if geometry == "overtaking":
        speed = speed_own - uniform(rng, c.overtaking_closure_mps)
        spread = math.radians(c.overtaking_spread_deg)
        return horizontal(speed, heading_own + float(rng.uniform(-spread, spread)))
    if geometry == "climbing":
        speed = uniform(rng, c.intruder_speed_mps)
        angle = math.radians(uniform(rng, c.climbing_track_angle_deg))
        v = horizontal(speed, heading_own + sign(rng) * angle)
        v[2] = sign(rng) * uniform(rng, c.climbing_rate_mps)
        return v
    closure = uniform(rng, c.vertical_closure_mps)
    spread = math.radians(c.vertical_spread_deg)
    v = v_own + horizontal(closure, heading_own + math.pi + float(rng.uniform(-spread, spread)))
    v[2] = sign(rng) * uniform(rng, c.vertical_rate_mps)
    return v


def _miss_vector(v_rel: np.ndarray, distance: float, angle: float) -> np.ndarray:
    """``distance`` perpendicular to ``v_rel``, at ``angle`` from its horizontal normal (step 4c)."""
    u = v_rel / np.linalg.norm(v_rel)
    e1 = np.array([u[1], -u[0], 0.0])
    norm = np.linalg.norm(e1)
    e1 = e1 / norm if norm > 1e-9 else np.array([1.0, 0.0, 0.0])
    e2 = np.array([e1[1] * u[2] - e1[2] * u[1], e1[2] * u[0] - e1[0] * u[2], e1[0] * u[1] - e1[1] * u[0]])
    return distance * (math.cos(angle) * e1 + math.sin(angle) * e2)


def generate(seed: int, index: int, config: GeneratorConfig) -> GeneratedEncounter:
    """Encounter ``index`` of campaign ``seed``, with what was drawn for it (the module docstring, in order)."""
    if seed < 0 or index < 0:
        raise ValueError(f"seed and index must be >= 0, got {seed}, {index}")
    c = config
    rng = np.random.default_rng([seed, index])
    scenario_seed = int(rng.integers(0, 2**63, dtype=np.uint64))
    speed_own = uniform(rng, c.own_speed_mps)
    heading_own = float(rng.uniform(-math.pi, math.pi))
    p_own = np.array([0.0, 0.0, c.altitude_m])
    v_own = horizontal(speed_own, heading_own)
    if c.model == "uncorrelated":
        geometry, vehicles, draws, weight = uncorrelated.intruders(
            rng, p_own, v_own, c.max_intruders, c.manoeuvring_fraction, c.manoeuvres, c.uncorrelated)
        duration = float(math.ceil(max(d.t_cpa_s for d in draws) + c.uncorrelated.after_cpa_s))
    else:
        vehicles, draws = _class_intruders(rng, p_own, v_own, speed_own, heading_own, c)
        geometry, duration, weight = draws[0].geometry, c.duration_s, 1.0
    own = VehicleSpec(id=OWN_ID, equipped=True, position=p_own.tolist(), velocity=v_own.tolist(),
                      route=[(p_own + v_own * duration).tolist()])
    scenario = Scenario(
        name=f"mc-{seed}-{index}", duration_s=duration, dt_s=c.dt_s, seed=scenario_seed,
        separation=Separation(minimum_m=c.separation_m, lookahead_s=c.lookahead_s), vehicles=[own, *vehicles],
        limits=c.limits, reserve=c.reserve, guidance=c.guidance, sensors=c.sensors,
    )
    return GeneratedEncounter(scenario, draws, geometry, weight)


def _class_intruders(rng: np.random.Generator, p_own: np.ndarray, v_own: np.ndarray, speed_own: float,
                     heading_own: float, c: GeneratorConfig) -> tuple[list[VehicleSpec], list[IntruderDraw]]:
    """Steps 3-4 of the module docstring (the ``classes`` model)."""
    probabilities = c.class_weights.probabilities()
    vehicles, draws = [], []
    for i in range(int(rng.integers(1, c.max_intruders + 1))):
        geometry = CLASSES[int(rng.choice(len(CLASSES), p=probabilities))]
        v = _intruder_velocity(rng, geometry, v_own, speed_own, heading_own, c)
        miss, t_cpa = uniform(rng, c.miss_distance_m), uniform(rng, c.time_to_cpa_s)
        v_rel = v - v_own
        p = p_own + _miss_vector(v_rel, miss, float(rng.uniform(0.0, 2.0 * math.pi))) - v_rel * t_cpa
        manoeuvres = draw_manoeuvres(rng, t_cpa, v, c.manoeuvres, c.intruder_speed_mps) \
            if rng.random() < c.manoeuvring_fraction else []
        vehicles.append(VehicleSpec(id=f"intruder{i + 1}", position=p.tolist(), velocity=v.tolist(),
                                    manoeuvres=manoeuvres))
        draws.append(IntruderDraw(geometry, miss, t_cpa, len(manoeuvres)))
    return vehicles, draws


def encounter(seed: int, index: int, config: GeneratorConfig) -> tuple[Scenario, str]:
    """Encounter ``index`` of campaign ``seed`` and its geometry class (its first intruder's)."""
    generated = generate(seed, index, config)
    return generated.scenario, generated.geometry


# --------------------------------------------------------------------------
# TOML
# --------------------------------------------------------------------------
def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"TOML scenarios hold finite floats only, got {value!r}")
        return repr(value)  # the shortest string that reads back as the same float
    if isinstance(value, str):
        return json.dumps(value).replace("\x7f", "\\u007f")  # JSON's escapes are TOML's; TOML also escapes DEL
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(v)}" for k, v in value.items() if v is not None) + " }"
    raise TypeError(f"cannot write {type(value).__name__} to TOML")


def scenario_toml(scenario: Scenario) -> str:
    """``scenario`` as TOML that :func:`~schemas.load_scenario` reads back equal, every field written out.

    Top-level values first, then one ``[section]`` per nested Struct and one
    ``[[vehicles]]`` per vehicle; deeper Structs (a volume, manoeuvres) are
    inline tables. Floats are written with ``repr``, so they read back exactly; an optional field that is None
    (TOML has no null) is left out, to be read back as its default, None.
    """
    data = msgspec.to_builtins(scenario)
    lines, blocks = [], []
    for key, value in data.items():
        if isinstance(value, dict):
            blocks.append([f"[{key}]"] + [f"{k} = {_toml_value(v)}" for k, v in value.items() if v is not None])
        elif isinstance(value, list) and value and all(isinstance(v, dict) for v in value):
            blocks += [[f"[[{key}]]"] + [f"{k} = {_toml_value(v)}" for k, v in item.items() if v is not None]
                       for item in value]
        else:
            lines.append(f"{key} = {_toml_value(value)}")
    for block in blocks:
        lines += ["", *block]
    return "\n".join(lines) + "\n"
