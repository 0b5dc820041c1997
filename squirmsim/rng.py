"""Counter-based random numbers: Philox4x32-10 (Salmon et al., SC'11, Random123).

Every normal deviate is a pure function of (seed, step, stream, index), so a run's
noise does not depend on thread count or on where it was resumed. Checked against the
Random123 known-answer vectors in tests/test_rng.py.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

_M0 = np.uint64(0xD2511F53)
_M1 = np.uint64(0xCD9E8D57)
_W0 = np.uint64(0x9E3779B9)
_W1 = np.uint64(0xBB67AE85)
_MASK = np.uint64(0xFFFFFFFF)
_S32 = np.uint64(32)

# Streams in use: a new purpose gets a new number, never a reused one.
STREAM_RANDOM_FLOW = 0


@njit(cache=True, inline="always")
def philox4x32(c0, c1, c2, c3, k0, k1):
    """Ten Philox rounds on a 128-bit counter with a 64-bit key (all uint64 holding 32 bits)."""
    for _ in range(10):
        p0 = _M0 * c0
        p1 = _M1 * c2
        hi0 = p0 >> _S32
        lo0 = p0 & _MASK
        hi1 = p1 >> _S32
        lo1 = p1 & _MASK
        c0, c1, c2, c3 = (hi1 ^ c1 ^ k0) & _MASK, lo1, (hi0 ^ c3 ^ k1) & _MASK, lo0
        k0 = (k0 + _W0) & _MASK
        k1 = (k1 + _W1) & _MASK
    return c0, c1, c2, c3


@njit(cache=True, parallel=True)
def fill_normal(out, seed, step, stream):
    """out.flat[i] ~ N(0, 1), i.i.d., a function of (seed, step, stream, i) only.

    Counter (block, stream, step_lo, step_hi) with key = seed; the four 32-bit words of a
    block give two Box-Muller pairs (32-bit uniforms: deviates are cut at 6.7 sigma, a
    probability of 2e-11, far below any statistic a run can resolve).
    """
    flat = out.reshape(-1)
    n = flat.size
    k0 = np.uint64(seed) & _MASK
    k1 = (np.uint64(seed) >> _S32) & _MASK
    c1 = np.uint64(stream) & _MASK
    c2 = np.uint64(step) & _MASK
    c3 = (np.uint64(step) >> _S32) & _MASK
    nb = (n + 3) // 4
    for b in prange(nb):
        x0, x1, x2, x3 = philox4x32(np.uint64(b) & _MASK, c1, c2, c3, k0, k1)
        i = 4 * b
        r = math.sqrt(-2.0 * math.log((np.float64(x0) + 1.0) * 2.3283064365386963e-10))
        t = 2.0 * math.pi * np.float64(x1) * 2.3283064365386963e-10
        flat[i] = r * math.cos(t)
        if i + 1 < n:
            flat[i + 1] = r * math.sin(t)
        if i + 2 < n:
            r = math.sqrt(-2.0 * math.log((np.float64(x2) + 1.0) * 2.3283064365386963e-10))
            t = 2.0 * math.pi * np.float64(x3) * 2.3283064365386963e-10
            flat[i + 2] = r * math.cos(t)
            if i + 3 < n:
                flat[i + 3] = r * math.sin(t)


def normals(shape, seed, step, stream):
    out = np.empty(shape)
    fill_normal(out, int(seed), int(step), int(stream))
    return out
