"""The explicit coordination of two cooperative UAVs (Definition 7 over Zenoh): who leads, what is heeded.

The implicit rule (:mod:`services.kernels.cooperative`) needs no message, but
it is right only while each UAV flies the side the rule gives it and their
views of the relative velocity differ by less than its margin (``(lean - 1)``
cone half-angles): a third aircraft only one of them sees (the union-of-cones
solve flies its own side), or views beyond the margin, can put both on the
same side of the sky. An announcement settles it. Per pair of cooperative
UAVs that both ``coordinate``:

- the lower id leads: it flies as without the message and, on every tick it
  flies a tangent against the other, announces the side it takes (:class:`Coordination`,
  basis ``"lead"``; ``"clear"`` on the others: the follower's tick waits
  for one message of every tick, :mod:`services.graph`);
- the other heeds the leader's announcement when it is for this pair,
  stamped before its own state by at most ``coordination_max_age_s``, and
  consistent with its own geometry (the side normal to its line of sight
  within :data:`MAX_ALONG_LINE_OF_SIGHT`): the leader's side negated is
  the side it must pass on. Where its own implicit side is within 45° of
  it (the views differ by noise: the two pass on opposite sides, each at
  its own minimum) it keeps it, bit for bit; where not (the leader flies
  another side than the implicit rule's, e.g. the union-of-cones solve
  against a third aircraft, or the views differ beyond the rule's margin)
  it flies the plane of the leader's side, on the other side
  (:func:`services.kernels.cooperative.heeded_side`). Otherwise it falls
  back on the implicit rule, and its own announcement's basis says why.

Against a forger: the node already refuses a message from another service
than ``avoidance``, about another vehicle than its key's, or stamped
implausibly (:mod:`services.runtime.node`); what passes only chooses the
plane of a tangent to the other's cone, and every such tangent keeps out of
its reserve over the look-ahead. A forged side can at worst make the
follower pass on another side, the longer way round; never into a conflict
(``tests/test_coordination.py``).
"""

from __future__ import annotations

import math
from typing import Mapping

import numpy as np

from uav_aca.schemas import Coordination, Header, Track, VehicleState

MAX_ALONG_LINE_OF_SIGHT = 0.5
"""Largest ``|side . e_r|`` a consistent announcement has: the leader's side is normal to its line of sight,
and the two lines of sight are opposite to within the tracks' noise (30 degrees allowed)."""


def leads(vehicle: str, other: str) -> bool:
    """Whether ``vehicle`` leads its pair with ``other``: the lower id, which both know without a message."""
    return vehicle < other


def _unit_normal(v: np.ndarray, e_r: np.ndarray) -> np.ndarray | None:
    n = v - (v @ e_r) * e_r
    norm = float(np.linalg.norm(n))
    return n / norm if norm > 0.0 else None


def _line_of_sight(own: VehicleState, track: Track) -> np.ndarray | None:
    r = np.subtract(track.position, own.position)
    dist = float(np.linalg.norm(r))
    return r / dist if dist > 0.0 else None


def heed(own: VehicleState, tracks: list[Track], announcements: Mapping[str, Coordination], max_age_s: float,
         cooperative_ids: list[str]) -> tuple[np.ndarray, list[str]]:
    """Each track's row of the kernel's ``sense`` (zeros: the implicit rule) and its basis, for the follower.

    ``announcements``: the coordination messages heard, by announcing vehicle.
    """
    sense = np.zeros((len(tracks), 3))
    basis = [""] * len(tracks)
    for row, track in enumerate(tracks):
        other = track.track_id
        if other not in cooperative_ids:
            continue
        if leads(own.vehicle, other):
            basis[row] = "lead"
            continue
        msg = announcements.get(other)
        e_r = _line_of_sight(own, track)
        if msg is None or msg.basis == "clear":
            basis[row] = "no announcement"
        elif msg.vehicle != other or msg.with_vehicle != own.vehicle:
            basis[row] = "another pair"
        elif msg.header.stamp_ns >= own.header.stamp_ns:
            basis[row] = "ahead"
        elif (own.header.stamp_ns - msg.header.stamp_ns) * 1e-9 > max_age_s:
            basis[row] = "stale"
        elif e_r is None or not 0.5 <= math.hypot(*msg.side) <= 2.0 \
                or abs(np.dot(msg.side, e_r)) > MAX_ALONG_LINE_OF_SIGHT * math.hypot(*msg.side):
            basis[row] = "inconsistent"
        else:
            sense[row] = -np.asarray(msg.side) / math.hypot(*msg.side)
            basis[row] = "announced"
    return sense, basis


def announcement(own: VehicleState, threat: Track | None, velocity: list[float], basis: str, seq: int) -> Coordination:
    """What ``own`` announces while it flies ``velocity`` against the cooperative ``threat``: its side, the unit
    normal part of the relative velocity to its line of sight; ``"clear"`` without a threat or a side (on the
    line of sight)."""
    e_r = None if threat is None else _line_of_sight(own, threat)
    side = None if e_r is None else _unit_normal(np.subtract(velocity, threat.velocity), e_r)
    header = Header(stamp_ns=own.header.stamp_ns, seq=seq, source="avoidance")
    if side is None:
        return Coordination(header=header, vehicle=own.vehicle, with_vehicle="", side=[0.0, 0.0, 0.0], basis="clear")
    return Coordination(header=header, vehicle=own.vehicle, with_vehicle=threat.track_id, side=side.tolist(),
                        basis=basis)
