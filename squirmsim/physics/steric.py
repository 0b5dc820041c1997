"""Steric barrier of Dance, Climent & Maxey (model.md §4).

    F_ij = F_ref s_ij [ (R² - r²) / (R² - (a_i+a_j)²) ]⁴ x_ij / (a_i + a_j),   r < R = range (a_i + a_j)

with s_ij = min(a_i, a_j) / a_ref, a_ref the largest radius in the scene: Delmotte's
a_min/a_max for every pair that includes a largest particle (squirmer-squirmer and
squirmer-tracer in the paper), and, for two small particles, a barrier that scales
with their size as their drag does; the paper's 37.7 pN between two 1 um tracers would
relax a contact at 7e4/s, far beyond any explicit step. A pair closer than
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

    Delmotte's 4 · 6πηaU for swimmers; for passive scenes twice the largest external
    force (a pressed pair holds at q^4 = 1/2, well inside the stable range of the step
    that resolves the settling) or 40 kT/a_min (a barrier of 1.7 kT at contact: the integrated law is 0.042 F_ref a),
    whichever is largest.
    """
    radii = np.asarray(radii, float)
    cands = [4.0 * 6.0 * math.pi * viscosity * float(np.max(radii * swim_speeds, initial=0.0)),
             2.0 * float(np.max(np.linalg.norm(forces, axis=1), initial=0.0)) if len(forces) else 0.0,
             40.0 * kT / float(radii.min()) if kT > 0 else 0.0]
    f = max(cands)
    return f if f > 0 else 6.0 * math.pi * viscosity * float(radii.max())


@njit(cache=True)
def _barrier(Y, radii, box, I, J, fref, a_ref, rng_factor, F):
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
        scale = min(radii[i], radii[j]) / a_ref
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
        self.a_ref = float(self.radii.max())
        self.cutoff = self.range * 2.0 * self.a_ref

    def forces(self, Y, out=None):
        """Barrier forces (N, 3); raises Overlap below the stop distance."""
        F = np.zeros((len(self.radii), 3)) if out is None else out
        I, J = pairs_within(np.ascontiguousarray(Y, float), self.box, self.cutoff)
        worst, i, j = _barrier(Y, self.radii, self.box, I, J, self.strength, self.a_ref, self.range, F)
        if worst < self.overlap_stop:
            raise Overlap(i, j, worst)
        return F


def contact_relaxation_rate(a_i, a_j, a_ref, strength, range_factor, viscosity):
    """Rate (1/time) at which the barrier restores a pair at contact, r = a_i + a_j.

    dF/dr there is F_ref s_ij (8 s/(R^2 - s^2) - 1/s) (differentiating the law above at q = 1),
    and the separation relaxes with the sum of the two Stokes mobilities. Explicit midpoint
    schemes (midpoint, drifter-corrector) are stable for dt * rate < 2, Euler likewise. It is
    the worst case: a pair rarely reaches contact (the barrier there is tens of kT), and
    the stiffness falls as q^3 towards the edge of the range.
    """
    s = a_i + a_j
    R = range_factor * s
    k = strength * (min(a_i, a_j) / a_ref) * (8.0 * s / (R * R - s * s) - 1.0 / s)
    mobility = (1.0 / a_i + 1.0 / a_j) / (6.0 * math.pi * viscosity)
    return k * mobility
