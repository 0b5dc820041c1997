"""squirmsim.rng: Philox4x32-10 counter-based normals (model.md §5 needs them i.i.d.).

Known answers come from Random123 (kat_vectors, philox4x32_10); the normal deviates are
checked against an independent pure-Python Philox + Box-Muller, then statistically.
Every statistical test below uses a fixed seed, so it is deterministic; the comments
give the size of the defect each one would catch.
"""

import math

import numba
import numpy as np
import pytest
from scipy import stats

from squirmsim import rng

MASK = 0xFFFFFFFF

# Random123 kat_vectors: philox4x32 10 rounds, (counter, key) -> output.
KAT = [
    (
        (0x00000000, 0x00000000, 0x00000000, 0x00000000),
        (0x00000000, 0x00000000),
        (0x6627E8D5, 0xE169C58D, 0xBC57AC4C, 0x9B00DBD8),
    ),
    (
        (0xFFFFFFFF, 0xFFFFFFFF, 0xFFFFFFFF, 0xFFFFFFFF),
        (0xFFFFFFFF, 0xFFFFFFFF),
        (0x408F276D, 0x41C83B0E, 0xA20BC7C6, 0x6D5451FD),
    ),
    (
        (0x243F6A88, 0x85A308D3, 0x13198A2E, 0x03707344),
        (0xA4093822, 0x299F31D0),
        (0xD16CFE09, 0x94FDCCEB, 0x5001E420, 0x24126EA1),
    ),
]


def philox_py(ctr, key):
    """Philox4x32-10 written from Salmon et al. (2011), plain Python integers."""
    c0, c1, c2, c3 = ctr
    k0, k1 = key
    for _ in range(10):
        p0 = 0xD2511F53 * c0
        p1 = 0xCD9E8D57 * c2
        c0, c1, c2, c3 = ((p1 >> 32) ^ c1 ^ k0) & MASK, p1 & MASK, ((p0 >> 32) ^ c3 ^ k1) & MASK, p0 & MASK
        k0 = (k0 + 0x9E3779B9) & MASK
        k1 = (k1 + 0xBB67AE85) & MASK
    return c0, c1, c2, c3


def normals_py(n, seed, step, stream):
    """The documented layout of rng.fill_normal: counter (block, stream, step_lo, step_hi),
    key (seed_lo, seed_hi), two Box-Muller pairs per block from (x + 1) 2^-32 uniforms."""
    out = []
    for b in range((n + 3) // 4):
        x = philox_py((b, stream & MASK, step & MASK, (step >> 32) & MASK), (seed & MASK, (seed >> 32) & MASK))
        for u1, u2 in ((x[0], x[1]), (x[2], x[3])):
            r = math.sqrt(-2.0 * math.log((u1 + 1.0) * 2.0**-32))
            t = 2.0 * math.pi * u2 * 2.0**-32
            out += [r * math.cos(t), r * math.sin(t)]
    return np.array(out[:n])


@pytest.mark.parametrize("ctr,key,expect", KAT)
def test_philox_known_answers(ctr, key, expect):
    u = np.uint64
    got = rng.philox4x32(*(u(c) for c in ctr), *(u(k) for k in key))
    assert tuple(int(g) for g in got) == expect
    assert philox_py(ctr, key) == expect  # the reference below is right too


@pytest.mark.parametrize("seed,step,stream", [(0, 0, 0), (12345, 7, 0), (2**40 + 3, 2**33 + 5, 3)])
def test_normals_match_reference_layout(seed, step, stream):
    """Exact layout (counter words, key words, Box-Muller) against the pure-Python reference.

    Any swap of counter/key words, a lost high word of a 64-bit seed or step, or a wrong
    uniform map changes the values at O(1): tolerance is a few ulps of libm differences.
    """
    n = 4 * 25 + 3  # a partial last block too
    got = rng.normals((n,), seed, step, stream)
    ref = normals_py(n, seed, step, stream)
    np.testing.assert_allclose(got, ref, rtol=1e-13, atol=1e-13)


def test_values_depend_on_index_only():
    """out.flat[i] is a function of (seed, step, stream, i): shape and length do not matter."""
    a = rng.normals((1001,), 5, 9, 0)
    b = rng.normals((7, 11, 13), 5, 9, 0).ravel()
    assert np.array_equal(a, b[:1001])
    assert np.array_equal(rng.normals((10,), 5, 9, 0), a[:10])
    assert np.array_equal(rng.normals((500,), 5, 9, 0), rng.normals((500,), 5, 9, 0))


N_STAT = 2_000_000


@pytest.fixture(scope="module")
def big():
    return rng.normals((N_STAT,), 2024, 17, rng.STREAM_RANDOM_FLOW)


def test_normal_moments(big):
    """Mean, variance and kurtosis of 2e6 deviates.

    SE: mean 7.1e-4, variance 1.0e-3, 4th moment 6.9e-3. A variance wrong by 1 % is a
    10-sigma failure; the bounds are 5 SE.
    """
    n = big.size
    assert abs(big.mean()) < 5 / math.sqrt(n)
    assert abs(big.var() - 1.0) < 5 * math.sqrt(2.0 / n)
    assert abs(np.mean(big**4) - 3.0) < 5 * math.sqrt(96.0 / n)
    assert abs(np.mean(big**3)) < 5 * math.sqrt(15.0 / n)
    # 32-bit uniforms: Box-Muller radii are cut at sqrt(-2 ln 2^-32) = 6.66
    assert np.abs(big).max() <= math.sqrt(-2.0 * math.log(2.0**-32)) + 1e-12


def test_normal_ks(big):
    """Kolmogorov-Smirnov against N(0, 1): at n = 2e6 the 1e-4 critical D is 1.4e-3, so a
    CDF defect of 0.15 % anywhere (e.g. a 0.7 % scale error, a bias of 0.004) fails.
    Also the tail frequency beyond 4 sigma (expected 126.7, Poisson SE 11)."""
    res = stats.kstest(big, "norm")
    assert res.pvalue > 1e-4, res
    tail = int(np.sum(np.abs(big) > 4.0))
    expect = N_STAT * 2 * stats.norm.sf(4.0)
    assert abs(tail - expect) < 5 * math.sqrt(expect)


def test_independence_of_streams_steps_seeds(big):
    """Pearson correlation between sequences for neighbouring steps, streams, seeds, and
    between neighbouring indices (also of squares, which a shared Box-Muller radius
    would correlate). SE 1/sqrt(n) = 7.1e-4 (n = 2e6); bound 5 SE, so any correlation
    above 0.0035 fails."""
    n = big.size
    bound = 5 / math.sqrt(n)
    others = [
        rng.normals((n,), 2024, 18, rng.STREAM_RANDOM_FLOW),  # next step
        rng.normals((n,), 2024, 17 + 2**32, rng.STREAM_RANDOM_FLOW),  # high step word
        rng.normals((n,), 2024, 17, 1),  # another stream
        rng.normals((n,), 2025, 17, rng.STREAM_RANDOM_FLOW),  # next seed
        rng.normals((n,), 2024 + 2**32, 17, rng.STREAM_RANDOM_FLOW),  # high seed word
    ]
    for o in others:
        assert not np.array_equal(o[:16], big[:16])
        assert abs(np.corrcoef(big, o)[0, 1]) < bound
        assert abs(np.corrcoef(big**2, o**2)[0, 1]) < bound
    for lag in (1, 2, 3, 4):
        assert abs(np.corrcoef(big[:-lag], big[lag:])[0, 1]) < bound
        assert abs(np.corrcoef(big[:-lag] ** 2, big[lag:] ** 2)[0, 1]) < bound


def test_thread_count_does_not_change_values():
    """Bit-identical deviates with 1 and 2 numba threads (the counter, not the thread,
    decides every value)."""
    before = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        a = rng.normals((3, 33, 17, 9), 99, 123456, 0)
        numba.set_num_threads(min(2, numba.config.NUMBA_NUM_THREADS))
        b = rng.normals((3, 33, 17, 9), 99, 123456, 0)
    finally:
        numba.set_num_threads(before)
    assert np.array_equal(a, b)
