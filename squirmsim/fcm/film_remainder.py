"""The fast method's small particles in a film: the part of their Brownian motion the grid
does not carry, exactly, as a function of the height (docs/film.md).

A small particle (width σ) sees the grid's random flow at its own Gaussian, so the grid
carries the modes k of the doubled box's grid (|m_i| < n_i/2, k ≠ 0) of its mobility;
the rest, R(x) = (1/V) Σ_{k outside the grid} e^{-k²σ²} G(k) e^{ik·x}, G = (I - k̂k̂)/(η k²),
is drawn as an independent increment. In the periodic cube R(0) is the Hasimoto
self-mobility less the grid's share (fcm.fast). In a film the wall-bounded mobility of a
particle at height z is M(0) + M(2z ẑ) R (its image at -z, and through the doubled box's
period every further image), so its remainder is diagonal,

    r_ii(z) = (1/V) Σ_kz S_ii(kz) [1 + R_ii cos(2 kz z)],   S_ii(kz) = Σ_{kx,ky} e^{-k²σ²} G_ii(k)

over the modes outside the grid (R = diag(1, 1, -1)), and ∇·r = ∂r_zz/∂z. The sums over
(kx, ky) are made once (`remainder_spectrum`); evaluating r and ∂r_zz/∂z at N heights costs
N times the number of kz.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .mirror import MIRROR

# the Gaussian factor below which modes are dropped: e^{-k²σ²} < 1e-16 beyond
_K_SIGMA = math.sqrt(-math.log(1e-16))


@njit(cache=True)
def _spectrum(Lx, Ly, Lz, nx, ny, nz, sigma, eta, Mx, My, Mz):
    S = np.zeros((2 * Mz + 1, 3))
    kmax2 = (_K_SIGMA / sigma) ** 2
    for a in range(-Mx, Mx + 1):
        kx = 2.0 * math.pi * a / Lx
        ingx = 2 * abs(a) < nx
        for b in range(-My, My + 1):
            ky = 2.0 * math.pi * b / Ly
            ingy = 2 * abs(b) < ny
            for c in range(-Mz, Mz + 1):
                if a == 0 and b == 0 and c == 0:
                    continue
                if ingx and ingy and 2 * abs(c) < nz:
                    continue  # a mode of the grid: its random flow carries it
                kz = 2.0 * math.pi * c / Lz
                k2 = kx * kx + ky * ky + kz * kz
                if k2 > kmax2:
                    continue
                g = math.exp(-k2 * sigma * sigma) / (eta * k2)
                S[c + Mz, 0] += g * (1.0 - kx * kx / k2)
                S[c + Mz, 1] += g * (1.0 - ky * ky / k2)
                S[c + Mz, 2] += g * (1.0 - kz * kz / k2)
    return S


def remainder_spectrum(box, grid, sigma, eta):
    """(kz (n,), S (n, 3) / V): the (kx, ky) sums of the modes outside the grid, per kz, for a
    periodic box (the doubled one, for a film) and its grid."""
    box = np.asarray(box, float)
    kmax = _K_SIGMA / float(sigma)
    M = [int(math.ceil(kmax * L / (2.0 * math.pi))) for L in box]
    S = _spectrum(*map(float, box), *map(int, grid), float(sigma), float(eta), *M)
    kz = 2.0 * math.pi * np.arange(-M[2], M[2] + 1) / box[2]
    return kz, S / float(np.prod(box))


class SmallRemainder:
    """r(z) and ∂r_zz/∂z of small particles of widths sigma (N,) in a film of the doubled box
    `box` (edges, z doubled) on its grid."""

    def __init__(self, box, grid, sigma, eta):
        sigma = np.asarray(sigma, float)
        self.widths, self.group = np.unique(sigma, return_inverse=True)
        self.spectra = [remainder_spectrum(box, grid, s, eta) for s in self.widths]

    def diagonal(self, z):
        """(r (N, 3), ∂r_zz/∂z (N,)) at heights z (N,)."""
        z = np.asarray(z, float)
        r = np.empty((z.size, 3))
        dr = np.empty(z.size)
        for g, (kz, S) in enumerate(self.spectra):
            sel = np.flatnonzero(self.group == g)
            phase = 2.0 * np.outer(z[sel], kz)
            c, s = np.cos(phase), np.sin(phase)
            r[sel] = S.sum(axis=0) + (c @ S) * MIRROR
            dr[sel] = 2.0 * (s @ (kz * S[:, 2]))  # -∂/∂z of S_zz cos(2 kz z), R_zz = -1
        return r, dr

    def self_term(self):
        """(N, 3): the remainder of the periodic box without walls (the image term left out)."""
        out = np.empty((self.group.size, 3))
        for g, (_, S) in enumerate(self.spectra):
            out[self.group == g] = S.sum(axis=0)
        return out
