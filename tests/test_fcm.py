"""The FCM engine for rigid passive spheres against independent references.

References: the closed-form periodic self-mobility and unbounded pair mobility of
model.md §2, and the dense lattice sum of tests/reference/lattice.py (continuum FCM,
no grid), which tests/test_reference_oracle.py checks against the closed forms.
Engine tolerance is the default 1e-4 unless a test says otherwise.
"""

import math

import numpy as np
import pytest

from squirmsim.fcm import accuracy
from squirmsim.fcm.engine import FCM
from tests.reference import lattice

ETA = 1.0
TOL = 1e-4


def make(box, radii, rigid=False, tol=TOL, rotation=None, threads=1, grid=None):
    radii = np.atleast_1d(np.asarray(radii, float))
    rigid = np.broadcast_to(rigid, radii.shape)
    need_theta = np.any(rigid) or (rotation is not None and np.any(rotation))
    env = [(accuracy.sigma_delta(radii.min()), False)]
    if need_theta:
        env.append((accuracy.sigma_theta(radii.min()), False))
    box3 = (box,) * 3 if np.isscalar(box) else tuple(box)
    g = grid or accuracy.auto_grid(box3, accuracy.max_spacing(env, tol))
    return FCM(box3, g, ETA, radii, rigid=rigid, rotation=rotation, tolerance=tol, threads=threads)


def rel(a, b):
    return np.abs(np.asarray(a) - np.asarray(b)).max() / np.abs(np.asarray(b)).max()


@pytest.mark.parametrize("a,L", [(1.0, 6.0), (1.0, 12.0), (1.0, 20.0), (2.5, 25.0), (2.5, 40.0)])
def test_self_mobility_periodic_closed_form(a, L):
    e = make(L, [a])
    rng = np.random.default_rng(1)
    mu = lattice.periodic_self_mobility(a, L, ETA)
    for _ in range(4):  # the grid error depends on the sub-grid position: sample several
        e.set_positions(rng.uniform(0, L, (1, 3)))
        F = rng.standard_normal((1, 3))
        V = e.solve(F=F).V
        assert rel(V, mu * F) <= TOL


def test_pair_against_closed_form_large_box():
    """Unbounded pair mobility plus the leading periodic correction -2.837297/(6 pi eta L) I.

    The neglected image terms are O((r/L)^3) relative to the pair term, with a prefactor
    close to Hasimoto's 4 pi/3 (we allow 5); a missing or wrong periodic correction
    (2.837/(6 pi L) ~ 1.5e-2 of the pair term at r = 4a) fails by an order of magnitude.
    """
    a, L = 1.0, 40.0
    e = make(L, [a, a])
    sig = accuracy.sigma_delta(a)
    for r in (2.05, 3.0, 4.0):
        x = np.array([r, 0.3, -0.2]) / np.linalg.norm([r, 0.3, -0.2]) * r * a
        Y = np.array([[10.0, 11.0, 12.0], [10.0, 11.0, 12.0] + x])
        e.set_positions(Y)
        V = e.solve(F=np.array([[0.0, 0.0, 0.0], [0.3, -0.5, 1.0]])).V[0]
        M = lattice.pair_mobility_unbounded(x, a, ETA) - 2.837297 / (6 * math.pi * ETA * L) * np.eye(3)
        ref = M @ np.array([0.3, -0.5, 1.0])
        assert rel(V, ref) < 5 * (r / L) ** 3 + TOL, (r, V, ref)
        assert sig > 0


@pytest.mark.parametrize("radii,r", [((1.0, 1.0), 2.05), ((1.0, 1.0), 6.0), ((1.0, 2.0), 3.1), ((1.0, 2.0), 6.0)])
def test_pair_against_lattice_small_box(radii, r):
    L = 10.0
    e = make(L, radii)
    d = np.array([0.6, -0.48, 0.64]) * r
    Y = np.array([[2.3, 4.1, 5.2], [2.3, 4.1, 5.2] + d])
    F = np.array([[1.0, -0.5, 0.25], [-0.3, 0.8, 0.6]])
    e.set_positions(Y)
    V = e.solve(F=F).V
    ref = lattice.fcm_lattice(L, Y, radii, forces=F, eta=ETA)["V"]
    assert rel(V, ref) <= TOL


def _mobility_matrix(e, Y):
    e.set_positions(Y)
    N = len(Y)
    M = np.zeros((3 * N, 3 * N))
    for j in range(3 * N):
        F = np.zeros((N, 3))
        F.flat[j] = 1.0
        M[:, j] = e.solve(F=F).V.ravel()
    return M


def test_mobility_matrix_symmetric_positive_definite():
    L = 12.0
    radii = [1.0, 1.5, 0.8]
    e = make(L, radii)
    Y = np.array([[1.0, 2.0, 3.0], [3.7, 2.4, 3.1], [2.0, 4.5, 1.5]])
    M = _mobility_matrix(e, Y)
    # the discrete operator is ΔV Jᵀ L J: symmetric to round-off, not just to the tolerance
    assert np.abs(M - M.T).max() <= 1e-12 * np.abs(M).max()
    assert np.linalg.eigvalsh(0.5 * (M + M.T)).min() > 0


def test_translation_invariance():
    """Integer-cell shifts (one particle then straddles the boundary) are exact symmetries of
    the discrete system; a sub-grid shift changes results only by the grid's aliasing,
    below 1e-6 at tolerance 1e-6 and below the tolerance at the default."""
    L = 10.0
    radii = [1.0, 1.3]
    Y = np.array([[0.35, 5.0, 5.0], [2.9, 6.1, 4.4]])
    F = np.array([[1.0, 0.2, -0.3], [0.0, -1.0, 0.5]])
    for tol, bound in ((1e-6, 1e-6), (TOL, TOL)):
        e = make(L, radii, rigid=True, tol=tol)
        h = e.h[0]
        e.set_positions(Y)
        V0 = e.solve(F=F).V
        e.set_positions(Y - np.array([2 * h, 0, 0]))  # particle 0 now straddles x = 0
        assert rel(e.solve(F=F).V, V0) < 1e-12
        for frac in (0.5, 0.37):
            e.set_positions(Y + frac * e.h)
            assert rel(e.solve(F=F).V, V0) <= bound


def test_rigidity_against_lattice():
    L = 10.0
    radii = [1.0, 1.0, 1.5]
    Y = np.array([[2.0, 2.0, 2.0], [4.3, 2.4, 2.1], [3.0, 4.9, 3.3]])
    F = np.array([[0.0, 0.0, -1.0], [0.5, 0.0, 0.0], [0.0, 1.0, 0.3]])
    e = make(L, radii, rigid=True)
    e.set_positions(Y)
    sol = e.solve(F=F)
    assert sol.residual <= e.cg_tolerance
    ref = lattice.rigid_lattice(L, Y, radii, [True] * 3, forces=F, eta=ETA)
    free = lattice.fcm_lattice(L, Y, radii, forces=F, eta=ETA)["V"]
    assert rel(sol.V, ref["V"]) <= TOL
    # rigidity matters here, by much more than the tolerance: the test can tell
    assert rel(free, ref["V"]) > 30 * TOL
    assert rel(sol.S, ref["S"]) < 1e-2
    np.testing.assert_allclose(sol.E, 0.0, atol=10 * e.cg_tolerance * np.abs(ref["S"]).max() * 3 / (20 * math.pi))


def test_hard_case_near_contact_gap_001():
    L = 10.0
    radii = [1.0, 1.0]
    Y = np.array([[4.0, 5.0, 5.0], [6.01, 5.0, 5.0]])
    F = np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
    e = make(L, radii, rigid=True)
    e.set_positions(Y)
    sol = e.solve(F=F)
    ref = lattice.rigid_lattice(L, Y, radii, [True, True], forces=F, eta=ETA)["V"]
    assert np.all(np.isfinite(sol.V))
    assert rel(sol.V, ref) <= TOL


@pytest.mark.slow
def test_hard_case_size_ratio_10():
    L = 24.0
    radii = [5.0, 0.5]
    Y = np.array([[10.0, 10.0, 10.0], [16.0, 10.5, 10.0]])
    F = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]])
    e = make(L, radii, rigid=True)
    e.set_positions(Y)
    sol = e.solve(F=F)
    # |k| sigma_min < 6: the dropped Gaussian products are below exp(-36); keeps the oracle fast
    ref = lattice.rigid_lattice(L, Y, radii, [True, True], forces=F, eta=ETA, kmax_factor=6.0)["V"]
    assert rel(sol.V, ref) <= TOL


def test_hard_case_tiny_box_L_4a():
    """The support is wider than the box here: it wraps and sums the periodic images."""
    a, L = 1.0, 4.0
    e = make(L, [a], rigid=True)
    assert 2 * e.m.max() + 1 > e.stokes.grid[0]
    e.set_positions(np.array([[1.3, 2.2, 0.1]]))
    F = np.array([[0.2, 1.0, -0.4]])
    V = e.solve(F=F).V
    ref = lattice.fcm_lattice(L, [[1.3, 2.2, 0.1]], [a], forces=F, eta=ETA)["V"]
    assert rel(V, ref) <= TOL


def test_hard_case_dense_packing_30_percent():
    """φ = 30 % of rigid spheres: the CG converges to its tolerance (iterations reported)."""
    from squirmsim import placement

    L, a = 12.0, 1.0
    n = int(round(0.30 * L**3 / (4 / 3 * math.pi * a**3)))
    Y = placement.random_positions(L, np.full(n, a), placement.rng_for(7, placement.POSITIONS), gap=1.0)
    e = make(L, np.full(n, a), rigid=True)
    e.set_positions(Y)
    F = np.zeros((n, 3))
    F[:, 2] = -1.0
    F[0] = [3.0, 1.0, 0.0]
    sol = e.solve(F=F)
    print(f"phi=30%: {n} spheres, CG iterations {sol.iterations}, residual {sol.residual:.2e}")
    assert sol.residual <= e.cg_tolerance
    assert sol.iterations < 60


def test_bit_identical_across_thread_counts():
    import numba

    L = 12.0
    radii = [1.0, 2.0, 1.0]
    Y = np.array([[1.0, 2.0, 3.0], [5.0, 6.0, 7.0], [9.0, 1.0, 4.0]])
    F = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    out = []
    for th in (1, 2):
        numba.set_num_threads(min(th, numba.config.NUMBA_NUM_THREADS))
        e = make(L, radii, rigid=True, threads=th)
        e.set_positions(Y)
        out.append(e.solve(F=F).V)
    numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    assert np.array_equal(out[0], out[1])


def test_gaussian_tables_are_the_gaussians():
    """The tables' recurrence (three exponentials a line) against exp at each node, to 1e-12
    of the line's peak (measured 2e-14); withT=False writes neither Θ table nor distances."""
    from squirmsim.fcm import kernels

    rng = np.random.default_rng(4)
    n = 400
    Y = rng.uniform(0, 50, (n, 3))
    sigD = rng.uniform(0.4, 3.0, n)
    sigT = 0.8 * sigD
    h = np.array([0.7, 0.8, 0.75])
    m = np.ceil(4.5 * sigD[:, None] / h).astype(np.int64)
    w = int(2 * m.max() + 1)
    tabD, tabT, dist = np.zeros((n, 3, w)), np.zeros((n, 3, w)), np.zeros((n, 3, w))
    start = np.zeros((n, 3), np.int64)
    grid = np.array([72, 63, 67])
    kernels.gaussian_tables(Y, sigD, sigT, m, h, grid, tabD, tabT, dist, start, np.arange(n))
    for p in range(n):
        for a in range(3):
            k = 2 * m[p, a] + 1
            d = (start[p, a] + np.arange(k)) * h[a] - Y[p, a]
            assert np.array_equal(dist[p, a, :k], d)
            for tab, s in ((tabD, sigD[p]), (tabT, sigT[p])):
                want = np.exp(-0.5 * d * d / s**2) / math.sqrt(2 * math.pi * s**2)
                assert np.abs(tab[p, a, :k] - want).max() <= 1e-12 * want.max()
    tabT[:], dist[:] = np.nan, np.nan
    kernels.gaussian_tables(Y, sigD, sigT, m, h, grid, tabD, tabT, dist, start, np.arange(n), False)
    assert np.isnan(tabT).all() and np.isnan(dist).all()


def _direct_average(e, u, Y):
    """V_p = Σ u(x) Δ_p(x) h³ over each particle's truncated support (the nodes within
    e.m of the nearest, periodic), the Gaussian evaluated by exp at every node: no tables,
    no recurrence, no kernel."""
    h, n = np.asarray(e.h, float), np.asarray(e.stokes.grid)
    V = np.zeros((len(Y), 3))
    for p, y in enumerate(Y):
        s = e.sigD[p]
        nodes = [np.arange(-e.m[p, a], e.m[p, a] + 1) + int(np.floor(y[a] / h[a] + 0.5)) for a in range(3)]
        g = [np.exp(-((j * h[a] - y[a]) ** 2) / (2 * s * s)) / np.sqrt(2 * np.pi * s * s) for a, j in enumerate(nodes)]
        ix, iy, iz = (j % n[a] for a, j in enumerate(nodes))
        block = u[:, ix[:, None, None], iy[None, :, None], iz[None, None, :]]
        V[p] = np.einsum("cijk,i,j,k->c", block, *g) * np.prod(h)
    return V


def test_engine_without_theta_tables_averages_the_same_and_refuses_dipoles():
    """Without Θ tables (the fast method's tracer groups) the velocities are the direct
    quadrature of u against each Gaussian (_direct_average) to 1e-12, as with them."""
    box = 12.0
    Y = np.random.default_rng(5).uniform(0, box, (6, 3))
    a, b = make(box, [1.0] * 6), make(box, [1.0] * 6)
    b.theta_tables = False
    for e in (a, b):
        e.set_positions(Y)
    u = a._flow(F=np.random.default_rng(6).normal(size=(6, 3)))
    want = _direct_average(a, u, Y)
    assert rel(b.average_velocity(u), want) < 1e-12
    assert rel(a.average_velocity(u), want) < 1e-12
    with pytest.raises(ValueError, match="without Θ tables"):
        b.spread(S=np.ones((6, 3, 3)))
    with pytest.raises(ValueError, match="without Θ tables"):
        b.average(u, needV=np.ones(6, bool), needM=np.ones(6, bool))
