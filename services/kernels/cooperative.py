"""The implicit side-of-passage rule of two cooperative UAVs (the paper's Definition 7), as an njit kernel.

Each equipped UAV resolves a conflict with the other as if it were a
non-cooperative intruder, its minimum-deviation tangent (MATH.md, eq. 25).
Away from head-on the two answers already agree: swapping the UAVs negates
the line of sight ``e_r`` and the relative velocity ``u_d``, so each pushes
the relative velocity the same way and their changes add. Near head-on
(``u_d`` within the sensors' noise of ``e_r``) each side is decided by
noise, and when the two noisy choices differ the manoeuvres cancel.

The rule: the plane of the manoeuvre goes through ``e_r`` and
``u_d``'s part normal to ``e_r`` plus ``lean |u_d| sin(alpha) e_right``,
with ``e_right = normalise(e_r x z)`` the horizontal right of the line of
sight (right of ``u_d`` when the line of sight is vertical; east for the
lower UAV, west for the upper, when both are vertical) and
``sin(alpha) = S' / |r|`` the cone's half-angle. Swapping the UAVs negates
every term, so the two planes, tangents and velocity changes are exactly
opposite: mutually exclusive strategies (both pass right, rules of the
air), each adding to the other's. Robustness: in a conflict the normal
part is shorter than ``|u_d| sin(alpha)``, so the leaned vector's
component along ``e_right`` exceeds ``(lean - 1) |u_d| sin(alpha)`` and
the two UAVs pass on opposite sides unless their estimates of the angle
between ``u_d`` and ``e_r`` differ by more than ``(lean - 1) alpha``
(``alpha`` itself at the default lean of 2, e.g. 5.7 degrees at 2 km with a
200 m reserve). The price is a larger deviation when the natural side is
left: the plane leans right by up to ``lean alpha``.
"""

from __future__ import annotations

import math

from .jit import njit

DEFAULT_LEAN = 2.0
"""``lean``: how far right, in cone half-angles, the plane of a cooperative manoeuvre leans."""

KEEP_OWN_SIDE_COS = math.cos(math.radians(45.0))
"""A follower keeps its own implicit side when it is within 45 degrees of the side announced for it: the two
already pass on opposite sides, each at its own minimum (:func:`heeded_side`)."""

ALWAYS_SPECIAL_RAD = 0.5 * math.pi
"""The resolution's special-case tolerance that makes it take the plane through the side hint whenever
``u_d`` closes on the intruder (every conflict outside the reserve)."""


@njit(cache=True, inline="always")
def cooperative_side(rx, ry, rz, ux, uy, uz, reserve, lean):
    """The side hint ``(hx, hy, hz)`` of the plane of a cooperative manoeuvre (module docstring).

    ``r`` the line of sight to the other UAV, ``u`` the relative desired
    velocity; zeros when inside the reserve (no tangent: the escape).
    """
    dist = math.sqrt(rx * rx + ry * ry + rz * rz)
    if dist <= reserve:
        return 0.0, 0.0, 0.0
    ex, ey, ez = rx / dist, ry / dist, rz / dist
    a = ux * ex + uy * ey + uz * ez
    gx, gy = ey, -ex
    if math.hypot(gx, gy) <= 1e-12:  # a vertical line of sight: right of u; u vertical too: by who is above
        gx, gy = uy, -ux
        if math.hypot(gx, gy) == 0.0:
            gx = math.copysign(1.0, ez)
    h = math.hypot(gx, gy)
    gx, gy = gx / h, gy / h
    push = lean * math.sqrt(ux * ux + uy * uy + uz * uz) * reserve / dist
    return ux - a * ex + push * gx, uy - a * ey + push * gy, uz - a * ez


@njit(cache=True, inline="always")
def heeded_side(hx, hy, hz, sx, sy, sz):
    """The side hint of a follower whose implicit hint is ``h``, given the side ``s`` a leader's announcement
    settles for it (zeros: none): ``h`` within ``KEEP_OWN_SIDE_COS`` of ``s`` (the views differ by noise, the
    senses agree), else ``s`` (the leader flies another side than the implicit rule's, e.g. against a third
    aircraft, or the views differ beyond its margin). Inside the reserve (``h`` zero) the escape stays."""
    ss = sx * sx + sy * sy + sz * sz
    hh = hx * hx + hy * hy + hz * hz
    if ss > 0.0 and hh > 0.0 and hx * sx + hy * sy + hz * sz < KEEP_OWN_SIDE_COS * math.sqrt(ss * hh):
        return sx, sy, sz
    return hx, hy, hz
