"""The rigidity map of many large particles, split: near pairs in closed form, the rest on a
coarse grid of wide Gaussians (an Ewald split of FCM's own kernel).

`dense_rigidity.DenseRigidity` builds B = -(map S -> Θ-strain) as a 5n × 5n matrix: O(n²)
pair blocks per configuration, which beyond ~150 particles cost more than the grid solves
they replace. Truncating the matrix does not work: the stresslet–strain coupling decays as
r⁻³, its shells sum like ln r, and a map cut at 4–6 radii left the fine CG 2–3 iterations a
step where the full map leaves none (10 %, measured).

Instead the kernel is split in its spectrum. With w² = σ_Θ,i² + σ_Θ,j² (FCM's map depends on
the two widths only through it) and a splitting width ξ, w_f² = w² + ξ²,

    K_w(k) = K_w(k) φ(k) + K_w(k) (1 - φ(k)),   φ(k) = exp(-k²ξ²/2) (1 + k²ξ²/2).

The far part K_w φ = K_{w_f} (1 + k²ξ²/2) is the map of Gaussians of width w_f/√2 at
spread and gather, with the Green's function times (1 + k²ξ²/2): a grid of spacing ~ w_f,
every periodic image in it. The near part's spectrum, K_w (1 - φ), is analytic at k = 0
(1 - φ = O(k⁴) cancels the projector's k̂k̂/k²), so in real space it decays like a Gaussian
of width w_f: a sum over pairs closer than a cut-off below L/2 at the minimum image. In real
space (k² ↔ -∇², and ∇²K_w = (1/w) ∂K_w/∂w for a Gaussian-smoothed kernel)

    K_near(x) = K_w(x) - K_{w_f}(x) + (ξ²/2) (1/w_f) ∂K_{w_f}(x)/∂w_f,

each term the unbounded closed form of `dense_rigidity.free_block`, the w-derivative by a
central difference (relative error ~1e-6). At x = 0 every term is isotropic with
K_w(0) = -d (w/w₀)⁻³ scaled from the self-strain d of the Θ width w₀.

Every term has free_block's form c0 δ_km + 2 c1 b_k·b_m + c2 q_k q_m (b_k = B_k x,
q_k = xᵀ B_k x), so K_near has it too, with the same combination of the four widths'
coefficients. Its radial functions C0, C1 r², C2 r⁴ are tabulated once per map on nodes
w/NEAR_NODES_PER_WIDTH apart and read by four-point Lagrange interpolation (the block then
costs three reads where the closed form costs twelve erf/exp pairs): the interpolation's
error, ~(dr/w)⁴/100, is ~1e-9 of d, below the closed form's own rounding (its nested central
differences: 6e-5 of d at 1-2 w, 7e-7 at 3-5 w where squirmers touch, 1e-7 beyond, against a
40-digit evaluation; benchmarks/near_tables.py); pairs closer than
NEAR_TABLE_FROM w, which the barrier does not let squirmers reach, take the closed form.

Cost per product: the coarse grid's solve (~8x fewer points than the Θ grid's for w_f = 2w)
plus ~25 flops per near pair; per configuration: the pair list (cell list) and one 5×5
block per near pair. Accuracy: the far grid meets a tolerance chosen by the caller; the
near part's cut-off keeps its tail below it (tests/test_split_rigidity.py: against the
dense map, which matches the lattice oracle).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from . import accuracy
from .dense_rigidity import assemble_block, free_block, strain_coefficients
from .fast_pairs import _lagrange
from .neighbours import _min_image, pairs_within

# w_f = FAR_WIDTH_FACTOR * w: a grid ~2x coarser per axis than the Θ grid, near pairs within
# ~4.5 w_f (a few neighbours at 2 %, ~30 at 15 %)
FAR_WIDTH_FACTOR = 2.0


@njit(cache=True)
def _near_block(x0, x1, x2, w, wf, xi2, eta, basis, out, t, b, q):
    """out (5, 5): K_near at x (module doc), t (5, 5), b (5, 3), q (5,) scratch."""
    free_block(x0, x1, x2, w, eta, basis, out, b, q)
    free_block(x0, x1, x2, wf, eta, basis, t, b, q)
    for k in range(5):
        for m in range(5):
            out[k, m] -= t[k, m]
    h = 1e-3 * wf
    free_block(x0, x1, x2, wf + h, eta, basis, t, b, q)
    c = 0.5 * xi2 / wf / (2.0 * h)
    for k in range(5):
        for m in range(5):
            out[k, m] += c * t[k, m]
    free_block(x0, x1, x2, wf - h, eta, basis, t, b, q)
    for k in range(5):
        for m in range(5):
            out[k, m] -= c * t[k, m]


_NEAR_CHUNK = 64  # pairs a scratch set serves (four allocations a pair: 1/0.87 of the loop at 15 %)


# The near kernel's radial tables (module doc): nodes w/NEAR_NODES_PER_WIDTH apart from
# NEAR_TABLE_FROM w to the cut-off (measured against the closed form in
# tests/test_split_rigidity.py::test_tabulated_near_blocks_are_the_closed_form)
NEAR_NODES_PER_WIDTH = 64
NEAR_TABLE_FROM = 1.0


@njit(cache=True)
def _fill_near_table(r, w, wf, xi2, eta, table):
    """table (3, nr): C0, C1 r², C2 r⁴ of K_near (module doc) at the distances r, combined
    from the four widths' strain coefficients as `_near_block` combines their blocks."""
    h = 1e-3 * wf
    c = 0.5 * xi2 / wf / (2.0 * h)
    for n in range(r.size):
        a0, a1, a2 = strain_coefficients(r[n], w, eta)
        b0, b1, b2 = strain_coefficients(r[n], wf, eta)
        p0, p1, p2 = strain_coefficients(r[n], wf + h, eta)
        m0, m1, m2 = strain_coefficients(r[n], wf - h, eta)
        r2 = r[n] * r[n]
        table[0, n] = a0 - b0 + c * p0 - c * m0
        table[1, n] = (a1 - b1 + c * p1 - c * m1) * r2
        table[2, n] = (a2 - b2 + c * p2 - c * m2) * r2 * r2


def near_table(w, wf, xi2, eta, rc):
    """(table (3, nr), r0, 1/dr): node n at r0 + (n - 1) dr, from r0 = NEAR_TABLE_FROM w to
    three nodes past rc (the interpolation reads nodes n - 1 .. n + 2)."""
    dr = w / NEAR_NODES_PER_WIDTH
    r0 = NEAR_TABLE_FROM * w
    nr = int(math.ceil(max(rc - r0, 0.0) / dr)) + 4
    r = r0 + (np.arange(nr) - 1.0) * dr
    table = np.empty((3, nr))
    _fill_near_table(r, w, wf, xi2, eta, table)
    return table, r0, 1.0 / dr


_NO_TABLE = np.zeros((3, 4))


def _near_blocks(Y, box, I, J, w, wf, xi2, eta, basis, blocks):
    """blocks[e] = K_near at pair e's minimum image, every pair in closed form (`_near_block`)."""
    _tabulated_near_blocks(Y, box, I, J, _NO_TABLE, math.inf, 0.0, w, wf, xi2, eta, basis, blocks)


@njit(cache=True, parallel=True)
def _tabulated_near_blocks(Y, box, I, J, table, r0, inv_dr, w, wf, xi2, eta, basis, blocks):
    """blocks[e] = K_near at pair e's minimum image from the radial tables (module doc);
    pairs closer than r0 in closed form."""
    nchunk = (I.size + _NEAR_CHUNK - 1) // _NEAR_CHUNK
    for ch in prange(nchunk):
        t = np.empty((5, 5))
        b = np.empty((5, 3))
        q = np.empty(5)
        out = np.empty((5, 5))
        for e in range(ch * _NEAR_CHUNK, min(I.size, (ch + 1) * _NEAR_CHUNK)):
            i, j = I[e], J[e]
            x0 = _min_image(Y[i, 0] - Y[j, 0], box[0])
            x1 = _min_image(Y[i, 1] - Y[j, 1], box[1])
            x2 = _min_image(Y[i, 2] - Y[j, 2], box[2])
            r = math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
            if r < r0:
                _near_block(x0, x1, x2, w, wf, xi2, eta, basis, out, t, b, q)
                for k in range(5):
                    for m in range(5):
                        blocks[e, k, m] = out[k, m]
                continue
            u = (r - r0) * inv_dr + 1.0
            n = int(u)
            s = u - n
            c0 = _lagrange(table[0], n, s)
            c1 = _lagrange(table[1], n, s)
            c2 = _lagrange(table[2], n, s)
            assemble_block(x0 / r, x1 / r, x2 / r, c0, c1, c2, basis, out, b, q)
            for k in range(5):
                for m in range(5):
                    blocks[e, k, m] = out[k, m]


@njit(cache=True)
def _near_apply(I, J, blocks, self_near, p, out):
    """out = -(K_near p): the near pairs both ways (their blocks are even in x and symmetric)
    and the near part's self term, in the pair list's order (bits do not follow threads)."""
    n = p.shape[0]
    for i in range(n):
        for k in range(5):
            out[i, k] = -self_near * p[i, k]
    for e in range(I.size):
        i, j = I[e], J[e]
        for k in range(5):
            si = 0.0
            sj = 0.0
            for m in range(5):
                si += blocks[e, k, m] * p[j, m]
                sj += blocks[e, k, m] * p[i, m]
            out[i, k] -= si
            out[j, k] -= sj


def near_cutoff(w, wf, xi2, eta, basis, d, eps, r_max):
    """Smallest r beyond which every entry of K_near (along three directions) is below eps d."""
    t, b, q, out = np.empty((5, 5)), np.empty((5, 3)), np.empty(5), np.empty((5, 5))
    dirs = np.array([[1.0, 0, 0], [1.0, 1.0, 0] / np.sqrt(2), [1.0, 1.0, 1.0] / np.sqrt(3)])
    last = 0.0
    for r in np.arange(0.05 * wf, r_max, 0.02 * wf):
        worst = 0.0
        for u in dirs:
            _near_block(r * u[0], r * u[1], r * u[2], w, wf, xi2, eta, basis, out, t, b, q)
            worst = max(worst, float(np.abs(out).max()))
        if worst > eps * d:
            last = r
    return float(last + 0.02 * wf)


class SplitRigidity:
    """B = -(map S -> Θ-strain) of equal rigid particles in a periodic box, applied as near
    pairs in closed form plus a coarse grid's solve (module doc). Same use as
    `DenseRigidity`: `set_positions` once per configuration, `apply(p)` per CG product.

    make_far(n, grid, sigma) -> an engine (fcm.engine.FCM's interface) of n rigid particles
    whose stresslets and strains have width sigma on that grid: the caller's, so that this
    module needs no engine (the engine uses it).
    """

    def __init__(self, box, sigma_theta, self_strain, eta, basis, tolerance, make_far, width_factor=FAR_WIDTH_FACTOR):
        self.box = np.broadcast_to(np.asarray(box, float), (3,)).copy()
        self.eta = float(eta)
        self.basis = np.ascontiguousarray(basis, float)
        self.w = math.sqrt(2.0) * float(sigma_theta)
        self.wf = float(width_factor) * self.w
        self.xi2 = self.wf**2 - self.w**2
        self.d = float(self_strain)
        # the near part's self term: K_w(0) - K_wf(0) + (ξ²/2)(1/w_f) ∂K/∂w at w_f, each -d (w/w')³
        r = self.w / self.wf
        self.self_near = -self.d * (1.0 - r**3 - 1.5 * self.xi2 / self.wf**2 * r**3)
        half = 0.5 * float(self.box.min())
        self.rc = near_cutoff(self.w, self.wf, self.xi2, self.eta, self.basis, self.d, 0.1 * tolerance, half)
        if self.rc >= half * (1 - 1e-9):
            raise ValueError(
                f"box {self.box.min():g} too small for the split rigidity map (near cut-off {self.rc:.3g})"
            )
        self.sigma_far = self.wf / math.sqrt(2.0)
        h = accuracy.max_spacing([(self.sigma_far, True)], tolerance)
        self.grid = accuracy.smooth_grid(self.box, h)
        self._make_far = make_far
        self.far = None
        self._key = None
        self.I = self.J = self.blocks = None
        self._table_key = self._table = None

    def _far_engine(self, n):
        """The far grid's engine for n particles, its Green's function times (1 + k²ξ²/2)."""
        if self.far is None or self.far.N != n:
            f = self._make_far(n, self.grid, self.sigma_far)
            st = f.stokes
            kk = st.kx[:, None, None] ** 2 + st.ky[None, :, None] ** 2 + st.kz[None, None, :] ** 2
            factor = 1.0 + 0.5 * self.xi2 * kk
            same = st._green_solve is st.green
            st.green = st.green * factor
            st._green_solve = st.green if same else st._green_solve * factor
            self.far = f
        return self.far

    def set_positions(self, Y):
        Y = np.ascontiguousarray(Y, float)
        key = Y.tobytes()
        if key == self._key:
            return
        self._far_engine(Y.shape[0]).set_positions(Y)
        I, J = pairs_within(Y, self.box, self.rc)
        self.I, self.J = np.ascontiguousarray(I), np.ascontiguousarray(J)
        self.blocks = np.empty((self.I.size, 5, 5))
        table, r0, inv_dr = self._near_table()
        _tabulated_near_blocks(
            Y, self.box, self.I, self.J, table, r0, inv_dr, self.w, self.wf, self.xi2, self.eta, self.basis, self.blocks
        )
        self._key = key

    def _near_table(self):
        """The near kernel's radial tables, made again if a width changed (the tests' ablations)."""
        key = (self.w, self.wf, self.xi2, self.eta, self.rc)
        if self._table_key != key:
            self._table = near_table(self.w, self.wf, self.xi2, self.eta, self.rc)
            self._table_key = key
        return self._table

    def apply(self, p):
        """B p for p (n, 5)."""
        p = np.ascontiguousarray(p, float)
        f = self.far
        S = np.einsum("nk,kij->nij", p, self.basis)
        M = f.average(f._flow(S=S), needV=np.zeros(f.N, bool))[1]
        out = np.empty_like(p)
        _near_apply(self.I, self.J, self.blocks, self.self_near, p, out)
        return out - np.einsum("nij,kij->nk", M, self.basis)

    def memory_bytes(self) -> int:
        return int(
            (0 if self.far is None else self.far.memory_bytes()) + (0 if self.blocks is None else self.blocks.nbytes)
        )
