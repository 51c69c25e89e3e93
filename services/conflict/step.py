"""Conflict detection service core: the kernels' prediction on every track.

Pure: ``step(state, own, tracks, config) -> (state, ConflictAssessment)``.
The reserve radius of each track is the reserve design inflated by the
track's own position uncertainty, so a poorly known intruder is given a
wider berth (MATH.md 4.1: ``S' = S + a t_r^2 / 2 + k sigma``).
"""

from __future__ import annotations

import math

import msgspec
import numpy as np
from msgspec import UNSET

from schemas import (
    THREAT_CLEAR, THREAT_CONFLICT, THREAT_EMERGENCY, THREAT_PROXIMATE,
    Assessment, ConflictAssessment, Cylinder, Header, Scenario, Tracks, VehicleState,
)
from services.kernels.geometry import detect_row
from services.kernels.resolution import reserve_radius


class ConflictConfig(msgspec.Struct, frozen=True, kw_only=True):
    """Separation standard and reserve design, in SI units."""

    separation_m: float
    lookahead_s: float
    half_height_m: float = math.inf
    intruder_accel_mps2: float = 2.0
    response_s: float = 5.0
    k_sigma: float = 3.0
    extra_m: float = 0.0

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> "ConflictConfig":
        sep, res = scenario.separation, scenario.reserve
        volume = sep.volume
        return cls(
            separation_m=sep.minimum_m,
            lookahead_s=sep.lookahead_s,
            half_height_m=volume.half_height_m if isinstance(volume, Cylinder) else math.inf,
            intruder_accel_mps2=res.intruder_accel_mps2,
            response_s=res.response_s,
            k_sigma=res.k_sigma,
            extra_m=res.extra_m,
        )


class ConflictState(msgspec.Struct, frozen=True):
    """Only the output sequence number: the prediction itself is memoryless."""

    seq: int = 0


def position_sigma_m(covariance: list[float]) -> float:
    """sqrt(trace) of the 3x3 position block: a bound on the largest position sigma."""
    return math.sqrt(max(covariance[0] + covariance[7] + covariance[14], 0.0))


def _threat_level(inside: bool, conflict: bool, proximate: bool) -> int:
    if inside:
        return THREAT_EMERGENCY
    if conflict:
        return THREAT_CONFLICT
    if proximate:
        return THREAT_PROXIMATE
    return THREAT_CLEAR


def step(state: ConflictState, own: VehicleState, tracks: Tracks, config: ConflictConfig):
    """Assess every track against the own state at the tracks' stamp.

    One call of the row kernel per track and volume: a vehicle sees a
    handful of tracks, and the batch wrappers' array handling would cost
    more than the prediction itself.
    """
    assessments: list[Assessment] = []
    if tracks.tracks:
        (pox, poy, poz), (vox, voy, voz) = own.position, own.velocity
        sigma = np.array([position_sigma_m(t.covariance) for t in tracks.tracks])
        reserves = reserve_radius(config.separation_m, config.intruder_accel_mps2, config.response_s,
                                  sigma, config.k_sigma, config.extra_m).tolist()
        for track, reserve in zip(tracks.tracks, reserves):
            (pix, piy, piz), (vix, viy, viz) = track.position, track.velocity
            r = (pix - pox, piy - poy, piz - poz)
            u = (vox - vix, voy - viy, voz - viz)
            conflict, t_cpa, d_cpa, t_in, t_out = detect_row(
                *r, *u, config.separation_m, config.lookahead_s, config.half_height_m)
            proximate = detect_row(*r, *u, reserve, config.lookahead_s, math.inf)[0]
            distance = math.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2])
            inside = distance < reserve
            assessments.append(Assessment(
                track_id=track.track_id, conflict=conflict, t_cpa_s=t_cpa, d_cpa_m=d_cpa,
                threat_level=_threat_level(inside, conflict, proximate), reserve_m=reserve,
                t_in_s=t_in if conflict else UNSET, t_out_s=t_out if conflict else UNSET, range_m=distance,
            ))
    out = ConflictAssessment(
        header=Header(stamp_ns=tracks.header.stamp_ns, seq=state.seq, source="conflict"),
        vehicle=own.vehicle, assessments=assessments,
    )
    return ConflictState(seq=state.seq + 1), out
