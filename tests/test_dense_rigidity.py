"""The dense rigidity map (fcm/dense_rigidity.py) against the lattice oracle and the grid.

Reference: tests/reference/lattice.py's rigid_lattice assembles the continuum FCM map
S -> E among rigid particles directly in k-space (no grid, no closed form), in the same
orthonormal basis; B must be minus that matrix. A matrix without the periodic remainder
(the unbounded closed form at the minimum image), or with the unbounded self-strain
alone as self block, misses by orders of magnitude more than the tolerance asserted.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from squirmsim.fcm import accuracy
from squirmsim.fcm.dense_rigidity import DenseRigidity
from squirmsim.fcm.engine import FCM, STRESSLET_BASIS, from_five, to_five
from squirmsim.fcm.fast import FastFCM
from tests.reference import lattice

L = 20.0
A = 1.5
# a near pair (2.1 a apart), a pair across the periodic boundary, one far from the rest
Y = np.array([[5.0, 5.0, 5.0], [8.15, 5.0, 5.0], [1.0, 12.0, 18.5], [19.2, 11.0, 1.5], [12.0, 15.0, 9.0]])


@pytest.fixture(scope="module")
def lattice_map():
    out = lattice.rigid_lattice(L, Y, A, np.ones(len(Y), bool), eta=1.0, kmax_factor=8.0)
    return out["M_ES"]


def dense(Y=Y):
    d = 3.0 / (20.0 * math.pi * A**3)
    D = DenseRigidity(np.full(3, L), accuracy.sigma_theta(A), d, 1.0, STRESSLET_BASIS)
    D.set_positions(Y)
    return D


def rel(a, b):
    return float(np.abs(a - b).max() / np.abs(b).max())


def test_dense_map_matches_lattice_oracle(lattice_map):
    """B = -M_ES to 1e-6 of its largest entry (a self entry), and the pair blocks (the near
    pair, the pair across the boundary) to 1e-5 of the largest pair entry (measured 2.6e-6:
    the table's interpolation)."""
    B = dense().matrix
    assert np.allclose(B, B.T, rtol=0, atol=1e-14 * np.abs(B).max())
    assert rel(B, -lattice_map) < 1e-6
    off = ~np.kron(np.eye(len(Y), dtype=bool), np.ones((5, 5), bool))
    assert float(np.abs(B + lattice_map)[off].max()) < 1e-5 * float(np.abs(lattice_map[off]).max())


def test_coarser_table_in_a_large_box():
    """In the paper box (115 µm, a = 5) the table keeps every second node: pair blocks within
    5e-6 of the full table's (measured 1.2e-6), 64 random particles, the box's corners too."""
    box = np.full(3, 115.0)
    d = 3.0 / (20.0 * math.pi * 5.0**3)
    Yp = np.random.default_rng(0).uniform(0.0, 115.0, (64, 3))
    Yp[0], Yp[1] = [0.1, 0.1, 0.1], [57.4, 57.6, 57.55]  # a pair about half a box apart on each axis
    full, half = (DenseRigidity(box, accuracy.sigma_theta(5.0), d, 1.0, STRESSLET_BASIS, stride=s) for s in (1, None))
    assert half.stride == 2 and full.stride == 1
    full.set_positions(Yp)
    half.set_positions(Yp)
    off = ~np.kron(np.eye(64, dtype=bool), np.ones((5, 5), bool))
    assert float(np.abs(half.matrix - full.matrix)[off].max()) < 5e-6 * float(np.abs(full.matrix[off]).max())


def test_periodic_remainder_and_image_self_term_are_needed(lattice_map):
    """Without the table (the unbounded kernel at the minimum image, unbounded self-strain)
    the map misses by >1e-3 here; the images change even the self block by ~1e-2 in this
    small box (the self block alone, set to d I, misses by >1e-3 of the diagonal)."""
    D = dense()
    D.table[...] = 0.0
    D._key = None
    D.set_positions(Y)
    assert rel(D.matrix, -lattice_map) > 1e-3
    diag = np.kron(np.eye(len(Y), dtype=bool), np.eye(5, dtype=bool))
    d = 3.0 / (20.0 * math.pi * A**3)
    assert float(np.abs(-lattice_map[diag] - d).max()) > 1e-3 * d


def test_dense_map_matches_the_grid_engines_map():
    """The engine's CG product through the dense matrix equals its coarse grid's solves to
    the grid's own error (~1e-5 at tolerance 1e-5 here), on a random stresslet set."""
    kw = dict(rigid=np.ones(len(Y), bool), tolerance=1e-5, two_grid="on")
    fine = FCM(
        np.full(3, L), accuracy.auto_grid(np.full(3, L), 0.5 * accuracy.sigma_theta(A)), 1.0, np.full(len(Y), A), **kw
    )
    assert fine.coarse is not None
    fine.set_positions(Y)
    p = np.random.default_rng(0).normal(size=(len(Y), 5))
    fine.coarse.set_positions(Y)
    grid = fine._coarse_apply(p)[0]
    assert fine.use_dense_rigidity()
    fine._place_rigidity_map()
    assert rel(fine._coarse_apply(p)[0], grid) < 1e-4
    # and the fine grid's own map (its solve and gather) to the same
    M = fine.average(fine.flow(S=from_five(p)), needV=np.zeros(len(Y), bool))[1]
    assert rel(fine._coarse_apply(p)[0], -to_five(M)) < 1e-4


def test_dense_map_only_for_equal_rigid_particles():
    """Unequal rigid radii (one table per width) or too many rigid particles: the grid map."""
    kw = dict(rigid=np.ones(3, bool), tolerance=1e-4, two_grid="on")
    e = FCM(np.full(3, 40.0), (96, 96, 96), 1.0, np.array([3.0, 3.0, 2.0]), **kw)
    assert e.coarse is not None and not e.use_dense_rigidity()
    e = FCM(np.full(3, 40.0), (96, 96, 96), 1.0, np.full(3, 3.0), **kw)
    assert e.use_dense_rigidity() and not e.use_dense_rigidity(max_rigid=2)
    assert e.dense_rigidity is None


def test_fast_engine_uses_the_dense_map():
    """The fast engine's large particles of one radius get the dense map."""
    e = FastFCM(np.full(3, 30.0), 1.0, [3.0, 3.0, 1.0], [True, True, False], rigid=[True, True, False])
    assert e.dense_rigidity and e.coarse.dense_rigidity is not None


def test_pair_blocks_sum_the_remainder_node_by_node():
    """Each pair block is -(free block + the remainder's 4x4x4 Lagrange interpolation),
    the nodes summed in (x, y, z) order, recomputed here in Python floats: equal to the
    last bit for every entry of every pair (the build keeps its 15 sums as scalars, and
    its bits must not change with how it is written). A missed node, a weight or an
    entry of the wrong node moves entries by far more than one rounding."""
    from squirmsim.fcm import dense_rigidity as dr

    D = dense()
    n = len(Y)
    blk, b, q5 = np.empty((5, 5)), np.empty((5, 3)), np.empty(5)
    w = [np.empty(4) for _ in range(3)]
    checked = 0
    for i in range(n):
        for j in range(i + 1, n):
            x = [float(dr._min_image(Y[i, a] - Y[j, a], D.box[a])) for a in range(3)]
            dr.free_block(x[0], x[1], x[2], D.w, D.eta, D.basis, blk, b, q5)
            t = [x[a] / D.h[a] + D.i0[a] for a in range(3)]
            lo = [int(math.floor(t[a])) for a in range(3)]
            for a in range(3):
                dr._lagrange4(t[a] - lo[a], w[a])
            for q, (k, m) in enumerate(dr._PAIRS):
                r = 0.0
                for p in range(4):
                    for s in range(4):
                        wps = w[0][p] * w[1][s]
                        for u in range(4):
                            r += wps * w[2][u] * float(D.table[lo[0] - 1 + p, lo[1] - 1 + s, lo[2] - 1 + u, q])
                v = -(blk[k, m] + r)
                for row, col in ((5 * i + k, 5 * j + m), (5 * i + m, 5 * j + k), (5 * j + k, 5 * i + m)):
                    assert D.matrix[row, col] == v, (i, j, k, m)
                checked += 1
    assert checked == 15 * n * (n - 1) // 2


def test_map_product_is_the_matrix_product_on_its_own_thread():
    """DenseRigidity.apply (dense_rigidity._matvec, Bᵀp on one thread, not BLAS) against
    numpy's B p: 150 particles (5n = 750, past the size where OpenBLAS takes threads), B
    symmetric bit for bit as the product assumes, the product within 1e-14 of numpy's and
    the same bits at 1 and 2 Numba threads. A product that drops the last row of B is off
    by ~1/750 of it, a transposed row order by O(1)."""
    import numba

    rng = np.random.default_rng(3)
    D = dense(rng.uniform(0.0, L, (150, 3)))
    B = D.matrix
    assert B.shape == (750, 750) and np.array_equal(B, B.T)
    p = rng.normal(size=(150, 5))
    want = (B @ p.ravel()).reshape(-1, 5)
    n = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = D.apply(p)
        numba.set_num_threads(min(2, numba.config.NUMBA_NUM_THREADS))
        two = D.apply(p)
    finally:
        numba.set_num_threads(n)
    assert rel(one, want) < 1e-14
    assert np.array_equal(one, two)
