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

from schemas import (
    THREAT_CLEAR, THREAT_CONFLICT, THREAT_EMERGENCY, THREAT_PROXIMATE,
    Assessment, ConflictAssessment, Cylinder, Header, Scenario, Tracks, VehicleState,
)
from services.kernels.geometry import detect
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


def step(state: ConflictState, own: VehicleState, tracks: Tracks, config: ConflictConfig):
    """Assess every track against the own state at the tracks' stamp."""
    n = len(tracks.tracks)
    assessments: list[Assessment] = []
    if n:
        p_i = np.array([t.position for t in tracks.tracks])
        v_i = np.array([t.velocity for t in tracks.tracks])
        p_o = np.broadcast_to(np.asarray(own.position, dtype=np.float64), (n, 3))
        v_o = np.broadcast_to(np.asarray(own.velocity, dtype=np.float64), (n, 3))
        sigma = np.array([position_sigma_m(t.covariance) for t in tracks.tracks])
        reserve = reserve_radius(config.separation_m, config.intruder_accel_mps2, config.response_s,
                                 sigma, config.k_sigma, config.extra_m)
        det = detect(p_o, v_o, p_i, v_i, config.separation_m, config.lookahead_s, config.half_height_m)
        near = detect(p_o, v_o, p_i, v_i, reserve, config.lookahead_s)
        conflict, inside = det.conflict, np.linalg.norm(p_i - p_o, axis=1) < reserve
        for k, track in enumerate(tracks.tracks):
            if inside[k]:
                level = THREAT_EMERGENCY
            elif conflict[k]:
                level = THREAT_CONFLICT
            elif near.conflict[k]:
                level = THREAT_PROXIMATE
            else:
                level = THREAT_CLEAR
            interval = {}
            if conflict[k]:
                interval = {"t_in_s": float(det.t_in_s[k]), "t_out_s": float(det.t_out_s[k])}
            assessments.append(Assessment(
                track_id=track.track_id, conflict=bool(conflict[k]), t_cpa_s=float(det.t_cpa_s[k]),
                d_cpa_m=float(det.d_cpa_m[k]), threat_level=level, reserve_m=float(reserve[k]),
                **interval,
            ))
    out = ConflictAssessment(
        header=Header(stamp_ns=tracks.header.stamp_ns, seq=state.seq, source="conflict"),
        vehicle=own.vehicle, assessments=assessments,
    )
    return ConflictState(seq=state.seq + 1), out
