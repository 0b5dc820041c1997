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
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .. import rng


@njit(cache=True, parallel=True)
def _colour(spec, z, kx, ky, kz, green, amp):
    nx, ny, nzh = spec.shape[1], spec.shape[2], spec.shape[3]
    r2 = 1.0 / math.sqrt(2.0)
    for i in prange(nx):
        ip = (nx - i) % nx
        for j in range(ny):
            jp = (ny - j) % ny
            for l in range(nzh):
                g = green[i, j, l]
                if g == 0.0:
                    for c in range(3):
                        spec[c, i, j, l] = 0.0
                    continue
                # unit-variance complex draws z: E|z|^2 = 1 after the r2 below (N sits in amp)
                if l == 0:
                    w0 = (complex(z[0, i, j, l, 0], z[0, i, j, l, 1])
                          + complex(z[0, ip, jp, l, 0], -z[0, ip, jp, l, 1])) * r2
                    w1 = (complex(z[1, i, j, l, 0], z[1, i, j, l, 1])
                          + complex(z[1, ip, jp, l, 0], -z[1, ip, jp, l, 1])) * r2
                    w2 = (complex(z[2, i, j, l, 0], z[2, i, j, l, 1])
                          + complex(z[2, ip, jp, l, 0], -z[2, ip, jp, l, 1])) * r2
                else:
                    w0 = complex(z[0, i, j, l, 0], z[0, i, j, l, 1])
                    w1 = complex(z[1, i, j, l, 0], z[1, i, j, l, 1])
                    w2 = complex(z[2, i, j, l, 0], z[2, i, j, l, 1])
                k0 = kx[i]
                k1 = ky[j]
                k2 = kz[l]
                kk = k0 * k0 + k1 * k1 + k2 * k2
                kw = (k0 * w0 + k1 * w1 + k2 * w2) / kk
                s = amp * math.sqrt(g) * r2  # r2: each part of w has variance 1, E|w|^2 = 2
                spec[0, i, j, l] = (w0 - k0 * kw) * s
                spec[1, i, j, l] = (w1 - k1 * kw) * s
                spec[2, i, j, l] = (w2 - k2 * kw) * s


class RandomFlow:
    """ũ of one step: a function of (seed, step) only, drawn once and reused by both DC stages."""

    def __init__(self, stokes, kT: float, dt: float, seed: int):
        self.stokes = stokes
        self.kT = float(kT)
        self.dt = float(dt)
        self.seed = int(seed)
        nx, ny, nz = stokes.grid
        self._z = np.zeros((3, nx, ny, nz // 2 + 1, 2))
        self.field = np.zeros((3, nx, ny, nz))
        N = nx * ny * nz
        V = float(np.prod(stokes.box))
        # unit-variance complex draws stand for fft(w) / sqrt(N) of a unit white field w
        self.amp = N * math.sqrt(2.0 * self.kT / (V * self.dt))

    def draw(self, step: int) -> np.ndarray:
        rng.fill_normal(self._z, self.seed, int(step), rng.STREAM_RANDOM_FLOW)
        s = self.stokes
        _colour(s.spec, self._z, s.kx, s.ky, s.kz, s.green, self.amp)
        s.backward()
        np.copyto(self.field, s.real)
        return self.field
