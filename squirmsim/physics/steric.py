"""Steric barrier of Dance, Climent & Maxey (model.md §4).

    F_ij = F_ref s_ij [ (R² - r²) / (R² - (a_i+a_j)²) ]⁴ x_ij / (a_i + a_j),   r < R = range (a_i + a_j)

with s_ij = min(a_i, a_j) / a_ref, a_ref the largest radius in the scene (scaling
"largest", the default): Delmotte's a_min/a_max for every pair that includes a largest
particle (squirmer-squirmer and squirmer-tracer in the paper), and, for two small
particles, a barrier that scales with their size as their drag does; the paper's 37.7 pN
between two 1 um tracers would relax a contact at 7e4/s, far beyond any explicit step.
Scaling "pair" reads a_min/a_max per pair, s_ij = min(a_i, a_j) / max(a_i, a_j): the
other reading of the paper's rule, which differs only for pairs of small particles (1
for two tracers, against 1/5); a_ref = 0 stands for it in the kernels. A pair closer than
overlap_stop (a_i + a_j) means the step or the barrier is wrong: `Overlap` is raised
naming the pair, and the caller keeps what it has written.

Between stress-free walls (a film of height Lz) each wall acts on a particle as its
mirror image would: the pair law with a_j = a_i at r = 2h, h the centre's distance to
the wall, so it acts below h = range a and stops the run below h = overlap_stop a. In
the kernels such a contact is a pair (i, j) with j = WALL_LOW (z = 0) or WALL_HIGH
(z = Lz); the image moves as the mirror of its particle.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import njit, prange

from ..fcm.neighbours import _min_image, pairs_within_radii

WALL_LOW, WALL_HIGH = -1, -2  # the partner index of a wall contact (z = 0, z = Lz)


class Overlap(RuntimeError):
    """j >= 0: a pair at r = ratio (a_i + a_j); j a wall (WALL_LOW, WALL_HIGH): particle i at
    h = ratio a_i from it."""

    def __init__(self, i, j, ratio):
        self.i, self.j, self.ratio = int(i), int(j), float(ratio)
        if self.j < 0:
            super().__init__(f"particle {i} is at h = {ratio:.3f} a from the wall z = {self.wall}")
        else:
            super().__init__(f"particles {i} and {j} overlap: r = {ratio:.3f} (a_i + a_j)")

    @property
    def wall(self) -> str:
        """'0' or 'Lz' for a wall contact, '' for a pair."""
        return {WALL_LOW: "0", WALL_HIGH: "Lz"}.get(self.j, "")


def default_strength(radii, swim_speeds, forces, viscosity, kT):
    """F_ref when the scene leaves it 'auto'.

    Delmotte's 4 · 6πηaU for swimmers; for passive scenes twice the largest external
    force (a pressed pair holds at q^4 = 1/2, well inside the stable range of the step
    that resolves the settling) or 40 kT/a_min (a barrier of 1.7 kT at contact: the integrated law is 0.042 F_ref a),
    whichever is largest.
    """
    radii = np.asarray(radii, float)
    cands = [
        4.0 * 6.0 * math.pi * viscosity * float(np.max(radii * swim_speeds, initial=0.0)),
        2.0 * float(np.max(np.linalg.norm(forces, axis=1), initial=0.0)) if len(forces) else 0.0,
        40.0 * kT / float(radii.min()) if kT > 0 else 0.0,
    ]
    f = max(cands)
    return f if f > 0 else 6.0 * math.pi * viscosity * float(radii.max())


@njit(cache=True, inline="always")
def _scale(a_i, a_j, a_ref):
    """s_ij: min(a_i, a_j) / a_ref, or min / max per pair where a_ref is 0 (scaling "pair")."""
    return min(a_i, a_j) / (a_ref if a_ref > 0.0 else max(a_i, a_j))


@njit(cache=True, inline="always")
def _partner(Y, radii, box, Lz, i, j, d):
    """(r², a_j): d = Y_i - Y_j, minimum image; for a wall j, Y_j is i's mirror image in it."""
    if j >= 0:
        r2 = 0.0
        for a in range(3):
            d[a] = _min_image(Y[i, a] - Y[j, a], box[a])
            r2 += d[a] * d[a]
        return r2, radii[j]
    d[0] = 0.0
    d[1] = 0.0
    d[2] = 2.0 * Y[i, 2] if j == WALL_LOW else 2.0 * (Y[i, 2] - Lz)
    return d[2] * d[2], radii[i]


@njit(cache=True, inline="always")
def _ratio(r2, d, j, s):
    """r / (a_i + a_j); for a wall h / a signed, negative once the centre has crossed it (the
    image law alone is even in h and would not see a crossing)."""
    if j >= 0:
        return math.sqrt(r2) / s
    return (d[2] if j == WALL_LOW else -d[2]) / s


@njit(cache=True)
def _barrier(Y, radii, box, Lz, I, J, fref, a_ref, rng_factor, F):
    worst = np.inf
    wi = -1
    wj = -1
    d = np.empty(3)
    for k in range(I.size):
        i = I[k]
        j = J[k]
        r2, aj = _partner(Y, radii, box, Lz, i, j, d)
        s = radii[i] + aj
        ratio = _ratio(r2, d, j, s)
        if ratio < worst:
            worst = ratio
            wi = i
            wj = j
        R = rng_factor * s
        if r2 >= R * R:
            continue
        scale = _scale(radii[i], aj, a_ref)
        q = (R * R - r2) / (R * R - s * s)
        mag = fref * scale * q * q * q * q / s
        for a in range(3):
            F[i, a] += mag * d[a]
            if j >= 0:
                F[j, a] -= mag * d[a]
    return worst, wi, wj


SCALINGS = ("largest", "pair")


def wall_pairs(Y, radii, Lz, factor, margin=0.0):
    """(I, J) of the wall contacts within reach, 2h < 2 factor a_i + margin (J = WALL_LOW or
    WALL_HIGH), h the centre's distance to the wall."""
    z = np.asarray(Y, float)[:, 2]
    reach = factor * radii + 0.5 * margin
    low = np.flatnonzero(z < reach)
    high = np.flatnonzero(Lz - z < reach)
    I = np.concatenate([low, high]).astype(np.int64)
    J = np.concatenate([np.full(low.size, WALL_LOW), np.full(high.size, WALL_HIGH)]).astype(np.int64)
    return I, J


class Barrier:
    """walls: the planes z = 0 and z = box[2] are stress-free walls (a film): the barrier
    acts at each as the particle's mirror image, and no pair is matched across them."""

    def __init__(self, radii, box, strength, range_factor=1.1, overlap_stop=0.7, scaling="largest", walls=False):
        self.radii = np.asarray(radii, float)
        box = np.asarray(box, float)
        self.walls = bool(walls)
        self.Lz = float(box[2]) if self.walls else 0.0
        # the pair search's box: between walls twice the height, so no minimum image crosses one
        self.box = box * np.array([1.0, 1.0, 2.0]) if self.walls else box
        self.strength = float(strength)
        self.range = float(range_factor)
        self.overlap_stop = float(overlap_stop)
        if scaling not in SCALINGS:
            raise ValueError(f"barrier scaling must be one of {', '.join(SCALINGS)}, not {scaling!r}")
        self.scaling = scaling
        self.a_ref = float(self.radii.max()) if scaling == "largest" else 0.0
        self.cutoff = self.range * 2.0 * float(self.radii.max())

    def forces(self, Y, out=None):
        """Barrier forces (N, 3); raises Overlap below the stop distance."""
        F = np.zeros((len(self.radii), 3)) if out is None else out
        I, J = self.candidates(np.ascontiguousarray(Y, float))
        worst, i, j = _barrier(Y, self.radii, self.box, self.Lz, I, J, self.strength, self.a_ref, self.range, F)
        if worst < self.overlap_stop:
            raise Overlap(i, j, worst)
        return F

    def candidates(self, Y, margin=0.0):
        """(I, J): the pairs within factor (a_i + a_j) + margin, then the wall contacts."""
        I, J = pairs_within_radii(Y, self.box, self.radii, self.range, margin)
        if not self.walls:
            return I, J
        Iw, Jw = wall_pairs(Y, self.radii, self.Lz, self.range, margin)
        return np.concatenate([I, Iw]), np.concatenate([J, Jw])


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
    k = strength * (min(a_i, a_j) / (a_ref if a_ref > 0 else max(a_i, a_j))) * (8.0 * s / (R * R - s * s) - 1.0 / s)
    mobility = (1.0 / a_i + 1.0 / a_j) / (6.0 * math.pi * viscosity)
    return k * mobility


# Explicit midpoint sub-steps are stable for h * rate < 2; a quarter of that keeps a contact's
# relaxation resolved (its error per sub-step ~ (h rate)^3 / 6 < 0.3 %).
SUBSTEP_RATE = 0.5
# A cluster of at least this many candidate pairs is sub-stepped in parallel over its pairs
# and particles, where the others run a cluster per thread (the serial loop beats the
# parallel one's overheads on the few pairs of a dilute suspension's clusters)
BIG_CLUSTER_PAIRS = 4096


@njit(cache=True)
def _pair_force(Y, radii, box, Lz, i, j, fref, a_ref, rng_factor, d):
    """Barrier force on i from j (the law above) into d (3,), and r / (a_i + a_j)."""
    r2, aj = _partner(Y, radii, box, Lz, i, j, d)
    s = radii[i] + aj
    R = rng_factor * s
    ratio = _ratio(r2, d, j, s)
    if r2 >= R * R:
        for a in range(3):
            d[a] = 0.0
        return ratio, 0.0
    scale = _scale(radii[i], aj, a_ref)
    q = (R * R - r2) / (R * R - s * s)
    mag = fref * scale * q * q * q * q / s
    # stiffness |dF/dr| (the derivative of mag * r): for the sub-step size
    stiff = abs(mag * (1.0 - 8.0 * r2 / (q * (R * R - s * s)))) if q > 0 else 0.0
    for a in range(3):
        d[a] *= mag
    return ratio, stiff


@njit(cache=True)
def _substep_forces(Y, radii, box, Lz, I, J, fref, a_ref, rng_factor, mob, F, kcontact, idx, d):
    """Barrier forces of the listed pairs on Y, and the largest relaxation rate among them;
    F is zeroed on `idx`, the particles of these pairs, first; d: (3,) scratch (a cluster's
    sub-steps are many and short: an allocation each cost more than its pairs)."""
    for p in idx:
        for a in range(3):
            F[p, a] = 0.0
    rate = 0.0
    worst = np.inf
    for k in range(I.size):
        i = I[k]
        j = J[k]
        ratio, stiff = _pair_force(Y, radii, box, Lz, i, j, fref, a_ref, rng_factor, d)
        worst = min(worst, ratio)
        for a in range(3):
            F[i, a] += d[a]
            if j >= 0:
                F[j, a] -= d[a]
        if ratio < rng_factor + 0.05:  # in range or about to be: at least the contact's rate
            stiff = max(stiff, kcontact[k])
        # a wall's image closes at twice the particle's speed: the pair rate with mob_j = mob_i
        rate = max(rate, stiff * (mob[i] + (mob[j] if j >= 0 else mob[i])))
    return rate, worst


@njit(cache=True)
def _entry_time(X, V, F, F0, mob, radii, box, Lz, I, J, rng_factor, d):
    """The earliest time at which a listed pair still beyond the stiffness band (r at or
    past (range + 0.05)(a_i + a_j), so rate 0 in `_substep_forces`) reaches the barrier's
    range at its present closing speed; inf if none closes. A sub-step no longer than this
    ends with such a pair at the range, where its contact rate sizes the next one: without
    it a fast pair got one sub-step of the whole dt, whose midpoint landed in the barrier."""
    t_min = np.inf
    for k in range(I.size):
        t_min = min(t_min, _pair_entry_time(X, V, F, F0, mob, radii, box, Lz, I[k], J[k], rng_factor, d))
    return t_min


@njit(cache=True, inline="always")
def _pair_entry_time(X, V, F, F0, mob, radii, box, Lz, i, j, rng_factor, d):
    """One pair's time to the barrier's range at its closing speed (`_entry_time`), or inf."""
    r2, aj = _partner(X, radii, box, Lz, i, j, d)
    s = radii[i] + aj
    r = math.sqrt(r2)
    if r < (rng_factor + 0.05) * s:
        return np.inf
    closing = 0.0
    for a in range(3):
        wi = V[i, a] + mob[i] * (F[i, a] - F0[i, a])
        if j >= 0:
            w = wi - (V[j, a] + mob[j] * (F[j, a] - F0[j, a]))
        else:  # the image moves as the mirror of its particle
            w = 2.0 * wi if a == 2 else 0.0
        closing -= w * d[a] / r
    if closing > 0.0:
        return (r - rng_factor * s) / closing
    return np.inf


@njit(cache=True, inline="always")
def _root(parent, a):
    while parent[a] != a:
        parent[a] = parent[parent[a]]
        a = parent[a]
    return a


@njit(cache=True)
def _clusters(N, I, J):
    """The listed pairs grouped into clusters, the connected components of the particles
    they couple: (pair order, pair starts, particles, particle starts), cluster q holding
    the pairs order[ps[q]:ps[q + 1]] and the particles parts[qs[q]:qs[q + 1]], both in a
    fixed order (of the lowest particle of each cluster, then of the list)."""
    parent = np.arange(N)
    for k in range(I.size):
        if J[k] >= 0:
            ra = _root(parent, I[k])
            rb = _root(parent, J[k])
            if ra != rb:
                parent[max(ra, rb)] = min(ra, rb)
    label = np.empty(I.size, np.int64)
    for k in range(I.size):
        label[k] = _root(parent, I[k])
    order = np.argsort(label, kind="mergesort")
    ps = [0]
    parts = []
    qs = [0]
    seen = np.full(N, -1, np.int64)
    q = 0
    for e in range(order.size):
        k = order[e]
        if e > 0 and label[k] != label[order[e - 1]]:
            ps.append(e)
            qs.append(len(parts))
            q += 1
        for p in (I[k], J[k]):
            if p >= 0 and seen[p] != q:
                seen[p] = q
                parts.append(p)
    ps.append(order.size)
    qs.append(len(parts))
    return order, np.array(ps, np.int64), np.array(parts, np.int64), np.array(qs, np.int64)


@njit(cache=True, parallel=True)
def _advance(
    Y, V, dt, F0, radii, box, Lz, I, J, fref, a_ref, rng_factor, mob, kcontact, max_substeps, threads, big_pairs
):
    """Y + ∫ [V + mob (F_b(Y(t)) - F0)] dt by explicit midpoint sub-steps sized by the stiffness.

    Only particles in a listed pair move by sub-steps; the rest move by dt V exactly. Each
    cluster of coupled pairs (`_clusters`) is sub-stepped at its own rate: no force of one
    reaches another, so a contact's sub-steps are not imposed on the free pairs elsewhere
    (with 12 550 tracers the ~5000 listed pairs all took the stiffest contact's ~30). The
    clusters run in parallel (`threads`: Numba's count, for the dealing below): each writes
    only its own particles' rows, so the bits do not depend on the threads. Returns (new
    positions, the most sub-steps a cluster took, smallest r / (a_i + a_j) met, the barrier
    forces averaged over the step (midpoint rule of the sub-steps)).

    A cluster of at least `big_pairs` pairs (a dense suspension's candidates percolate:
    125 500 tracers on a lattice are one cluster) is sub-stepped on its own, parallel over
    its pairs and particles (`_big_cluster_substeps`: the same bits as the serial loop).
    """
    N = Y.shape[0]
    out = Y + dt * V
    Fmean = np.zeros((N, 3))
    if I.size == 0:
        return out, 0, np.inf, Fmean
    order, ps, parts, qs = _clusters(N, I, J)
    Io = I[order]
    Jo = J[order]
    Ko = kcontact[order]
    X = Y.copy()
    Xm = Y.copy()
    F = np.zeros((N, 3))
    nq = ps.size - 1
    worst_q = np.empty(nq)
    n_q = np.empty(nq, np.int64)
    # the clusters come in the order of their lowest particle, so the first species'
    # first (the squirmers': the most pairs and sub-steps; with 12 550 tracers the first
    # half of the clusters held 60 % of the work): dealt round-robin, so that each
    # thread's equal chunk of the loop holds every threads-th cluster of the whole range
    dealt = np.argsort(np.arange(nq) % threads, kind="mergesort")
    big = np.zeros(nq, np.bool_)
    for q in range(nq):
        big[q] = ps[q + 1] - ps[q] >= big_pairs
    for q in range(nq):
        if big[q]:
            worst_q[q], n_q[q] = _big_cluster_substeps(
                X, Xm, F, Fmean, out, V, dt, F0, radii, box, Lz, fref, a_ref, rng_factor, mob, max_substeps,
                Io[ps[q] : ps[q + 1]], Jo[ps[q] : ps[q + 1]], Ko[ps[q] : ps[q + 1]], parts[qs[q] : qs[q + 1]],
            )  # fmt: skip
    for e in prange(nq):
        q = dealt[e]
        if big[q]:
            continue
        worst_q[q], n_q[q] = _cluster_substeps(
            X, Xm, F, Fmean, out, V, dt, F0, radii, box, Lz, fref, a_ref, rng_factor, mob, max_substeps,
            Io[ps[q] : ps[q + 1]], Jo[ps[q] : ps[q + 1]], Ko[ps[q] : ps[q + 1]], parts[qs[q] : qs[q + 1]],
        )  # fmt: skip
    return out, n_q.max(), worst_q.min(), Fmean


@njit(cache=True)
def _cluster_substeps(
    X, Xm, F, Fmean, out, V, dt, F0, radii, box, Lz, fref, a_ref, rng_factor, mob, max_substeps, Iq, Jq, Kq, idx
):
    """One cluster's sub-steps over dt (`_advance`): its particles' rows of X, Xm, F, Fmean
    and out, and nothing else, are written. Returns (smallest ratio met, sub-steps taken)."""
    d = np.empty(3)
    worst = np.inf
    t = 0.0
    n = 0
    while t < dt and n < max_substeps:
        rate, w = _substep_forces(X, radii, box, Lz, Iq, Jq, fref, a_ref, rng_factor, mob, F, Kq, idx, d)
        worst = min(worst, w)
        h = dt - t
        if rate * h > SUBSTEP_RATE:
            h = SUBSTEP_RATE / rate
            if t + h > dt:
                h = dt - t
        h = min(h, _entry_time(X, V, F, F0, mob, radii, box, Lz, Iq, Jq, rng_factor, d))
        for p in idx:
            for a in range(3):
                Xm[p, a] = X[p, a] + 0.5 * h * (V[p, a] + mob[p] * (F[p, a] - F0[p, a]))
        _, w = _substep_forces(Xm, radii, box, Lz, Iq, Jq, fref, a_ref, rng_factor, mob, F, Kq, idx, d)
        worst = min(worst, w)
        for p in idx:
            for a in range(3):
                X[p, a] += h * (V[p, a] + mob[p] * (F[p, a] - F0[p, a]))
                Fmean[p, a] += (h / dt) * F[p, a]
        t += h
        n += 1
    for p in idx:
        for a in range(3):
            out[p, a] = X[p, a]
    _, w = _substep_forces(X, radii, box, Lz, Iq, Jq, fref, a_ref, rng_factor, mob, F, Kq, idx, d)
    return min(worst, w), n


@njit(cache=True, parallel=True)
def _big_cluster_forces(Y, radii, box, Lz, I, J, fref, a_ref, rng_factor, mob, kcontact, Fp, ratio, rate):
    """Each pair's barrier force on its first particle (Fp), r / (a_i + a_j) and relaxation
    rate, as `_substep_forces` computes them, parallel over the pairs."""
    n = I.size
    chunks = (n + 1023) // 1024
    for ch in prange(chunks):
        d = np.empty(3)  # scratch once a chunk
        for k in range(ch * 1024, min(n, (ch + 1) * 1024)):
            i = I[k]
            j = J[k]
            ratio[k], stiff = _pair_force(Y, radii, box, Lz, i, j, fref, a_ref, rng_factor, d)
            for a in range(3):
                Fp[k, a] = d[a]
            if ratio[k] < rng_factor + 0.05:
                stiff = max(stiff, kcontact[k])
            rate[k] = stiff * (mob[i] + (mob[j] if j >= 0 else mob[i]))


@njit(cache=True, parallel=True)
def _sum_pair_forces(idx, inc_start, inc_pair, inc_sign, Fp, F):
    """F on each particle of idx: its pairs' forces in the pairs' order, as the serial loop
    adds them (+ on a pair's first particle, - on its second), so the same bits."""
    for e in prange(idx.size):
        p = idx[e]
        f0 = 0.0
        f1 = 0.0
        f2 = 0.0
        for t in range(inc_start[e], inc_start[e + 1]):
            k = inc_pair[t]
            if inc_sign[t] > 0:
                f0 += Fp[k, 0]
                f1 += Fp[k, 1]
                f2 += Fp[k, 2]
            else:
                f0 -= Fp[k, 0]
                f1 -= Fp[k, 1]
                f2 -= Fp[k, 2]
        F[p, 0] = f0
        F[p, 1] = f1
        F[p, 2] = f2


@njit(cache=True, parallel=True)
def _entry_times(X, V, F, F0, mob, radii, box, Lz, I, J, rng_factor, t):
    """`_entry_time` pair by pair (inf where the pair is in the band or opening), in parallel."""
    n = I.size
    chunks = (n + 1023) // 1024
    for ch in prange(chunks):
        d = np.empty(3)
        for k in range(ch * 1024, min(n, (ch + 1) * 1024)):
            t[k] = _pair_entry_time(X, V, F, F0, mob, radii, box, Lz, I[k], J[k], rng_factor, d)


@njit(cache=True, parallel=True)
def _move(idx, X, Y, V, F, F0, mob, h, Fmean, dt, mean):
    """Y[p] = X[p] + h (V + mob (F - F0)) on the particles idx; Fmean += (h / dt) F if mean."""
    for e in prange(idx.size):
        p = idx[e]
        for a in range(3):
            Y[p, a] = X[p, a] + h * (V[p, a] + mob[p] * (F[p, a] - F0[p, a]))
            if mean:
                Fmean[p, a] += (h / dt) * F[p, a]


@njit(cache=True)
def _big_cluster_substeps(
    X, Xm, F, Fmean, out, V, dt, F0, radii, box, Lz, fref, a_ref, rng_factor, mob, max_substeps, Iq, Jq, Kq, idx
):
    """`_cluster_substeps` of one large cluster, parallel over its pairs and particles. Each
    particle's force is the sum of its pairs' in the serial loop's order, and the rate, the
    smallest ratio and the entry time are a max or min of the same numbers: the same bits."""
    N = X.shape[0]
    loc = np.full(N, -1, np.int64)
    for e in range(idx.size):
        loc[idx[e]] = e
    inc_start = np.zeros(idx.size + 1, np.int64)
    for k in range(Iq.size):
        inc_start[loc[Iq[k]] + 1] += 1
        if Jq[k] >= 0:
            inc_start[loc[Jq[k]] + 1] += 1
    for e in range(idx.size):
        inc_start[e + 1] += inc_start[e]
    fill = inc_start[:-1].copy()
    inc_pair = np.empty(inc_start[-1], np.int64)
    inc_sign = np.empty(inc_start[-1], np.int64)
    for k in range(Iq.size):  # in the pairs' order: each particle's pairs ascending
        e = loc[Iq[k]]
        inc_pair[fill[e]] = k
        inc_sign[fill[e]] = 1
        fill[e] += 1
        if Jq[k] >= 0:
            e = loc[Jq[k]]
            inc_pair[fill[e]] = k
            inc_sign[fill[e]] = -1
            fill[e] += 1
    Fp = np.empty((Iq.size, 3))
    ratio = np.empty(Iq.size)
    rate_k = np.empty(Iq.size)
    t_k = np.empty(Iq.size)
    worst = np.inf
    t = 0.0
    n = 0
    while t < dt and n < max_substeps:
        _big_cluster_forces(X, radii, box, Lz, Iq, Jq, fref, a_ref, rng_factor, mob, Kq, Fp, ratio, rate_k)
        _sum_pair_forces(idx, inc_start, inc_pair, inc_sign, Fp, F)
        rate = max(0.0, rate_k.max())
        worst = min(worst, ratio.min())
        h = dt - t
        if rate * h > SUBSTEP_RATE:
            h = SUBSTEP_RATE / rate
            if t + h > dt:
                h = dt - t
        _entry_times(X, V, F, F0, mob, radii, box, Lz, Iq, Jq, rng_factor, t_k)
        h = min(h, t_k.min())
        _move(idx, X, Xm, V, F, F0, mob, 0.5 * h, Fmean, dt, False)
        _big_cluster_forces(Xm, radii, box, Lz, Iq, Jq, fref, a_ref, rng_factor, mob, Kq, Fp, ratio, rate_k)
        _sum_pair_forces(idx, inc_start, inc_pair, inc_sign, Fp, F)
        worst = min(worst, ratio.min())
        _move(idx, X, X, V, F, F0, mob, h, Fmean, dt, True)
        t += h
        n += 1
    for p in idx:
        for a in range(3):
            out[p, a] = X[p, a]
    _big_cluster_forces(X, radii, box, Lz, Iq, Jq, fref, a_ref, rng_factor, mob, Kq, Fp, ratio, rate_k)
    _sum_pair_forces(idx, inc_start, inc_pair, inc_sign, Fp, F)
    return min(worst, ratio.min()), n


def _contact_stiffness(radii, I, J, strength, a_ref, range_factor):
    aj = radii[np.where(J >= 0, J, I)]  # a wall's partner: the particle's image
    s = radii[I] + aj
    R = range_factor * s
    ref = a_ref if a_ref > 0 else np.maximum(radii[I], aj)
    return strength * (np.minimum(radii[I], aj) / ref) * (8.0 * s / (R * R - s * s) - 1.0 / s)


class ContactSubsteps:
    """The barrier integrated stably at any time step (the time step is set by accuracy).

    A step moves every particle by dt V, V from the full solve with the barrier forces F0
    at the evaluation point; pairs within reach of the barrier instead follow
        dY_i/dt = V_i + mu_i (F_b(Y(t)) - F0)_i,   mu_i = 1 / (6 pi eta a_i)
    over the step, by explicit midpoint sub-steps of at most SUBSTEP_RATE / rate, rate
    the largest relaxation rate |dF/dr| (mu_i + mu_j) of those pairs (the contact's for
    any pair in range). Self-mobilities only: the barrier's own far field is in V at F0;
    its change within a step moves the pair by the self-mobilities (which overestimate
    the pair's relative mobility by the FCM mutual term, < 25 % at contact: a slightly
    stiffer, still stable, relaxation). Explicit barriers need dt * rate < 2; this needs
    nothing of dt (tests/test_barrier.py).
    """

    def __init__(self, barrier: Barrier, viscosity: float, max_substeps: int = 100000, big_cluster_pairs=None):
        self.barrier = barrier
        # clusters of this many pairs sub-step in parallel over their pairs (`_advance`)
        self.big_cluster_pairs = BIG_CLUSTER_PAIRS if big_cluster_pairs is None else int(big_cluster_pairs)
        self.eta = float(viscosity)
        self.mob = 1.0 / (6.0 * math.pi * float(viscosity) * barrier.radii)
        self.max_substeps = int(max_substeps)
        self.substeps = 0  # of the last advance
        self.mean_force = None  # barrier forces averaged over the last advance's step

    def advance(self, Y, V, dt, F0):
        """(new positions, the velocity that moved them); raises Overlap below the stop distance."""
        b = self.barrier
        Y = np.ascontiguousarray(Y, float)
        V = np.ascontiguousarray(V, float)
        vmax = float(np.abs(V).max(initial=0.0))
        # every pair that can come within the barrier's range during the step
        I, J = b.candidates(Y, 2.0 * vmax * dt + 0.05 * b.radii.min())
        k = _contact_stiffness(b.radii, I, J, b.strength, b.a_ref, b.range)
        out, n, worst, self.mean_force = _advance(
            Y,
            V,
            float(dt),
            np.ascontiguousarray(F0, float),
            b.radii,
            b.box,
            b.Lz,
            I,
            J,
            b.strength,
            b.a_ref,
            b.range,
            self.mob,
            k,
            self.max_substeps,
            numba.get_num_threads(),
            self.big_cluster_pairs,
        )
        self.substeps = int(n)
        if worst < b.overlap_stop:
            i, j = _worst_pair(out, b.radii, b.box, b.Lz, I, J)
            raise Overlap(i, j, worst)
        moved = V
        if I.size:
            moved = V.copy()
            idx = np.union1d(I, J[J >= 0])
            moved[idx] = (out[idx] - Y[idx]) / dt
        return out, moved


@njit(cache=True)
def _worst_pair(Y, radii, box, Lz, I, J):
    """The listed pair (or wall contact) of least r / (a_i + a_j)."""
    worst = np.inf
    wi = 0
    wj = 0
    d = np.empty(3)
    for k in range(I.size):
        r2, aj = _partner(Y, radii, box, Lz, I[k], J[k], d)
        ratio = _ratio(r2, d, J[k], radii[I[k]] + aj)
        if ratio < worst:
            worst, wi, wj = ratio, I[k], J[k]
    return wi, wj


def stability_line(pairs, barrier: Barrier, viscosity: float, dt: float, per_time: str = "/time") -> str:
    """`validate`'s line on the barrier's stiffness: the stiffest pair of species at contact
    and the sub-steps it takes a step (the barrier is sub-stepped, so any dt is stable).

    pairs: (name, radius, name, radius) of the species pairs that can meet; per_time: the
    rate's unit ("/s" when the scene states its units).
    """
    worst = None
    for na, ra, nb, rb in pairs:
        rate = contact_relaxation_rate(ra, rb, barrier.a_ref, barrier.strength, barrier.range, viscosity)
        if worst is None or rate > worst[0]:
            worst = (rate, na, nb)
    if worst is None:
        return "  stability     no pairs"
    rate, a, b = worst
    z = rate * dt
    n = max(1, math.ceil(z / SUBSTEP_RATE))
    return (
        f"  stability     {a}-{b} contact relaxes at {rate:.4g}{per_time}: dt*rate = {z:.2f}; the barrier is "
        f"sub-stepped ({n} sub-step{'s' if n > 1 else ''} a step at contact): stable at this dt"
    )
