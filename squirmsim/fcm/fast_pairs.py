"""Short-range pair corrections of the fast method: a small particle's force, exactly.

The fast grid spreads the force F_i of a small particle (true width σ_i) with a
resolved width Σ plus a potential dipole, Fourier factor ĝ_Σ(k) (1 + c_i k²) with
c_i = (Σ² - σ_i²)/2, which equals ĝ_i(k) to O(k²). FCM's pair mobility depends on the
two widths only through w² = σ_i² + σ_j², so the velocity the grid misses at a target j
(averaged with its own width σ_j) is

    C(x) F_i,   C = M(x; w₁) - M(x; w₂) + c_i ∇²M(x; w₂),
    w₁² = σ_i² + σ_j² (true),  w₂² = Σ² + σ_j² (what the grid did),

with M(x; w) the unbounded FCM pair mobility of combined width w and
∇²M = -(1/η) [g_w I + ∇∇ψ_w], g_w the Gaussian of variance w², ψ_w = erf(r/√2w)/(4πr).
Its spectrum is O(k²) at k → 0 (the dipole cancels the O(1) part), so C decays like a
Gaussian and its periodic image sum is the k ≠ 0 lattice sum: a cut-off below L/2 with
the minimum image is exact to the cut-off's tolerance. The self term is C(0).
Strain and rotation of a target averaged with Θ_j are the gradient of the same C with
σ_j = σ_Θ,j (central differences of the closed form: error ~1e-9 relative).
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
from numba import njit, prange

from .neighbours import _adjacent, _counting_sort, _min_image, cell_counts, neighbours_of

_SQ2 = math.sqrt(2.0)
_SQPI = math.sqrt(math.pi)


@njit(cache=True)
def mobility_coefficients(r, w, eta):
    """A(r), B(r) of the unbounded FCM pair mobility M(x; w) = A I + B x xᵀ (combined width w, r > 0)."""
    z = r / (_SQ2 * w)
    e = math.erf(z)
    g = math.exp(-0.5 * r * r / (w * w))
    w2r2 = w * w / (r * r)
    A = ((1.0 + w2r2) * e - (_SQ2 * w / (r * _SQPI)) * g) / (8.0 * math.pi * eta * r)
    B = ((1.0 - 3.0 * w2r2) * e + (3.0 * _SQ2 * w / (r * _SQPI)) * g) / (8.0 * math.pi * eta * r**3)
    return A, B


@njit(cache=True)
def _add_mobility(x0, x1, x2, r, w, eta, s, C):
    """C += s M(x; w) (unbounded FCM pair mobility of combined width w, r > 0)."""
    A, B = mobility_coefficients(r, w, eta)
    x = (x0, x1, x2)
    for i in range(3):
        C[i, i] += s * A
        for j in range(3):
            C[i, j] += s * B * x[i] * x[j]


@njit(cache=True)
def _add_laplacian(x0, x1, x2, r, w, eta, s, C):
    """C += s ∇²M(x; w) = -(s/η) [g_w I + ψ'' x̂x̂ + (ψ'/r)(I - x̂x̂)]."""
    q = math.exp(-0.5 * r * r / (w * w))
    gw = q / (2.0 * math.pi * w * w) ** 1.5
    E = math.erf(r / (_SQ2 * w))
    E1 = math.sqrt(2.0 / math.pi) / w * q
    E2 = -(r / (w * w)) * E1
    f = 1.0 / (4.0 * math.pi)
    d1 = f * (E1 / r - E / (r * r))
    d2 = f * (E2 / r - 2.0 * E1 / (r * r) + 2.0 * E / r**3)
    x = (x0 / r, x1 / r, x2 / r)
    for i in range(3):
        C[i, i] += -(s / eta) * (gw + d1 / r)
        for j in range(3):
            C[i, j] += -(s / eta) * (d2 - d1 / r) * x[i] * x[j]


@njit(cache=True)
def _a0(w, eta):
    return 1.0 / (3.0 * math.sqrt(2.0 * math.pi) * math.pi * eta * w)


@njit(cache=True)
def correction(x0, x1, x2, w1, w2, c, eta, C):
    """C = M(x; w1) - M(x; w2) + c ∇²M(x; w2), its r -> 0 limit at coincident points."""
    for i in range(3):
        for j in range(3):
            C[i, j] = 0.0
    r = math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
    if r < 1e-6 * w2:
        d = _a0(w1, eta) - _a0(w2, eta) - (2.0 * c / (3.0 * eta)) / (2.0 * math.pi * w2 * w2) ** 1.5
        for i in range(3):
            C[i, i] = d
        return
    _add_mobility(x0, x1, x2, r, w1, eta, 1.0, C)
    _add_mobility(x0, x1, x2, r, w2, eta, -1.0, C)
    _add_laplacian(x0, x1, x2, r, w2, eta, c, C)


@njit(cache=True)
def correction_norm(r, w1, w2, c, eta):
    """Largest |entry| of C at distance r (C = a I + b x xᵀ: eigenvalues a and a + b r²)."""
    C = np.zeros((3, 3))
    correction(r, 0.0, 0.0, w1, w2, c, eta, C)
    return max(abs(C[0, 0]), abs(C[1, 1]))


def cutoff(w1, w2, c, eta, eps, r_max):
    """Smallest r_c with |C(r)| <= eps/(8πηr) and |C(r)| w2/r <= eps/(8πηr) (gradients) beyond it.

    Relative to the Stokeslet at r, the exact pair mobility's own scale there, so the
    neglected tail is below eps of the pair interaction at every distance.
    """
    rs = np.arange(0.05 * w2, r_max, 0.02 * w2)
    last = 0.0
    for r in rs:
        n = correction_norm(r, w1, w2, c, eta) * 8.0 * math.pi * eta * r
        if n * max(1.0, r / w2) > eps:
            last = r
    return float(last + 0.02 * w2)


# The kernels below take every array as an argument (Numba compiles no closures over
# them, and a struct of arrays would cost a jitclass): the sources' forces and widths, the
# targets' widths and the outputs travel as one tuple, `terms` (pair_corrections), which
# only the closed form (a call of its own, rare) reads; each kernel unpacks what a
# tabulated pair needs. An inline="always" helper handed `terms` made every pair ~5x dearer
# than the table's arithmetic (Numba's inlining copies the tuple's arrays, with their
# reference counts, at each pair: benchmarks/results/pair_search.txt), hence the few lines
# of dispatch each kernel repeats rather than one helper.
@njit(cache=True, inline="always")
def _images(Y, box, offsets, rc2, j, i, X):
    """How many images of source i lie within target j's cut-off (rc2: its square), their
    separations x_j - x_image in X[:n]: the minimum image and, where the cut-off exceeds
    half an edge (a thin film's doubled box), those one period further (`offsets`, the
    minimum image first)."""
    m0 = _min_image(Y[j, 0] - Y[i, 0], box[0])
    m1 = _min_image(Y[j, 1] - Y[i, 1], box[1])
    m2 = _min_image(Y[j, 2] - Y[i, 2], box[2])
    n = 0
    for o in range(offsets.shape[0]):
        x0 = m0 + offsets[o, 0]
        x1 = m1 + offsets[o, 1]
        x2 = m2 + offsets[o, 2]
        if x0 * x0 + x1 * x1 + x2 * x2 < rc2[j]:
            X[n, 0] = x0
            X[n, 1] = x1
            X[n, 2] = x2
            n += 1
    return n


@njit(cache=True)
def _add_closed_form(x0, x1, x2, q, j, self_term, terms, C, Cp, Cm):
    """The correction of one image of source q at separation x from target j from its closed
    form, with j's strain-rotation moments where needM[j] (a self term: the velocity only)."""
    F, sig_src, c_src, sig2_grid, sigD, sigT, needM, eta, V, M, tables, tabulated = terms
    si2 = sig_src[q] ** 2
    w1 = math.sqrt(si2 + sigD[j] ** 2)
    w2 = math.sqrt(sig2_grid + sigD[j] ** 2)
    correction(x0, x1, x2, w1, w2, c_src[q], eta, C)
    for a in range(3):
        V[j, a] += C[a, 0] * F[q, 0] + C[a, 1] * F[q, 1] + C[a, 2] * F[q, 2]
    if needM[j] and not self_term:
        w1 = math.sqrt(si2 + sigT[j] ** 2)
        w2 = math.sqrt(sig2_grid + sigT[j] ** 2)
        h = 1e-4 * w2
        for k in range(3):
            e0 = h if k == 0 else 0.0
            e1 = h if k == 1 else 0.0
            e2 = h if k == 2 else 0.0
            correction(x0 + e0, x1 + e1, x2 + e2, w1, w2, c_src[q], eta, Cp)
            correction(x0 - e0, x1 - e1, x2 - e2, w1, w2, c_src[q], eta, Cm)
            for a in range(3):
                M[j, a, k] += (
                    (Cp[a, 0] - Cm[a, 0]) * F[q, 0] + (Cp[a, 1] - Cm[a, 1]) * F[q, 1] + (Cp[a, 2] - Cm[a, 2]) * F[q, 2]
                ) / (2.0 * h)


@njit(cache=True, inline="always")
def _within(Y, box, j, i, rc2):
    """Target j closer to source i than j's own cut-off (minimum image; rc2 its square):
    the searches' cheap test over every candidate, before the few within take their images."""
    x0 = _min_image(Y[j, 0] - Y[i, 0], box[0])
    x1 = _min_image(Y[j, 1] - Y[i, 1], box[1])
    x2 = _min_image(Y[j, 2] - Y[i, 2], box[2])
    return x0 * x0 + x1 * x1 + x2 * x2 < rc2[j]


@njit(cache=True)
def _listed_corrections(Y, box, offsets, rc2, src, start, J, self_terms, terms):
    """The corrections from each forced small particle src[q] to its listed neighbours
    J[start[q]:start[q + 1]] (fcm.neighbours.neighbours_of) within their own cut-off
    (rc2: its square per target), self term first, in the list's order whatever the thread
    count; self_terms: add each source's own term too (once, with its first list). The
    velocity of a target that asks no moments comes from the radial tables (`_tables`)."""
    F, _, _, _, _, _, needM, _, V, _, tables, tabulated = terms
    C, Cp, Cm = np.zeros((3, 3)), np.zeros((3, 3)), np.zeros((3, 3))
    X = np.empty((offsets.shape[0], 3))
    for q in range(src.size):
        i = src[q]
        if self_terms:
            _add_closed_form(0.0, 0.0, 0.0, q, i, True, terms, C, Cp, Cm)
        for k in range(start[q], start[q + 1]):
            j = J[k]
            for o in range(_images(Y, box, offsets, rc2, j, i, X)):
                if tabulated and not needM[j]:
                    _add_tabulated(X[o, 0], X[o, 1], X[o, 2], q, j, F, V, tables)
                else:
                    _add_closed_form(X[o, 0], X[o, 1], X[o, 2], q, j, False, terms, C, Cp, Cm)


@njit(cache=True)
def _source_corrections(Y, box, offsets, rc2, src, terms):
    """The corrections from each forced small particle to every target within its cut-off
    (rc2: its square per target), found by a direct search over the targets (few sources:
    cheaper than a cell list of everyone)."""
    F, _, _, _, _, _, needM, _, V, _, tables, tabulated = terms
    C, Cp, Cm = np.zeros((3, 3)), np.zeros((3, 3)), np.zeros((3, 3))
    X = np.empty((offsets.shape[0], 3))
    for q in range(src.size):
        i = src[q]
        _add_closed_form(0.0, 0.0, 0.0, q, i, True, terms, C, Cp, Cm)
        for j in range(Y.shape[0]):
            if j == i or not _within(Y, box, j, i, rc2):
                continue
            for o in range(_images(Y, box, offsets, rc2, j, i, X)):
                if tabulated and not needM[j]:
                    _add_tabulated(X[o, 0], X[o, 1], X[o, 2], q, j, F, V, tables)
                else:
                    _add_closed_form(X[o, 0], X[o, 1], X[o, 2], q, j, False, terms, C, Cp, Cm)


@njit(cache=True, parallel=True)
def _gathered_corrections(Y, box, offsets, rc2, src, targets, torder, tstart, sorder, sstart, nc, self_terms, terms):
    """The corrections to the targets of one class from the forced small particles src[q]
    within each target's cut-off: cell by cell (edge >= the class's cut-off), the sources
    of the 27 cells around a cell gathered once, then every target of the cell summing
    them (targets[torder[tstart[c]:tstart[c + 1]]] and src[sorder[sstart[c]:sstart[c + 1]]]
    in cell c: neighbours._counting_sort). Each target's sum is its own, so the cells go
    in parallel without a race, in an order fixed by the positions alone (the 27 cells in
    turn, q ascending within one) whatever the thread count; the sources' scatter it
    replaced was serial. self_terms: each source's own term first (once, in the first
    class)."""
    if self_terms:
        S, Sp, Sm = np.zeros((3, 3)), np.zeros((3, 3)), np.zeros((3, 3))
        for q in range(src.size):
            _add_closed_form(0.0, 0.0, 0.0, q, src[q], True, terms, S, Sp, Sm)
    # a parallel loop takes arrays and scalars, not tuples: unpacked here, packed in each block
    F, sig_src, c_src, sig2_grid, sigD, sigT, needM, eta, V, M, tables, tabulated = terms
    t0, t1, t2, t3, t4 = tables
    ncell = nc[0] * nc[1] * nc[2]
    most = 0
    for c in range(ncell):
        most = max(most, sstart[c + 1] - sstart[c])
    blocks = min(ncell, 1024)  # scratch once a block, not once a cell
    for b in prange(blocks):
        tabs = (t0, t1, t2, t3, t4)
        block_terms = (F, sig_src, c_src, sig2_grid, sigD, sigT, needM, eta, V, M, tabs, tabulated)
        C, Cp, Cm = np.zeros((3, 3)), np.zeros((3, 3)), np.zeros((3, 3))
        X = np.empty((offsets.shape[0], 3))
        near = np.empty(27 * most, np.int64)
        for c in range(b * ncell // blocks, (b + 1) * ncell // blocks):
            if tstart[c] == tstart[c + 1]:
                continue
            n = 0
            for ox in range(-1, 2):
                for oy in range(-1, 2):
                    for oz in range(-1, 2):
                        cc = _adjacent(c, ox, oy, oz, nc)
                        for k in range(sstart[cc], sstart[cc + 1]):
                            near[n] = sorder[k]
                            n += 1
            for t in range(tstart[c], tstart[c + 1]):
                j = targets[torder[t]]
                for m in range(n):
                    q = near[m]
                    i = src[q]
                    if i == j or not _within(Y, box, j, i, rc2):
                        continue
                    for o in range(_images(Y, box, offsets, rc2, j, i, X)):
                        if tabulated and not needM[j]:
                            _add_tabulated(X[o, 0], X[o, 1], X[o, 2], q, j, F, V, tabs)
                        else:
                            _add_closed_form(X[o, 0], X[o, 1], X[o, 2], q, j, False, block_terms, C, Cp, Cm)


def image_offsets(box, rc):
    """(K, 3) shifts from a minimum-image separation to the images a cut-off rc may reach:
    (0, 0, 0) first, then ±L along every edge shorter than 2 rc (rc < L: no further image
    is within rc of a minimum image, |d| <= L/2)."""
    box = np.asarray(box, float)
    if rc >= box.min():
        raise ValueError(f"pair cut-off {rc:.4g} must be below the shortest edge {box.min():g}")
    axes = [(0.0, -b, b) if b < 2.0 * rc else (0.0,) for b in box]
    out = [(a, b, c) for a in axes[0] for b in axes[1] for c in axes[2]]
    return np.ascontiguousarray(out, float)


# The radial tables: C(x) = a(r) I + b(r) x̂x̂ (b = C_xx - C_yy along x̂ = e_x) on nodes r = n dr,
# dr = w1/TABLE_NODES_PER_WIDTH of the narrowest combined width, read by four-point
# Lagrange interpolation (error ~ (dr/w1)^4 / 100 ~ 1e-11 of the pair term: tested to 1e-9).
TABLE_NODES_PER_WIDTH = 200


@njit(cache=True)
def _fill_table(r, w1, w2, c, eta, a, b):
    C = np.zeros((3, 3))
    for n in range(r.size):
        correction(r[n], 0.0, 0.0, w1, w2, c, eta, C)
        a[n] = C[1, 1]
        b[n] = C[0, 0] - C[1, 1]


@lru_cache(maxsize=64)
def _table(ws, wt, sig2_grid, c, eta, dr, nr):
    """(a, b) on r = 0, dr, ..., (nr - 1) dr for source width ws and target width wt."""
    a, b = np.empty(nr), np.empty(nr)
    _fill_table(np.arange(nr) * dr, math.hypot(ws, wt), math.sqrt(sig2_grid + wt * wt), c, eta, a, b)
    a.setflags(write=False)
    b.setflags(write=False)
    return a, b


_last_tables: list = [None, None]  # [key, tables]: the step's widths rarely change


def _tables(sig_src, c_src, sig2_grid, sigD, rc_max, eta):
    """(source class (ns,), target class (N,), a (K, L, nr), b (K, L, nr), 1/dr): the radial
    tables of every source width against every target width, to rc_max and 3 nodes past it.
    The last call's answer is kept: a run asks for the same widths twice a step, and the
    classes' search and copies cost ~1 ms with 12 550 tracers."""
    key = (sig_src.tobytes(), c_src.tobytes(), float(sig2_grid), sigD.tobytes(), float(rc_max), float(eta))
    if _last_tables[0] != key:
        _last_tables[:] = [key, _build_tables(sig_src, c_src, sig2_grid, sigD, rc_max, eta)]
    return _last_tables[1]


def _build_tables(sig_src, c_src, sig2_grid, sigD, rc_max, eta):
    ws, src_class = np.unique(np.round(sig_src, 12), return_inverse=True)
    wt, tgt_class = np.unique(np.round(sigD, 12), return_inverse=True)
    dr = math.hypot(ws.min(initial=1.0), wt.min(initial=1.0)) / TABLE_NODES_PER_WIDTH
    nr = int(math.ceil(rc_max / dr)) + 4
    a, b = np.empty((ws.size, wt.size, nr)), np.empty((ws.size, wt.size, nr))
    for k, w in enumerate(ws):
        ck = float(c_src[np.flatnonzero(src_class == k)[0]])
        for m, t in enumerate(wt):
            a[k, m], b[k, m] = _table(float(w), float(t), float(sig2_grid), ck, float(eta), dr, nr)
    return (
        np.ascontiguousarray(src_class.reshape(-1), np.int64),
        np.ascontiguousarray(tgt_class.reshape(-1), np.int64),
        a,
        b,
        1.0 / dr,
    )


@njit(cache=True, inline="always")
def _lagrange(f, n, t):
    """f at node n + t (0 <= t < 1) from nodes n - 1 .. n + 2 (node -1 is node 1: f is even)."""
    fm = f[n - 1] if n > 0 else f[1]
    return (
        -fm * t * (t - 1.0) * (t - 2.0) / 6.0
        + f[n] * (t + 1.0) * (t - 1.0) * (t - 2.0) / 2.0
        - f[n + 1] * (t + 1.0) * t * (t - 2.0) / 2.0
        + f[n + 2] * (t + 1.0) * t * (t - 1.0) / 6.0
    )


@njit(cache=True, inline="always")
def _add_tabulated(x0, x1, x2, q, j, F, V, tables):
    src_class, tgt_class, ta, tb, inv_dr = tables
    r = math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
    u = r * inv_dr
    n = int(u)
    t = u - n
    k, m = src_class[q], tgt_class[j]
    a = _lagrange(ta[k, m], n, t)
    b = _lagrange(tb[k, m], n, t)
    Fx = x0 * F[q, 0] + x1 * F[q, 1] + x2 * F[q, 2]
    s = b * Fx / (r * r) if r > 0.0 else 0.0
    V[j, 0] += a * F[q, 0] + s * x0
    V[j, 1] += a * F[q, 1] + s * x1
    V[j, 2] += a * F[q, 2] + s * x2


# Sources x targets below this: the direct search beats binning every particle in cells and
# searching the sources' neighbourhoods (benchmarks/fast_kernels.py; both paths are held
# equal by tests/test_engine_contract.py).
DIRECT_SEARCH_PAIRS = 500_000


def pair_corrections(
    Y,
    box,
    src,
    F,
    sig_src,
    c_src,
    sig2_grid,
    sigD,
    sigT,
    needM,
    rc,
    eta,
    V,
    M,
    direct_search_pairs=DIRECT_SEARCH_PAIRS,
    tabulated=True,
    fused=True,
):
    """V[j] += Σ_i C_ij F_i (self term included) and M[j] += ∇C_ij F_i where needM[j].

    rc: each target's cut-off (N,), or one for all; the search reaches the largest.
    src: particle indices of the forced small particles, F (ns, 3) their forces,
    sig_src their true σ_Δ, c_src their dipole coefficients, sig2_grid = Σ². The pairs
    closer than rc: a direct search from each source where sources x particles are few
    (direct_search_pairs, default DIRECT_SEARCH_PAIRS), else the sources' neighbourhoods in
    the package's one cell list (fcm.neighbours.neighbours_of: O(N) binning, then only the
    cells around the sources; listing every pair of particles within rc, as before, cost
    ~84 ms a call with 12 550 tracers). Both give the same sums to rounding. The cell
    search has each target gather its sources from the cells around it, in parallel
    (`_gathered_corrections`; fused=False: the sources' neighbours listed first,
    `neighbours_of`, and scattered serially, the same sums to rounding), so that its
    memory stays O(N) where the pairs are many (125 500 tracers: ~6e7). tabulated:
    velocities from the radial tables (else the closed form at every pair; the benchmark's
    reference).
    """
    Y = np.ascontiguousarray(Y, float)
    box = np.asarray(box, float)
    src = np.asarray(src, np.int64)
    rc_target = np.broadcast_to(np.asarray(rc, float), (Y.shape[0],))
    rc2 = np.ascontiguousarray(rc_target * rc_target)
    rc_max = float(rc_target.max(initial=0.0))
    terms = _terms(F, sig_src, c_src, sig2_grid, sigD, sigT, needM, eta, V, M, rc_max, tabulated)
    offsets = image_offsets(box, rc_max)
    if len(src) * Y.shape[0] <= direct_search_pairs:
        _source_corrections(Y, box, offsets, rc2, src, terms)
        return
    # one search per cut-off (tracers' short, squirmers' long): each class of targets among
    # the sources and themselves, so that the many tracer pairs are found to their own reach
    for k, cut in enumerate(np.unique(rc_target)):
        _class_corrections(Y, box, offsets, rc2, rc_target, src, cut, k == 0, terms, fused)


def _terms(F, sig_src, c_src, sig2_grid, sigD, sigT, needM, eta, V, M, rc_max, tabulated):
    """What every pair kernel reads, as one tuple of arrays and scalars (each kernel unpacks
    it once, not at every pair: the comment above `_images`)."""
    tables = _tables(
        np.ascontiguousarray(sig_src, float),
        np.ascontiguousarray(c_src, float),
        sig2_grid,
        np.ascontiguousarray(sigD, float),
        rc_max,
        eta,
    )
    return (
        np.ascontiguousarray(F, float),
        np.asarray(sig_src, float),
        np.asarray(c_src, float),
        float(sig2_grid),
        np.asarray(sigD, float),
        np.asarray(sigT, float),
        np.asarray(needM, np.bool_),
        float(eta),
        V,
        M,
        tables,
        bool(tabulated),
    )


def _class_corrections(Y, box, offsets, rc2, rc_target, src, cut, self_terms, terms, fused):
    """The pairs of the sources with the targets whose cut-off is `cut`, found by a cell
    search over those targets and the sources: each target gathering the sources in the
    cells around it (fused), or listed first (`neighbours_of`) where the box holds fewer than three
    cells a side or fused is False. self_terms: add the sources' own terms (once, in the
    first class)."""
    in_class = np.ascontiguousarray(rc_target == cut)
    targets = np.flatnonzero(in_class)
    nc = cell_counts(box, cut, targets.size + src.size)
    if fused and np.all(nc >= 3):
        torder, tstart = _counting_sort(Y[targets], box, nc)
        sorder, sstart = _counting_sort(Y[src], box, nc)
        _gathered_corrections(Y, box, offsets, rc2, src, targets, torder, tstart, sorder, sstart, nc, self_terms, terms)
        return
    in_pool = in_class.copy()
    in_pool[src] = True
    pool = np.flatnonzero(in_pool)  # np.union1d(targets, src), in O(N)
    start, J = neighbours_of(np.searchsorted(pool, src), Y[pool], box, float(cut))
    J = pool[J]
    keep = rc_target[J] == cut
    if not keep.all():  # sources of another class, listed by the search: not this class's
        kept = np.concatenate([[0], np.cumsum(keep)])
        start = kept[start].astype(np.int64)  # each source's list, what is kept of it
        J = J[keep]
    _listed_corrections(Y, box, offsets, rc2, src, start, np.ascontiguousarray(J, np.int64), self_terms, terms)
