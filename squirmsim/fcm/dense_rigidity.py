"""The rigidity map of the large particles as a dense matrix: stresslet -> Θ-strain.

The coarse rigidity solves (the warm start's predictor, the accepted residual's
refinement and the corrections of the two-grid solve) need B = -(map S -> E) on the
rigid particles' Θ envelopes only. On a grid each product costs a solve. Between two
Gaussians of variances σ_i², σ_j², FCM's map depends only on w² = σ_i² + σ_j² and the
separation: with n rigid particles it is a 5n × 5n matrix, built once per configuration
and applied for ~25 n² flops.

Unbounded part, in closed form: for a symmetric traceless S at j the flow near i is
u = P(r) S x + Q(r) x (xᵀ S x), x = Y_i - Y_j, P = A'/r + B, Q = B'/r, with
M(x; w) = A(r) I + B(r) x xᵀ the unbounded pair mobility (fast_pairs.mobility_coefficients;
the trace of S drops out), and its strain, averaged with Θ_i, is

    E = P S + (P'/(2r) + Q) (x (Sx)ᵀ + (Sx) xᵀ) + (Q'/r) (xᵀ S x) x xᵀ  (+ a multiple of I).

Periodic part: the remainder K_per - K_unbounded (the images, and the band limit of the
spectrum) is smooth on the box's scale; it is tabulated once from the periodic kernel's
spectrum and interpolated at the minimum-image separation. The self block is the
unbounded self-strain plus the remainder at 0 (the particle's own images).

Measured (tests/test_dense_rigidity.py): the lattice oracle's assembled map to 1e-6, the
fine grid's own map to 1e-7 in the paper box, where the Θ grid's solves were at 5e-5.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .fast_pairs import mobility_coefficients
from .neighbours import _min_image


@njit(cache=True)
def strain_coefficients(r, w, eta):
    """(P, P'/(2r) + Q, Q'/r) of the stresslet-strain kernel at distance r (see module doc).

    The radial derivatives are central differences of the closed forms with step 1e-4 r:
    truncation and rounding both ~1e-8 relative.
    """
    h = 1e-4 * r
    Am, Bm = mobility_coefficients(r - h, w, eta)
    A0, B0 = mobility_coefficients(r, w, eta)
    Ap, Bp = mobility_coefficients(r + h, w, eta)
    A1 = (Ap - Am) / (2.0 * h)
    A2 = (Ap - 2.0 * A0 + Am) / (h * h)
    B1 = (Bp - Bm) / (2.0 * h)
    B2 = (Bp - 2.0 * B0 + Bm) / (h * h)
    P = A1 / r + B0
    dP = A2 / r - A1 / (r * r) + B1
    Q = B1 / r
    dQ = B2 / r - B1 / (r * r)
    return P, dP / (2.0 * r) + Q, dQ / r


# The remainder's table keeps every TABLE_STRIDE-th node of the kernel's grid (spacing
# w/1.8 there) where that spacing stays below a thirtieth of the box: in the paper box
# the pair blocks stay within the fine grid's own map error of the full table's, in a
# small box (w ~ L/20) they would not, so it keeps stride 1 there
# (tests/test_dense_rigidity.py holds both). A table 16x smaller (float32 too), whose reads
# no longer dominate the map's build (docs/fast_method.md, "Speed").
TABLE_STRIDE = 2


@njit(cache=True)
def _matvec(A, x, out):
    """out = Aᵀ x (= A x: B is symmetric), row k of A added in turn, each out[j] summed in
    the order of k, on one thread (the inner loop runs along a row, so it vectorises).

    Not numpy's `@`: OpenBLAS runs a matrix-vector product of more than ~460 000 entries
    (5n × 5n from n = 136) on a thread team of its own, which then spins on the cores the
    step's Numba and FFTW threads need: at 145 squirmers (phi_5) the fast step took 1.69x
    as long with `@` as with this loop, 1.20x with BLAS held to one thread, though the
    product alone took 31 µs on BLAS's two threads against this loop's 57
    (benchmarks/dense_matvec.py, results/dense_matvec_2026-12-25.txt). Its bits follow
    neither the thread count nor the BLAS library.
    """
    n, m = A.shape
    for j in range(m):
        out[j] = 0.0
    for k in range(n):
        xk = x[k]
        row = A[k]
        for j in range(m):
            out[j] += row[j] * xk


# (k, l) of the 15 independent entries of a symmetric 5x5 block
_PAIRS = np.array([(k, m) for k in range(5) for m in range(k, 5)], np.int64)


@njit(cache=True)
def free_block(x0, x1, x2, w, eta, basis, out, b, q):
    """out (5, 5): the unbounded map of stresslet component m to strain component k at x
    (b (5, 3) and q (5,) scratch).

    With b_k = B_k x and q_k = xᵀ B_k x (orthonormal traceless basis), the projection of
    E(B_m) onto B_k is c0 δ_km + 2 c1 b_k·b_m + c2 q_k q_m.
    """
    r = math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
    c0, c1, c2 = strain_coefficients(r, w, eta)
    assemble_block(x0, x1, x2, c0, c1, c2, basis, out, b, q)


@njit(cache=True, inline="always")
def assemble_block(x0, x1, x2, c0, c1, c2, basis, out, b, q):
    """out (5, 5) = c0 δ_km + 2 c1 b_k·b_m + c2 q_k q_m with b_k = B_k x, q_k = xᵀ B_k x."""
    for k in range(5):
        for a in range(3):
            b[k, a] = basis[k, a, 0] * x0 + basis[k, a, 1] * x1 + basis[k, a, 2] * x2
        q[k] = x0 * b[k, 0] + x1 * b[k, 1] + x2 * b[k, 2]
    for k in range(5):
        for m in range(k, 5):
            v = 2.0 * c1 * (b[k, 0] * b[m, 0] + b[k, 1] * b[m, 1] + b[k, 2] * b[m, 2]) + c2 * q[k] * q[m]
            if k == m:
                v += c0
            out[k, m] = v
            out[m, k] = v


def periodic_blocks(box, grid, w, eta, basis):
    """K[kl] (15, nx, ny, nz): the periodic map at the grid's nodes x = n h, from its spectrum

    -(1/(η V)) exp(-k²w²/2)/k² (B_k k)ᵀ (I - k̂k̂) (B_l k), the k = 0 mode and even grids'
    Nyquist modes left out as the grid solves leave them out.
    """
    box = np.asarray(box, float)
    n = [int(g) for g in grid]
    ks = [2 * np.pi * np.fft.fftfreq(n[0], box[0] / n[0]), 2 * np.pi * np.fft.fftfreq(n[1], box[1] / n[1])]
    ks.append(2 * np.pi * np.fft.rfftfreq(n[2], box[2] / n[2]))
    kx, ky, kz = np.meshgrid(*ks, indexing="ij")
    k2 = kx**2 + ky**2 + kz**2
    keep = k2 > 0
    for a, na in enumerate(n):
        if na % 2 == 0:
            nyq = np.zeros(3, int)
            nyq[a] = 1
            sl = [slice(None)] * 3
            sl[a] = na // 2
            keep[tuple(sl)] = False
    g = np.where(keep, np.exp(-0.5 * k2 * w * w) / np.where(keep, k2, 1.0), 0.0) / (eta * np.prod(box))
    kv = np.stack([kx, ky, kz])
    Bk = np.einsum("kab,b...->ka...", basis, kv)  # (5, 3, ...)
    kBk = np.einsum("a...,ka...->k...", kv, Bk) / np.where(keep, k2, 1.0) ** 0.5
    N = int(np.prod(n))
    out = np.empty((15,) + tuple(n))
    for q, (k, m) in enumerate(_PAIRS):
        spec = -g * (np.einsum("a...,a...->...", Bk[k], Bk[m]) - kBk[k] * kBk[m])
        out[q] = np.fft.irfftn(spec, s=n, axes=(0, 1, 2)) * N
    return out


@njit(cache=True, parallel=True)
def _remainder_table(Kper, h, i0, w, d, eta, basis, pairs, out):
    """out[ix, iy, iz, q] = K_per - K_free at x = (i - i0) h (the periodic images and the
    grid's band limit: smooth on the scale of the box), K_per periodic in the node index."""
    nt = out.shape[:3]
    n = Kper.shape[1:]
    for ix in prange(nt[0]):
        blk = np.zeros((5, 5))
        b = np.empty((5, 3))
        q5 = np.empty(5)
        for iy in range(nt[1]):
            for iz in range(nt[2]):
                x0 = (ix - i0[0]) * h[0]
                x1 = (iy - i0[1]) * h[1]
                x2 = (iz - i0[2]) * h[2]
                r = math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
                if r > 1e-9 * w:
                    free_block(x0, x1, x2, w, eta, basis, blk, b, q5)
                else:  # the unbounded map's r -> 0 limit: minus the self-strain
                    for k in range(5):
                        for m in range(5):
                            blk[k, m] = -d if k == m else 0.0
                jx = (ix - i0[0]) % n[0]
                jy = (iy - i0[1]) % n[1]
                jz = (iz - i0[2]) % n[2]
                for q in range(pairs.shape[0]):
                    out[ix, iy, iz, q] = Kper[q, jx, jy, jz] - blk[pairs[q, 0], pairs[q, 1]]


@njit(cache=True)
def _lagrange4(f, wts):
    wts[0] = -f * (f - 1.0) * (f - 2.0) / 6.0
    wts[1] = (f + 1.0) * (f - 1.0) * (f - 2.0) / 2.0
    wts[2] = -(f + 1.0) * f * (f - 2.0) / 2.0
    wts[3] = (f + 1.0) * f * (f - 1.0) / 6.0


_PAIR_CHUNK = 64


@njit(cache=True, inline="always")
def _remainder(table, a0, a1, a2, wx, wy, wz, rem):
    """rem (15,): the remainder table's 4x4x4 Lagrange interpolation at the nodes from
    (a0 - 1, a1 - 1, a2 - 1), weights wx, wy, wz, the nodes summed in (x, y, z) order."""
    # the 15 sums as scalars, not as rem's entries (stored and reloaded at each of the 64
    # nodes): the same products in the same order, so the same bits, at 0.81-0.89x the
    # map's build with 145 squirmers (5 %; docs/performance.md)
    r0 = 0.0
    r1 = 0.0
    r2 = 0.0
    r3 = 0.0
    r4 = 0.0
    r5 = 0.0
    r6 = 0.0
    r7 = 0.0
    r8 = 0.0
    r9 = 0.0
    r10 = 0.0
    r11 = 0.0
    r12 = 0.0
    r13 = 0.0
    r14 = 0.0
    for p in range(4):
        x = a0 - 1 + p
        for s in range(4):
            y = a1 - 1 + s
            wps = wx[p] * wy[s]
            for t in range(4):
                z = a2 - 1 + t
                c = wps * wz[t]
                r0 += c * np.float64(table[x, y, z, 0])
                r1 += c * np.float64(table[x, y, z, 1])
                r2 += c * np.float64(table[x, y, z, 2])
                r3 += c * np.float64(table[x, y, z, 3])
                r4 += c * np.float64(table[x, y, z, 4])
                r5 += c * np.float64(table[x, y, z, 5])
                r6 += c * np.float64(table[x, y, z, 6])
                r7 += c * np.float64(table[x, y, z, 7])
                r8 += c * np.float64(table[x, y, z, 8])
                r9 += c * np.float64(table[x, y, z, 9])
                r10 += c * np.float64(table[x, y, z, 10])
                r11 += c * np.float64(table[x, y, z, 11])
                r12 += c * np.float64(table[x, y, z, 12])
                r13 += c * np.float64(table[x, y, z, 13])
                r14 += c * np.float64(table[x, y, z, 14])
    rem[0] = r0
    rem[1] = r1
    rem[2] = r2
    rem[3] = r3
    rem[4] = r4
    rem[5] = r5
    rem[6] = r6
    rem[7] = r7
    rem[8] = r8
    rem[9] = r9
    rem[10] = r10
    rem[11] = r11
    rem[12] = r12
    rem[13] = r13
    rem[14] = r14


@njit(cache=True, inline="always")
def _pair_block(Y, box, w, eta, basis, pairs, table, h, i0, out, n, e, blk, rem, wx, wy, wz, b, q5):
    """Blocks (i, j) and (j, i) of pair e of the upper triangle."""
    # row i of the upper triangle holds pairs [i n - i(i+1)/2, ...)
    i = int((2 * n - 1 - math.sqrt((2 * n - 1) ** 2 - 8 * e)) // 2)
    while i > 0 and i * n - i * (i + 1) // 2 > e:
        i -= 1
    while (i + 1) * n - (i + 1) * (i + 2) // 2 <= e:
        i += 1
    j = e - (i * n - i * (i + 1) // 2) + i + 1
    x0 = _min_image(Y[i, 0] - Y[j, 0], box[0])
    x1 = _min_image(Y[i, 1] - Y[j, 1], box[1])
    x2 = _min_image(Y[i, 2] - Y[j, 2], box[2])
    free_block(x0, x1, x2, w, eta, basis, blk, b, q5)
    t0 = x0 / h[0] + i0[0]
    t1 = x1 / h[1] + i0[1]
    t2 = x2 / h[2] + i0[2]
    a0 = int(math.floor(t0))
    a1 = int(math.floor(t1))
    a2 = int(math.floor(t2))
    _lagrange4(t0 - a0, wx)
    _lagrange4(t1 - a1, wy)
    _lagrange4(t2 - a2, wz)
    _remainder(table, a0, a1, a2, wx, wy, wz, rem)
    for q in range(15):
        k = pairs[q, 0]
        m = pairs[q, 1]
        v = -(blk[k, m] + rem[q])
        out[5 * i + k, 5 * j + m] = v
        out[5 * i + m, 5 * j + k] = v
        out[5 * j + k, 5 * i + m] = v
        out[5 * j + m, 5 * i + k] = v


@njit(cache=True, parallel=True)
def _fill(Y, box, w, d, eta, basis, pairs, table, h, i0, out):
    n = Y.shape[0]
    # self blocks: the unbounded limit -d I plus the periodic remainder at 0 (a table node):
    # the particle's own images, ~1e-3 of d in a box 23 radii wide, anisotropic (cubic)
    for i in prange(n):
        for q in range(15):
            k = pairs[q, 0]
            m = pairs[q, 1]
            v = (d[i] if k == m else 0.0) - table[i0[0], i0[1], i0[2], q]
            out[5 * i + k, 5 * i + m] = v
            out[5 * i + m, 5 * i + k] = v
    # pair blocks, parallel over the flat list of pairs i < j (balanced between threads)
    npair = n * (n - 1) // 2
    nchunk = (npair + _PAIR_CHUNK - 1) // _PAIR_CHUNK
    for ch in prange(nchunk):
        blk = np.empty((5, 5))  # scratch once a chunk of pairs
        rem = np.empty(15)
        wx = np.empty(4)
        wy = np.empty(4)
        wz = np.empty(4)
        b = np.empty((5, 3))
        q5 = np.empty(5)
        for e in range(ch * _PAIR_CHUNK, min(npair, (ch + 1) * _PAIR_CHUNK)):
            _pair_block(Y, box, w, eta, basis, pairs, table, h, i0, out, n, e, blk, rem, wx, wy, wz, b, q5)


class DenseRigidity:
    """B = -(map S -> Θ-strain) of equal rigid particles in a periodic box, as a matrix.

    Pair blocks: the unbounded closed form at the minimum image plus the smooth remainder
    of the periodic kernel (its images and band limit), interpolated (4-point Lagrange per
    axis) from a table made once from the periodic kernel's spectrum. Self blocks: the
    unbounded self-strain plus its own periodic images'. Built once per configuration (`set_positions`), applied as a
    matrix-vector product.
    """

    def __init__(self, box, sigma_theta, self_strain, eta, basis, spacing_factor=1.8, stride=None):
        self.box = np.asarray(box, float)
        self.w = math.sqrt(2.0) * float(sigma_theta)
        self.d = float(self_strain)
        self.eta = float(eta)
        self.basis = np.ascontiguousarray(basis, float)
        # table spacing w / 1.8: the kernel's spectrum exp(-k²w²/2) is ~1e-7 at the band edge
        grid = [max(8, int(math.ceil(L * spacing_factor / self.w))) for L in self.box]
        grid = [g + (g % 2 == 0) for g in grid]  # odd: no Nyquist mode to drop
        self.h = self.box / np.asarray(grid, float)
        Kper = periodic_blocks(self.box, grid, self.w, self.eta, self.basis)
        # the coarser table only where its spacing stays below a thirtieth of the box
        s = (
            stride
            if stride is not None
            else int(max(1, min(TABLE_STRIDE, math.floor(float(self.box.min()) / 30.0 / float(self.h.max())))))
        )
        self.stride = s
        self.i0 = np.array([int(math.ceil(0.5 * L / h)) + 2 * s for L, h in zip(self.box, self.h)], np.int64)
        nt = tuple(int(2 * i + 1) for i in self.i0)
        table = np.empty(nt + (15,))
        _remainder_table(Kper, self.h, self.i0, self.w, self.d, self.eta, self.basis, _PAIRS, table)
        # every s-th node from x = 0 (the remainder varies on the box's scale, not the
        # kernel's), in single precision: a table that stays in cache for the pair loop
        self.table = np.ascontiguousarray(table[tuple(slice(int(i) % s, None, s) for i in self.i0)], np.float32)
        self.i0 = self.i0 // s
        self.h = self.h * s
        self.matrix = None
        self._key = None

    def set_positions(self, Y):
        Y = np.ascontiguousarray(Y, float)
        key = Y.tobytes()
        if key == self._key:
            return
        n = Y.shape[0]
        if self.matrix is None or self.matrix.shape[0] != 5 * n:
            self.matrix = np.empty((5 * n, 5 * n))
        _fill(
            Y,
            self.box,
            self.w,
            np.full(n, self.d),
            self.eta,
            self.basis,
            _PAIRS,
            self.table,
            self.h,
            self.i0,
            self.matrix,
        )
        self._key = key

    def apply(self, p):
        """B p for p (n, 5)."""
        out = np.empty(self.matrix.shape[0])
        _matvec(self.matrix, np.ascontiguousarray(p, float).ravel(), out)
        return out.reshape(-1, 5)

    def memory_bytes(self) -> int:
        return int(self.table.nbytes + (0 if self.matrix is None else self.matrix.nbytes))
