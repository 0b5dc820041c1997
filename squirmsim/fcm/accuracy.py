"""Accuracy knobs of FCM chosen from a target relative error.

Two discretisation errors set the velocity error of a Gaussian of width sigma on a
grid of spacing h (model.md §2):

* the band edge: truncating the spectrum at |k_i| < pi/h and the alias of the sampled
  Gaussian there cost about exp(-(pi sigma/h)^2) (see spectral_error);
* truncating the Gaussian's support at radius R loses the mass outside it: per axis
  erfc(R / (sqrt(2) sigma)), for spreading and for interpolation.

Both are inverted here so that the user states a tolerance and never a grid or support.
"""

from __future__ import annotations

import functools
import math

SQRT_PI = math.sqrt(math.pi)
SIGMA_DELTA_OVER_A = 1.0 / SQRT_PI
SIGMA_THETA_OVER_A = 1.0 / (6.0 * SQRT_PI) ** (1.0 / 3.0)


def sigma_delta(a):
    """Width of the force envelope Delta: sigma = a / sqrt(pi) (gives the Stokes drag)."""
    return a * SIGMA_DELTA_OVER_A


def sigma_theta(a):
    """Width of the dipole envelope Theta: gives the rigid-sphere self-strain -3S/(20 pi eta a^3)."""
    return a * SIGMA_THETA_OVER_A


@functools.lru_cache(maxsize=64)
def erfcinv(y: float) -> float:
    """Inverse of erfc on (0, 1], by bisection (no scipy dependency): 200 halvings, so kept
    per argument (the supports ask it for one tolerance, once per width and axis)."""
    if not 0.0 < y <= 1.0:
        raise ValueError("erfcinv needs 0 < y <= 1")
    lo, hi = 0.0, 30.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if math.erfc(mid) > y:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def spectral_error(sigma: float, h: float) -> float:
    """Relative velocity error of a Gaussian of width sigma on spacing h: exp(-(pi sigma/h)^2).

    At the band edge k = pi/h the sampled Gaussian's first alias is as large as the
    retained mode, so the error is set by Δ̂(pi/h)^2 = exp(-pi^2 sigma^2/h^2), and it
    depends on the sub-grid position. Against the closed-form periodic mobility the
    largest errors over random positions were 1.4e-4 at sigma/h = 0.94 and 3.3e-5 at
    1.016, this formula within 15 % (benchmarks/accuracy_vs_cost.py). The truncation
    of the spectrum itself, erfc(pi sigma/h), is smaller by a factor ~ pi^1.5 sigma/h.
    """
    return math.exp(-((math.pi * sigma / h) ** 2))


def min_sigma_over_h(tolerance: float) -> float:
    """Smallest sigma/h whose spectral error is below `tolerance`."""
    return math.sqrt(math.log(1.0 / tolerance)) / math.pi


# Spreading and interpolation both truncate, each Gaussian moment up to second order in
# the polynomial prefactor matters (d^2 Theta in the squirming mode H); a tenth of the
# tolerance per truncation keeps the total below it (checked by tests/test_fcm.py).
SUPPORT_SAFETY = 0.1


def support_radius(sigma: float, tolerance: float) -> float:
    """Radius beyond which a Gaussian's contribution is below the tolerance budget."""
    return math.sqrt(2.0) * sigma * erfcinv(SUPPORT_SAFETY * tolerance)


def support_halfwidth(sigma: float, h: float, tolerance: float) -> int:
    """Grid points on each side of the nearest node: every node within the radius is kept."""
    r = support_radius(sigma, tolerance)
    return max(1, math.ceil(r / h - 0.5))


def _is_fast_size(n: int, primes=(2, 3, 5, 7)) -> bool:
    for p in primes:
        while n % p == 0:
            n //= p
    return n == 1


def next_fast_size(n: int, primes=(2, 3, 5, 7)) -> int:
    """Smallest even n' >= n with only factors in `primes` (FFTW is fastest there)."""
    n = max(n, 8)
    while n % 2 or not _is_fast_size(n, primes):
        n += 1
    return n


# Single-precision r2c transforms cost least a point at sizes of factors 2 and 3 alone; a
# few more points than a size with 5 or 7 still pay (the cost by size:
# benchmarks/fast_kernels.py, benchmarks/results/fast_kernels.txt).
SMOOTH_SIZE_SLACK = 1.1


def smooth_grid(box, h_max: float) -> tuple[int, int, int]:
    """Like auto_grid, preferring sizes of factors 2 and 3 (at most SMOOTH_SIZE_SLACK more
    points an axis): 72 rather than 70 for the paper box's fast grid, ~30 % less a transform."""
    fast, smooth = auto_grid(box, h_max), auto_grid(box, h_max, primes=(2, 3))
    return tuple(s if s <= SMOOTH_SIZE_SLACK * f else f for f, s in zip(fast, smooth))


# Squirming modes (G on grad Delta, H on lap Theta) and Theta-averaged rotation carry one
# to three powers of k in their spectra, which multiply the band-edge error: measured on
# an isolated squirmer, the angular-velocity error is 10-20 exp(-(pi sigma_T/h)^2)
# (benchmarks/accuracy_vs_cost.py). Their envelopes get a tolerance 15 times tighter.
DERIVATIVE_ERROR_FACTOR = 15.0


def max_spacing(envelopes, tolerance: float) -> float:
    """Largest h meeting the tolerance for every (sigma, derivative) envelope in use."""
    return min(sig / min_sigma_over_h(tolerance / (DERIVATIVE_ERROR_FACTOR if der else 1.0)) for sig, der in envelopes)


def auto_grid(box, h_max: float, primes=(2, 3, 5, 7)) -> tuple[int, int, int]:
    """Coarsest FFT-friendly grid (sizes of factors in `primes`) with spacing at most h_max."""
    return tuple(next_fast_size(math.ceil(L / h_max - 1e-9), primes) for L in box)


def grid_problem(box, grid, h_max: float, tolerance: float) -> str | None:
    """A one-line reason why `grid` is too coarse, or None when it meets the tolerance."""
    for L, n in zip(box, grid):
        h = L / n
        if h > h_max * (1 + 1e-12):
            nmin = math.ceil(L / h_max - 1e-9)
            return (
                f"spacing {h:.4g} is too coarse for the smallest Gaussian at tolerance {tolerance:g} "
                f'(needs h <= {h_max:.4g}: at least {nmin} points per edge of {L:g}, or grid = "auto")'
            )
    return None
