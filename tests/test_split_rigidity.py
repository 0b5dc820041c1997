"""The split rigidity map (fcm/split_rigidity.py) against the dense map, and in an engine.

Reference: `DenseRigidity`, which matches the lattice oracle to 1e-6
(tests/test_dense_rigidity.py). The split map is a preconditioner and predictor whose
products the fine residual checks, so its tolerance is ~1e-3; a split without the far
grid's (1 + k²ξ²/2) factor, or without the near part's ∇² term, misses by more than 1e-2,
which the ablations below assert, so the agreement is not an accident of loose bounds.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from squirmsim.fcm import accuracy
from squirmsim.fcm.dense_rigidity import DenseRigidity
from squirmsim.fcm.engine import FCM, STRESSLET_BASIS
from squirmsim.fcm.fast import FastFCM
from squirmsim.fcm.split_rigidity import SplitRigidity

L, A, ETA = 115.0, 5.0, 1e-3  # the paper's box and squirmers
D_SELF = 3.0 / (20.0 * math.pi * ETA * A**3)


def configuration(n=120, seed=1):
    Y = np.random.default_rng(seed).uniform(0.0, L, (n, 3))
    Y[1] = Y[0] + [10.6, 0.0, 0.0]  # a pair just past contact
    Y[2] = [0.3, 50.0, 50.0]
    Y[3] = [114.0, 52.0, 49.0]  # a near pair across the boundary
    return Y


def maps(Y, tolerance):
    box = np.full(3, L)
    sig = accuracy.sigma_theta(A)
    D = DenseRigidity(box, sig, D_SELF, ETA, STRESSLET_BASIS)
    D.set_positions(Y)

    def make_far(n, grid, sigma):
        r = np.full(n, A)
        return FCM(
            box, grid, ETA, r, rigid=np.ones(n, bool), tolerance=tolerance, two_grid=False, sigma_theta=r * 0 + sigma
        )

    S = SplitRigidity(box, sig, D_SELF, ETA, STRESSLET_BASIS, tolerance, make_far)
    S.set_positions(Y)
    return D, S


def rel(a, b):
    return float(np.abs(a - b).max() / np.abs(b).max())


@pytest.mark.parametrize("tolerance, bound", [(2e-5, 1e-3), (2e-6, 3e-4)])
def test_split_map_matches_the_dense_map(tolerance, bound):
    """Products on random stresslets within `bound` of the dense map's (measured 5.5e-4 and
    1.8e-4), converging with the tolerance; every pair block symmetric, as B is."""
    Y = configuration()
    D, S = maps(Y, tolerance)
    p = np.random.default_rng(2).normal(size=(len(Y), 5))
    assert rel(S.apply(p), D.apply(p)) < bound
    e = np.zeros((len(Y), 5))
    cols = []
    for k in range(10):  # the first two particles' columns of B: symmetric like the dense B's
        e[...] = 0.0
        e[k // 5, k % 5] = 1.0
        cols.append(S.apply(e)[:2].ravel())
    B = np.array(cols).T
    assert np.allclose(B, B.T, atol=2 * bound * D_SELF)
    assert S.grid[0] < 54  # coarser than the Θ grid of this box (54³): the point of it


def test_split_map_ablations_miss():
    """Without the far grid's (1 + k²ξ²/2) factor, or with the near part's ∇² term left out,
    the map misses by more than 1e-2."""
    Y = configuration()
    D, S = maps(Y, 2e-5)
    p = np.random.default_rng(3).normal(size=(len(Y), 5))
    ref = D.apply(p)
    st = S.far.stokes
    kk = st.kx[:, None, None] ** 2 + st.ky[None, :, None] ** 2 + st.kz[None, None, :] ** 2
    factor = 1.0 + 0.5 * S.xi2 * kk
    st._green_solve = st._green_solve / factor
    assert rel(S.apply(p), ref) > 1e-2
    st._green_solve = st._green_solve * factor
    S.xi2, S._key = 0.0, None  # the near blocks without the ∇² term (ξ² only there)
    S.set_positions(Y + 1e-12)
    assert rel(S.apply(p), ref) > 1e-2


@pytest.mark.parametrize("start, bound", [(1.0, 3e-4), (3.0, 3e-6), (5.0, 1e-6)])
def test_tabulated_near_blocks_are_the_closed_form(start, bound):
    """The near blocks read from the radial tables against `_near_block`'s closed form, at
    4000 random separations from `start` w to the cut-off: within `bound` of d. Against a
    40-digit evaluation both are off by the same amount (the closed form's nested central
    differences: 6e-5, 6e-6, 7e-7, 1e-7 of d at 1-2, 2-3, 3-5, 5-11 w; the table 9e-5, 5e-6,
    8e-7, 6e-8; measured), so the bounds are that rounding's (measured here 1.3e-4, 8.7e-6
    at 2-3 w, 3.0e-6, 4.5e-7). A table read one node off, or with C2 r² for C2 r⁴, is off
    by > 1e-3 of d; pairs closer than the table's start take the closed form, bit for bit."""
    from squirmsim.fcm import split_rigidity as sr

    _, S = maps(configuration(8), 2e-5)
    table, r0, inv_dr = S._near_table()
    n = 4000
    rng = np.random.default_rng(5)
    r = rng.uniform(start * S.w, S.rc, n)
    r[:20] = rng.uniform(0.3 * S.w, r0, 20)  # closer than the table: the closed form
    u = rng.normal(size=(n, 3))
    Y = np.full((2 * n, 3), 50.0)
    Y[1::2] += r[:, None] * u / np.linalg.norm(u, axis=1)[:, None]
    I, J = np.arange(0, 2 * n, 2), np.arange(1, 2 * n, 2)
    want, got = np.empty((n, 5, 5)), np.empty((n, 5, 5))
    args = (S.w, S.wf, S.xi2, S.eta, S.basis)
    sr._near_blocks(Y, S.box, I, J, *args, want)
    sr._tabulated_near_blocks(Y, S.box, I, J, table, r0, inv_dr, *args, got)
    assert np.array_equal(got[:20], want[:20])
    err = np.abs(got - want).max(axis=(1, 2)) / D_SELF
    assert err[20:].max() < bound, err.max()
    assert np.abs(want).max() > 1e-2 * D_SELF  # blocks large enough that the bound means something


def test_fast_engine_splits_beyond_the_dense_limit():
    """A fast engine with more rigid particles than dense_max_rigid uses the split map and
    solves to the same velocities and stresslets as with the dense map (the CG tolerance)."""
    rng = np.random.default_rng(4)
    nl, ns = 40, 60
    box = np.full(3, 115.0)
    Y = np.concatenate([configuration(nl, seed=5), rng.uniform(0, 115.0, (ns, 3))])
    radii = np.concatenate([np.full(nl, A), np.full(ns, 1.0)])
    large = radii > 2.0
    F = np.zeros((nl + ns, 3))
    F[nl : nl + 10] = rng.normal(size=(10, 3)) * 0.05  # forced tracers: pair terms, forced slots
    kw = dict(rigid=large, rotation=large, tolerance=2e-4)
    dense = FastFCM(box, ETA, radii, large, dense_max_rigid=1000, **kw)
    split = FastFCM(box, ETA, radii, large, dense_max_rigid=10, **kw)
    assert isinstance(dense.coarse.dense_rigidity, DenseRigidity)
    assert isinstance(split.coarse.dense_rigidity, SplitRigidity)
    out = []
    for e in (dense, split):
        e.set_positions(Y)
        sol = e.solve(F=F)
        assert sol.residual <= e.cg_tolerance
        out.append(sol)
    assert rel(out[1].V, out[0].V) <= 2e-4
    assert rel(out[1].S, out[0].S) <= 2e-3


def test_dense_suspension_meets_the_velocity_tolerance():
    """436 squirming rigid spheres in the paper box (15 %, the split map), cold start: the
    velocities within the tolerance of the same engine converged to a 1e-7 residual with
    the dense map. The CG's stop on the strain residual is what this tests: at 10x the
    velocity tolerance it accepted a residual of 1.3e-3 that left 9.0e-4 in V (4.5x the
    tolerance); at 5x, 3.3e-5 (measured)."""
    from squirmsim.physics.squirmers import squirming_modes
    from squirmsim.placement import random_orientations, random_positions

    rng = np.random.default_rng(7)
    nl, ns = 436, 300
    box = np.full(3, L)
    radii = np.concatenate([np.full(nl, A), np.full(ns, 1.0)])
    Y = random_positions(box, radii, rng, gap=1.05)
    p = random_orientations(nl, rng)
    large = radii > 2.0
    H, G, _, _ = squirming_modes(np.full(nl, A), np.full(nl, 150.0), np.full(nl, 75.0), p, ETA)
    Gf = np.zeros((nl + ns, 3, 3))
    Hf = np.zeros((nl + ns, 3))
    Gf[:nl], Hf[:nl] = G, H
    kw = dict(rigid=large, rotation=large, tolerance=2e-4)
    ref = FastFCM(box, ETA, radii, large, dense_max_rigid=1000, **kw)
    ref.coarse.cg_tolerance = 1e-7
    ref.set_positions(Y)
    want = ref.solve(G=Gf, H=Hf)
    e = FastFCM(box, ETA, radii, large, **kw)
    assert isinstance(e.coarse.dense_rigidity, SplitRigidity)
    e.set_positions(Y)
    got = e.solve(G=Gf, H=Hf)
    assert got.residual <= e.cg_tolerance
    assert rel(got.V, want.V) <= 2e-4, rel(got.V, want.V)
