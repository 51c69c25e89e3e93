"""Counter-based random numbers: Philox4x32-10, addressable by (seed, vehicle, tick, stream, index).

Why not ``np.random.default_rng([seed, vehicle, tick])``: building a
generator costs ~15 us, once per sensor scan, which is most of a Monte
Carlo tick's budget; and a numpy Generator cannot be driven from inside a
numba loop over encounters. Philox (Salmon et al., "Parallel random
numbers: as easy as 1, 2, 3", SC'11; the Random123 reference) is a keyed
bijection of a 128-bit counter: every number is a pure function of where it
sits, so a scan's draws are the same whoever computes them, in whatever
order, in one process or in a batch of a million encounters.

Addressing: key = (seed mod 2^32, seed div 2^32 mod 2^32); counter =
(tick mod 2^32, crc32(vehicle id), stream, block). A block yields four
32-bit words = two uniforms of 53 bits, ``(hi << 21 | lo >> 11) * 2^-53``
in [0, 1). Normals are Box-Muller pairs of consecutive uniforms; a Poisson
count is the number of unit-rate exponential arrivals within the mean.
"""

from __future__ import annotations

import math
import zlib

import numpy as np

from .jit import njit

_M0, _M1 = np.uint64(0xD2511F53), np.uint64(0xCD9E8D57)
_W0, _W1 = np.uint64(0x9E3779B9), np.uint64(0xBB67AE85)
_MASK = np.uint64(0xFFFFFFFF)
_SHIFT32, _SHIFT21, _SHIFT11 = np.uint64(32), np.uint64(21), np.uint64(11)
_TWO_M53 = 2.0 ** -53
_TWO_PI = 2.0 * math.pi


@njit(cache=True)
def philox4x32(c0, c1, c2, c3, k0, k1):
    """The Philox4x32-10 bijection of counter ``(c0..c3)`` under key ``(k0, k1)``, all 32-bit words."""
    x0, x1, x2, x3 = np.uint64(c0), np.uint64(c1), np.uint64(c2), np.uint64(c3)
    a, b = np.uint64(k0), np.uint64(k1)
    for _ in range(10):
        p0 = _M0 * x0
        p1 = _M1 * x2
        x0, x1, x2, x3 = ((p1 >> _SHIFT32) ^ x1 ^ a) & _MASK, p1 & _MASK, ((p0 >> _SHIFT32) ^ x3 ^ b) & _MASK, \
            p0 & _MASK
        a = (a + _W0) & _MASK
        b = (b + _W1) & _MASK
    return x0, x1, x2, x3


@njit(cache=True)
def uniforms(key0, key1, tick, vehicle, stream, out):
    """Fill ``out`` with the uniforms [0, 1) of ``stream``, from index 0."""
    n = out.shape[0]
    for block in range((n + 1) // 2):
        x0, x1, x2, x3 = philox4x32(tick & 0xFFFFFFFF, vehicle, stream, block, key0, key1)
        out[2 * block] = ((x0 << _SHIFT21) | (x1 >> _SHIFT11)) * _TWO_M53
        if 2 * block + 1 < n:
            out[2 * block + 1] = ((x2 << _SHIFT21) | (x3 >> _SHIFT11)) * _TWO_M53


@njit(cache=True)
def normals(key0, key1, tick, vehicle, stream, out):
    """Fill ``out`` with standard normals of ``stream`` (Box-Muller on its uniform pairs)."""
    n = out.shape[0]
    u = np.empty(n + (n & 1))
    uniforms(key0, key1, tick, vehicle, stream, u)
    for k in range(0, n, 2):
        radius = math.sqrt(-2.0 * math.log(1.0 - u[k]))
        angle = _TWO_PI * u[k + 1]
        out[k] = radius * math.cos(angle)
        if k + 1 < n:
            out[k + 1] = radius * math.sin(angle)


@njit(cache=True)
def poisson(key0, key1, tick, vehicle, stream, mean):
    """A Poisson(``mean``) count from ``stream``: exponential arrivals until their sum passes the mean.

    Exact for any mean, at a cost of mean + 1 uniforms (the sensors' means are small).
    """
    count, total, block = 0, 0.0, 0
    while True:
        x0, x1, x2, x3 = philox4x32(tick & 0xFFFFFFFF, vehicle, stream, block, key0, key1)
        for u in (((x0 << _SHIFT21) | (x1 >> _SHIFT11)) * _TWO_M53, ((x2 << _SHIFT21) | (x3 >> _SHIFT11)) * _TWO_M53):
            total -= math.log(1.0 - u)
            if total > mean:
                return count
            count += 1
        block += 1


def stream_key(seed: int, vehicle: str) -> tuple[int, int, int]:
    """``(key0, key1, vehicle word)`` of a scenario seed and a vehicle id, the fixed part of every address."""
    if seed < 0 or seed >= 2 ** 64:
        raise ValueError(f"seed must be in [0, 2**64), got {seed}")
    return seed & 0xFFFFFFFF, seed >> 32, zlib.crc32(vehicle.encode())
