"""The random flow of fluctuating FCM, drawn directly in Fourier space (model.md §5).

The fluctuating stress P with <P P> = 2 kT eta (δδ + δδ) δ(x-x') δ(t-t') drives
ũ = solve(∇·P), whose modes are independent with covariance (2kT/(eta V dt)) (I - k̂k̂)/k^2.
Drawing û directly costs 3 inverse FFTs instead of the 6 forward + 3 inverse of the
real-space stress, and gives the same statistics (tests/test_brownian.py compares both).

Discrete FDT: with w a real white field of unit variance, ŵ = fft(w) has <ŵ ŵ*> = N, so

    û = sqrt(N 2 kT / (V dt)) sqrt(green) (I - k̂k̂) ŵ,    green = 1/(eta k^2),

i.e. û = N sqrt(2 kT / (V dt)) sqrt(green) (I - k̂k̂) z with z = ŵ/sqrt(N) of unit variance

makes <ũ ũᵀ> = (2kT/(ΔV dt)) L for the grid's own Stokes operator L, hence
<Ṽ Ṽᵀ> = (2 kT/dt) M for the grid's own FCM mobility M = ΔV Jᵀ L J exactly.
The k_z = 0 plane of the r2c layout must be Hermitian: ŵ(k) and ŵ(-k) are built from
the same pair of draws. Nyquist modes and k = 0 carry nothing (green = 0 there).

The draws z are independent, zero-mean, unit-variance, but uniform rather than normal
(sqrt(3) (2u - 1), u on 2^16 levels from one Philox block per mode, drawn and coloured
in one pass, no buffer of deviates): the FDT above needs only their covariance, and
every velocity or field value is a sum over >= 1e4 independent modes, so its excess
kurtosis is -1.2 / (number of modes it averages), < 1e-4 for a tracer of the paper's
grid (tests/test_speed.py checks a tracer's random velocity is Gaussian to that power).
This is 20x cheaper than Box-Muller normals, which were a quarter of a Brownian step.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .. import rng

_SQRT3 = math.sqrt(3.0)
_U16 = 1.0 / 65536.0


@njit(cache=True, inline="always")
def _mode_draws(b, c1, c2, c3, k0, k1):
    """Six unit-variance uniform deviates of mode b (one Philox block, 16 bits each)."""
    x0, x1, x2, _ = rng.philox4x32(np.uint64(b) & rng._MASK, c1, c2, c3, k0, k1)
    m = np.uint64(0xFFFF)
    s = np.uint64(16)
    a0 = _SQRT3 * ((2.0 * np.float64(x0 & m) + 1.0) * _U16 - 1.0)
    a1 = _SQRT3 * ((2.0 * np.float64(x0 >> s) + 1.0) * _U16 - 1.0)
    a2 = _SQRT3 * ((2.0 * np.float64(x1 & m) + 1.0) * _U16 - 1.0)
    a3 = _SQRT3 * ((2.0 * np.float64(x1 >> s) + 1.0) * _U16 - 1.0)
    a4 = _SQRT3 * ((2.0 * np.float64(x2 & m) + 1.0) * _U16 - 1.0)
    a5 = _SQRT3 * ((2.0 * np.float64(x2 >> s) + 1.0) * _U16 - 1.0)
    return complex(a0, a1), complex(a2, a3), complex(a4, a5)


@njit(cache=True, inline="always")
def _unit(x):
    """A unit-variance uniform deviate from 16 bits (as in _mode_draws)."""
    return _SQRT3 * ((2.0 * np.float64(x) + 1.0) * _U16 - 1.0)


# One kernel (62 lines) for the Philox blocks and the colouring of a z-line: Numba fuses
# and parallelises the loops of one function only (the length is its constraint).
@njit(cache=True, parallel=True)
def draw_colour(spec, seed, step, stream, kx, ky, kz, green, amp):
    """spec = the step's coloured random spectrum, a function of (seed, step, stream) only.

    Per z-line the Philox blocks come first (a branch-free integer loop), then the colouring
    in real arithmetic (Numba's complex / real is a full complex division): the same values,
    bit for bit, as a mode-by-mode complex loop, at ~0.7x its time.
    """
    nx, ny, nzh = spec.shape[1], spec.shape[2], spec.shape[3]
    k0s = np.uint64(seed) & rng._MASK
    k1s = (np.uint64(seed) >> rng._S32) & rng._MASK
    c1 = np.uint64(stream) & rng._MASK
    c2 = np.uint64(step) & rng._MASK
    c3 = (np.uint64(step) >> rng._S32) & rng._MASK
    r2 = 1.0 / math.sqrt(2.0)
    m16 = np.uint64(0xFFFF)
    s16 = np.uint64(16)
    for i in prange(nx):
        ip = (nx - i) % nx
        X0 = np.empty(nzh, np.uint64)
        X1 = np.empty(nzh, np.uint64)
        X2 = np.empty(nzh, np.uint64)
        k0 = kx[i]
        for j in range(ny):
            jp = (ny - j) % ny
            base = np.uint64((i * ny + j) * nzh)
            for l in range(nzh):
                x0, x1, x2, _ = rng.philox4x32((base + np.uint64(l)) & rng._MASK, c1, c2, c3, k0s, k1s)
                X0[l] = x0
                X1[l] = x1
                X2[l] = x2
            k1 = ky[j]
            for l in range(nzh):
                g = green[i, j, l]
                if g == 0.0:
                    for c in range(3):
                        spec[c, i, j, l] = 0.0
                    continue
                x0 = X0[l]
                x1 = X1[l]
                x2 = X2[l]
                a0 = _unit(x0 & m16)
                b0 = _unit(x0 >> s16)
                a1 = _unit(x1 & m16)
                b1 = _unit(x1 >> s16)
                a2 = _unit(x2 & m16)
                b2 = _unit(x2 >> s16)
                if l == 0:  # Hermitian plane: w(k) = (w + conj(w(-k))) / sqrt 2
                    v0, v1, v2 = _mode_draws((ip * ny + jp) * nzh, c1, c2, c3, k0s, k1s)
                    a0 = (a0 + v0.real) * r2
                    b0 = (b0 - v0.imag) * r2
                    a1 = (a1 + v1.real) * r2
                    b1 = (b1 - v1.imag) * r2
                    a2 = (a2 + v2.real) * r2
                    b2 = (b2 - v2.imag) * r2
                k2 = kz[l]
                kk = k0 * k0 + k1 * k1 + k2 * k2
                kwa = (k0 * a0 + k1 * a1 + k2 * a2) / kk
                kwb = (k0 * b0 + k1 * b1 + k2 * b2) / kk
                s = amp * math.sqrt(g) * r2  # r2: each part of w has variance 1, E|w|^2 = 2
                spec[0, i, j, l] = complex((a0 - k0 * kwa) * s, (b0 - k0 * kwb) * s)
                spec[1, i, j, l] = complex((a1 - k1 * kwa) * s, (b1 - k1 * kwb) * s)
                spec[2, i, j, l] = complex((a2 - k2 * kwa) * s, (b2 - k2 * kwb) * s)


class RandomFlow:
    """ũ of one step: a function of (seed, step) only, drawn once and reused by both DC stages.

    It owns its field and spectrum (and their plans): the solver's buffers are never
    touched, so the solver's flow stays valid whatever is drawn.
    """

    def __init__(self, stokes, kT: float, dt: float, seed: int):
        self.stokes = stokes
        self.kT = float(kT)
        self.dt = float(dt)
        self.seed = int(seed)
        nx, ny, nz = stokes.grid
        self.field, self._spec, _, self._backward = stokes.make_buffers()
        self.field[...] = 0.0
        N = nx * ny * nz
        V = float(np.prod(stokes.box))
        # unit-variance complex draws stand for fft(w) / sqrt(N) of a unit white field w
        self.amp = N * math.sqrt(2.0 * self.kT / (V * self.dt))
        self.step = None
        self.on_spectrum = None  # called with the step's spectrum before its inverse transform

    def draw(self, step: int) -> np.ndarray:
        """The random flow of `step` (the returned array is overwritten by the next draw)."""
        s = self.stokes
        draw_colour(
            self._spec,
            self.seed,
            int(step),
            rng.STREAM_RANDOM_FLOW,
            s.kx,
            s.ky,
            s.kz,
            s.green,
            self.amp * s.inverse_scale,
        )
        if self.on_spectrum is not None:
            self.on_spectrum(self._spec)
        self._backward()
        self.step = int(step)
        return self.field

    def memory_bytes(self) -> int:
        return int(self.field.nbytes + self._spec.nbytes)
