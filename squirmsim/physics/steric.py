"""Steric barrier of Dance, Climent & Maxey (model.md §4).

    F_ij = F_ref s_ij [ (R² - r²) / (R² - (a_i+a_j)²) ]⁴ x_ij / (a_i + a_j),   r < R = range (a_i + a_j)

with s_ij = a_min/a_max for unequal pairs (Delmotte's scaling). A pair closer than
overlap_stop (a_i + a_j) means the step or the barrier is wrong: `Overlap` is raised
naming the pair, and the caller keeps what it has written.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .neighbours import _min_image, pairs_within


class Overlap(RuntimeError):
    def __init__(self, i, j, ratio):
        self.i, self.j, self.ratio = int(i), int(j), float(ratio)
        super().__init__(f"particles {i} and {j} overlap: r = {ratio:.3f} (a_i + a_j)")


def default_strength(radii, swim_speeds, forces, viscosity, kT):
    """F_ref when the scene leaves it 'auto'.

    Delmotte's 4 · 6πηaU for swimmers; for passive scenes four times the largest external
    force or 40 kT/a_min (a barrier of 4 kT over its 10 % range), whichever is largest.
    """
    radii = np.asarray(radii, float)
    cands = [4.0 * 6.0 * math.pi * viscosity * float(np.max(radii * swim_speeds, initial=0.0)),
             4.0 * float(np.max(np.linalg.norm(forces, axis=1), initial=0.0)) if len(forces) else 0.0,
             40.0 * kT / float(radii.min()) if kT > 0 else 0.0]
    f = max(cands)
    return f if f > 0 else 6.0 * math.pi * viscosity * float(radii.max())


@njit(cache=True)
def _barrier(Y, radii, box, I, J, fref, rng_factor, F):
    worst = np.inf
    wi = -1
    wj = -1
    for k in range(I.size):
        i = I[k]
        j = J[k]
        d = np.empty(3)
        r2 = 0.0
        for a in range(3):
            d[a] = _min_image(Y[i, a] - Y[j, a], box[a])
            r2 += d[a] * d[a]
        s = radii[i] + radii[j]
        r = math.sqrt(r2)
        if r / s < worst:
            worst = r / s
            wi = i
            wj = j
        R = rng_factor * s
        if r2 >= R * R:
            continue
        scale = min(radii[i], radii[j]) / max(radii[i], radii[j])
        q = (R * R - r2) / (R * R - s * s)
        mag = fref * scale * q * q * q * q / s
        for a in range(3):
            F[i, a] += mag * d[a]
            F[j, a] -= mag * d[a]
    return worst, wi, wj


class Barrier:
    def __init__(self, radii, box, strength, range_factor=1.1, overlap_stop=0.7):
        self.radii = np.asarray(radii, float)
        self.box = np.asarray(box, float)
        self.strength = float(strength)
        self.range = float(range_factor)
        self.overlap_stop = float(overlap_stop)
        self.cutoff = self.range * 2.0 * float(self.radii.max())

    def forces(self, Y, out=None):
        """Barrier forces (N, 3); raises Overlap below the stop distance."""
        F = np.zeros((len(self.radii), 3)) if out is None else out
        I, J = pairs_within(np.ascontiguousarray(Y, float), self.box, self.cutoff)
        worst, i, j = _barrier(Y, self.radii, self.box, I, J, self.strength, self.range, F)
        if worst < self.overlap_stop:
            raise Overlap(i, j, worst)
        return F
