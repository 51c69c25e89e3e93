"""Philox4x32-10 against the Random123 known-answer vectors, and the distributions built on it."""

import math

import numpy as np
import pytest

from uav_aca.services.kernels.philox import normals, philox4x32, poisson, stream_key, uniforms

KAT = [  # Random123 kat_vectors: philox4x32 10 counter key -> output
    ((0, 0, 0, 0), (0, 0), (0x6627E8D5, 0xE169C58D, 0xBC57AC4C, 0x9B00DBD8)),
    ((0xFFFFFFFF,) * 4, (0xFFFFFFFF,) * 2, (0x408F276D, 0x41C83B0E, 0xA20BC7C6, 0x6D5451FD)),
    ((0x243F6A88, 0x85A308D3, 0x13198A2E, 0x03707344), (0xA4093822, 0x299F31D0),
     (0xD16CFE09, 0x94FDCCEB, 0x5001E420, 0x24126EA1)),
]


@pytest.mark.parametrize("counter, key, expected", KAT)
def test_known_answers(counter, key, expected):
    assert tuple(int(x) for x in philox4x32(*counter, *key)) == expected


def test_a_draw_depends_on_its_address_only():
    k0, k1, v = stream_key(11, "uav2")
    long, short = np.empty(9), np.empty(4)
    uniforms(k0, k1, 7, v, 0, long)
    uniforms(k0, k1, 7, v, 0, short)
    assert np.array_equal(long[:4], short)
    other = np.empty(4)
    uniforms(k0, k1, 8, v, 0, other)
    assert not np.array_equal(other, short)
    uniforms(*stream_key(11, "uav1")[:2], 7, stream_key(11, "uav1")[2], 0, other)
    assert not np.array_equal(other, short)


def test_uniform_and_normal_moments():
    k0, k1, v = stream_key(3, "x")
    u, z = np.empty(200_001), np.empty(200_001)
    uniforms(k0, k1, 0, v, 0, u)
    normals(k0, k1, 0, v, 1, z)
    assert u.min() >= 0.0 and u.max() < 1.0
    assert abs(u.mean() - 0.5) < 0.003 and abs(u.var() - 1 / 12) < 0.001
    assert abs(z.mean()) < 0.01 and abs(z.std() - 1.0) < 0.01
    assert abs(np.mean(np.abs(z) < 1.96) - 0.95) < 0.003


@pytest.mark.parametrize("mean", [0.05, 1.0, 40.0])
def test_poisson_moments(mean):
    k0, k1, v = stream_key(5, "radar")
    counts = np.array([poisson(k0, k1, t, v, 2, mean) for t in range(20_000)])
    se = math.sqrt(mean / counts.size)
    assert abs(counts.mean() - mean) < 5 * se
    assert abs(counts.var() - mean) < 0.1 * mean + 5 * se


def test_seed_range():
    with pytest.raises(ValueError, match="seed"):
        stream_key(-1, "a")
    assert stream_key(2 ** 40 + 3, "a")[:2] == (3, 2 ** 8)
