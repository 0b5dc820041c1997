"""solver.method = "fast" (fcm/fast.py): exactness against the lattice oracle and the full
model, the Brownian split, and the refusals.

References: tests/reference/lattice.py (continuum FCM, exact to ~1e-10), the full engine
(method = "fcm") on its own grid, and the closed-form periodic self-mobility (model.md §2).
"""

from __future__ import annotations

import math

import numba
import numpy as np
import pytest

from squirmsim.fcm import fast_pairs
from squirmsim.fcm.fast import FastFCM, classify
from squirmsim.integrate import steppers
from squirmsim.model import Model
from squirmsim.scene_types import SceneError
from tests import test_brownian as tb
from tests.reference import lattice

ETA = 1.0
TOL = 1e-4


def rel(a, b):
    return np.abs(np.asarray(a) - np.asarray(b)).max() / np.abs(np.asarray(b)).max()


# ------------------------------------------------------------------ pair corrections


def test_correction_continuous_at_contact_and_decays():
    """C(x) -> C(0) (the closed-form self term) as r -> 0, and it is short-ranged.

    The closed form at r = 0 is a separate branch; a wrong constant there (e.g. the
    point-dipole instead of the regularised one) differs from the r -> 0 limit by O(1).
    The far decay checks the dipole cancels the 1/r^3 tail: without it |C| 8πηr would
    tend to (Σ² - σ²)/r² ~ 5e-2 at r = 10, not below 1e-5.
    """
    s, S, sj = 0.564, 2.3, 0.564
    w1, w2, c = math.hypot(s, sj), math.hypot(S, sj), 0.5 * (S**2 - s**2)
    C0 = np.zeros((3, 3))
    C1 = np.zeros((3, 3))
    fast_pairs.correction(0.0, 0.0, 0.0, w1, w2, c, ETA, C0)
    fast_pairs.correction(1e-3, 2e-3, -1e-3, w1, w2, c, ETA, C1)
    assert np.abs(C1 - C0).max() < 1e-5 * abs(C0[0, 0])

    # self term (docs/fast_method.md, "Pair corrections and the self term"):
    # A0(w1) - A0(w2) - (Σ² - σ²) sqrt(2π)/(12 π² η w2³)
    def a0(w):
        return 1.0 / (3.0 * math.sqrt(2.0 * math.pi) * math.pi * ETA * w)

    ref = a0(w1) - a0(w2) - (S**2 - s**2) * math.sqrt(2 * math.pi) / (12 * math.pi**2 * ETA * w2**3)
    assert abs(C0[0, 0] - ref) < 1e-12 * abs(ref)
    assert fast_pairs.correction_norm(12.0, w1, w2, c, ETA) * 8 * math.pi * ETA * 12.0 < 1e-4
    assert fast_pairs.correction_norm(6.0, w1, w2, c, ETA) * 8 * math.pi * ETA * 6.0 > 1e-2


def test_radial_tables_are_the_closed_form():
    """The pair corrections' velocities from the tables (four-point Lagrange on 200 nodes a
    width) against the closed form at 2000 random separations from 0 to the cut-off, two
    source and two target widths: within 1e-9 of |C(0)| (measured 5e-11); a table one
    node off in r misses by > 1e-4."""
    rng = np.random.default_rng(12)
    S2 = 2.3**2
    sig_src = np.array([0.564, 0.8])
    c = 0.5 * (S2 - sig_src**2)
    sigD = np.array([0.564, 2.82])
    tables = fast_pairs._tables(sig_src, c, S2, sigD, 14.0, ETA)
    worst = 0.0
    C, C0 = np.zeros((3, 3)), np.zeros((3, 3))
    for _ in range(2000):
        q, j = rng.integers(2), rng.integers(2)
        x = rng.normal(size=3)
        x *= rng.uniform(1e-3, 14.0) / np.linalg.norm(x)
        F = rng.normal(size=(2, 3))
        V = np.zeros((2, 3))
        fast_pairs._add_tabulated(*x, q, j, F, V, tables)
        w1, w2 = math.hypot(sig_src[q], sigD[j]), math.sqrt(S2 + sigD[j] ** 2)
        fast_pairs.correction(*x, w1, w2, c[q], ETA, C)
        fast_pairs.correction(0.0, 0.0, 0.0, w1, w2, c[q], ETA, C0)
        worst = max(worst, np.abs(V[j] - C @ F[q]).max() / (abs(C0[0, 0]) * np.abs(F[q]).max()))
    assert worst < 1e-9, worst
    src_class, tgt_class, a, b, inv_dr = tables
    shifted = (src_class, tgt_class, np.roll(a, 1, axis=2), b, inv_dr)
    V, W = np.zeros((1, 3)), np.zeros((1, 3))
    F = np.array([[1.0, 0.0, 0.0]])
    fast_pairs._add_tabulated(1.5, 0.0, 0.0, 0, 0, F, V, tables)
    fast_pairs._add_tabulated(1.5, 0.0, 0.0, 0, 0, F, W, shifted)
    assert abs(V - W).max() > 1e-4 * abs(V).max()


@pytest.mark.parametrize("direct", [True, False])  # the direct search and the cell list
def test_pair_corrections_add_the_images_a_short_edge_brings_within_the_cut_off(direct):
    """A box whose z edge (7) is shorter than twice the cut-off (6): besides the minimum
    image, the image one period away in z lies within it for pairs ~3.5 apart in z. The
    corrections against a brute-force sum over every image n in -2..2 per axis within each
    target's cut-off, to 1e-10 (the velocities come from the radial tables: measured
    1.5e-12); the minimum image alone misses it by > 1 %."""
    rng = np.random.default_rng(11)
    box = np.array([20.0, 20.0, 7.0])
    n = 24
    Y = rng.uniform(0, 1, (n, 3)) * box
    src = np.arange(8)  # forced small particles; the rest are targets too
    F = rng.normal(size=(src.size, 3))
    s, S = 0.564, 2.3
    sig = np.full(n, s)
    c = np.full(src.size, 0.5 * (S**2 - s**2))
    rc = np.where(np.arange(n) % 2 == 0, 6.0, 4.5)  # two target classes, both > 3.5

    def run(offsets=None):
        V, M = np.zeros((n, 3)), np.zeros((n, 3, 3))
        real = fast_pairs.image_offsets
        if offsets is not None:
            fast_pairs.image_offsets = lambda b, r: offsets
        try:
            fast_pairs.pair_corrections(
                Y,
                box,
                src,
                F,
                sig[src],
                c,
                S**2,
                sig,
                sig,
                np.zeros(n, bool),
                rc,
                ETA,
                V,
                M,
                direct_search_pairs=10**9 if direct else 0,
            )
        finally:
            fast_pairs.image_offsets = real
        return V

    want = np.zeros((n, 3))
    C = np.zeros((3, 3))
    w1, w2 = math.hypot(s, s), math.hypot(S, s)
    shifts = [np.array(k) * box for k in np.ndindex(5, 5, 5)]
    for q, i in enumerate(src):
        fast_pairs.correction(0.0, 0.0, 0.0, w1, w2, c[q], ETA, C)
        want[i] += C @ F[q]
        for j in range(n):
            for sh in shifts:
                x = Y[j] - Y[i] + sh - 2 * box
                r = np.sqrt(x @ x)
                if j != i and r < rc[j] or (j == i and 0 < r < rc[j]):
                    fast_pairs.correction(*x, w1, w2, c[q], ETA, C)
                    want[j] += C @ F[q]
    got = run()
    assert rel(got, want) < 1e-10
    assert rel(run(np.zeros((1, 3))), want) > 1e-2
    assert fast_pairs.image_offsets(box, 6.0).shape == (3, 3)  # (0, 0, 0) and ±7 ẑ
    with pytest.raises(ValueError, match="below the shortest edge"):
        fast_pairs.image_offsets(box, 7.5)


def test_cell_search_gathers_what_the_list_scatters():
    """pair_corrections' cell search, each target gathering its sources in parallel (fused,
    the default), against the same search listing the sources' neighbours first and
    scattering (fused=False): the same V and M to 1e-14 (one sum in another order), for
    two target classes (cut-offs 6 and 4.5), sources among both and targets that need
    moments; both against the direct search over every pair to 1e-12 (a pair missed or
    counted twice misses by > 1e-3); and the gather bit for bit at 1 and 2 threads."""
    rng = np.random.default_rng(12)
    box = np.array([40.0, 36.0, 32.0])
    n = 400
    Y = rng.uniform(0, 1, (n, 3)) * box
    src = np.sort(rng.choice(n, 60, replace=False))
    F = rng.normal(size=(src.size, 3))
    s, S = 0.564, 2.3
    sig = np.full(n, s)
    c = np.full(src.size, 0.5 * (S**2 - s**2))
    rc = np.where(np.arange(n) % 3 == 0, 6.0, 4.5)
    needM = np.arange(n) % 5 == 0

    def run(**kw):
        V, M = np.zeros((n, 3)), np.zeros((n, 3, 3))
        args = (Y, box, src, F, sig[src], c, S**2, sig, sig, needM, rc, ETA, V, M)
        fast_pairs.pair_corrections(*args, **kw)
        return V, M

    fused, listed = run(direct_search_pairs=0), run(direct_search_pairs=0, fused=False)
    direct = run(direct_search_pairs=10**9)
    assert all(fast_pairs.cell_counts(box, cut, n).min() >= 3 for cut in (4.5, 6.0))  # the cells' path
    assert rel(fused[0], listed[0]) < 1e-14 and rel(fused[1], listed[1]) < 1e-14
    threads = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = run(direct_search_pairs=0)
        numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
        many = run(direct_search_pairs=0)
    finally:
        numba.set_num_threads(threads)
    assert all(np.array_equal(a, b) for a, b in zip(one + many, fused + fused))
    assert rel(fused[0], direct[0]) < 1e-12 and rel(fused[1], direct[1]) < 1e-12
    assert np.abs(fused[1]).max() > 0
    F[0] = 0.0  # one source's pairs left out: what a missed neighbourhood would do
    assert rel(run(direct_search_pairs=0)[0], fused[0]) > 1e-3


# ------------------------------------------------------------- deterministic, oracle

L_OR = 24.0
R_OR = np.array([2.5, 2.5, 0.5, 0.5, 0.5, 0.5])
Y_OR = np.array([[5, 5, 5], [12, 13, 9], [5, 5, 8.2], [12.5, 13, 12.6], [18, 18, 18], [19.2, 18.3, 18.1]], float)
F_OR = np.array([[0, 0, 0], [0, 0, 0.5], [0.3, -0.2, 1.0], [1, 0.5, -0.4], [0.2, 0.1, 0.3], [0, 0, 0]], float)
P_OR = np.array([[0, 0, 1], [1, 0, 0]] + [[0, 0, 1]] * 4, float)
U_OR = np.array([10.0, 8.0, 0, 0, 0, 0])
B_OR = np.array([0.5, -0.5, 0, 0, 0, 0])


@pytest.fixture(scope="module")
def oracle():
    """Two rigid squirmers (a puller, a pusher, one forced), two forced tracers in contact
    with them (3.2 and 3.6 from the centres: a + a_t = 3), a forced tracer touching a free
    one (r = 1.24), one free tracer near it."""
    large = R_OR > 1
    return lattice.squirmer_lattice(L_OR, Y_OR, R_OR, U_OR, B_OR, P_OR, large, forces=F_OR, eta=ETA)


def fast_solve(grid=None, pair_cutoff=None):
    large = R_OR > 1
    kw = dict(rigid=large, rotation=large, squirms=large, tolerance=TOL, grid=grid, pair_cutoff=pair_cutoff)
    e = FastFCM((L_OR,) * 3, ETA, R_OR, large, **kw)
    modes = lattice.squirmer_modes(R_OR[:2], U_OR[:2], B_OR[:2] * 1.5 * U_OR[:2], P_OR[:2], ETA)
    G = np.zeros((6, 3, 3))
    H = np.zeros((6, 3))
    K = np.zeros((6, 3, 3))
    G[:2], H[:2], K[:2] = modes["G"], modes["H"], modes["K"]
    e.set_positions(Y_OR)
    sol = e.solve(F=F_OR, G=G, H=H, K=K)
    V = sol.V.copy()
    V[:2] += U_OR[:2, None] * P_OR[:2] - modes["W"]
    return e, sol, V


@pytest.mark.slow
def test_fast_matches_oracle(oracle):
    """Every velocity within the tolerance of the continuum FCM (measured 6e-6 at 1e-4),
    swimmer rotation as the full engine gets it (measured 2.4e-4 of max|Ω|; the full
    engine on its 84³ grid: 1.3e-4), strains of the rigid squirmers meet K to the CG
    tolerance with the tracers' contact forces included."""
    e, sol, V = fast_solve()
    assert e.grid[0] < 84  # the full model needs 84³ here
    assert rel(V, oracle["V"]) <= TOL
    assert rel(V[2:], oracle["V"][2:]) <= TOL  # the tracers on their own scale too
    assert rel(sol.Omega[:2], oracle["Omega"][:2]) <= 5 * TOL
    assert rel(sol.S[:2], oracle["S"][:2]) < 1e-2


def test_pair_corrections_are_needed(oracle):
    """Without the short-range pair terms (self term kept) the same scene misses by far
    more than the tolerance (14x): the oracle test can tell a correct correction from none."""
    _, _, V = fast_solve(pair_cutoff=1e-9)
    assert rel(V[2:], oracle["V"][2:]) > 10 * TOL  # measured 1.4e-3; the free tracer beside a forced one: 5 %


def test_pair_cutoff_per_target_drops_only_what_is_below_the_tolerance():
    """Each target's pair corrections end at its own cut-off (a tracer's at 12.3 µm, a
    squirmer's at 18.2 µm for the paper's radii, tolerance 2e-4): against every pair within
    the largest cut-off, on 2 000 tracers, 400 of them forced, around 6 squirmers, the
    velocities and moments move by less than a tenth of the tolerance of their largest, and
    by something (the tracer pairs beyond 12.3 µm were summed before)."""
    rng = np.random.default_rng(3)
    box = np.full(3, 60.0)
    radii = np.concatenate([np.full(6, 5.0), np.full(2000, 1.0)])
    large = radii > 2
    Y = rng.uniform(0, 60.0, (radii.size, 3))
    kw = dict(rigid=large, rotation=large, tolerance=2e-4)
    e = FastFCM(box, 1e-3, radii, large, **kw)
    big = FastFCM(box, 1e-3, radii, large, pair_cutoff=e.pair_cutoff, **kw)
    rc_tracer, rc_large = np.unique(np.round(e.pair_cutoffs[~large], 9)), np.unique(np.round(e.pair_cutoffs[large], 9))
    assert rc_tracer.size == 1 and rc_large.size == 1
    assert rc_tracer[0] < 0.75 * e.pair_cutoff and rc_large[0] == pytest.approx(e.pair_cutoff)
    Fs = np.zeros((2000, 3))
    forced = np.zeros(2000, bool)
    forced[rng.choice(2000, 400, replace=False)] = True
    Fs[forced] = rng.normal(size=(400, 3)) * 0.1
    out = []
    for engine in (e, big):
        engine.set_positions(Y)
        out.append(engine._pair_terms(Fs, forced))
    (V, M), (Vb, Mb) = out
    assert 0 < np.abs(V - Vb).max() <= 0.1 * 2e-4 * np.abs(Vb).max()
    assert np.abs(M - Mb).max() <= 0.1 * 2e-4 * np.abs(Mb).max()


def test_grid_criterion_is_needed(oracle):
    """On FCM's own criterion grid (24³ here) the band edge of the large envelopes, weighted by
    the tracers' ĝ_s ~ 1 instead of a second Gaussian, costs more than the tolerance (6.5e-4
    measured): the single-Gaussian criterion of fast_spacing (30³) is what meets it."""
    _, _, V = fast_solve(grid=(24, 24, 24))
    assert rel(V[2:], oracle["V"][2:]) > 2 * TOL


# ------------------------------------------------------------------ against method=fcm


def scene_pair(kT=0.0, steps=2, seed=3, extra_tracers=30):
    """Two rigid squirmers and tracers, some in contact with them (barrier forces on)."""
    rng = np.random.default_rng(seed)
    L = 30.0
    sq = np.array([[8.0, 8.0, 8.0], [20.0, 19.0, 16.0]])
    tr = [
        sq[0] + 3.3 * np.array([0.0, 0.0, 1.0]),
        sq[0] + 3.35 * np.array([1.0, 0.0, 0.0]),
        sq[1] + 3.3 * np.array([0.0, 0.6, 0.8]),
    ]
    while len(tr) < 3 + extra_tracers:
        y = rng.uniform(0, L, 3)
        d = np.linalg.norm((np.vstack([sq, tr]) - y + L / 2) % L - L / 2, axis=1)
        if d[:2].min() > 4.0 and d[2:].min() > 2.0:
            tr.append(y)
    species = [
        {
            "name": "squirmer",
            "radius": 2.5,
            "positions": sq,
            "swim_speed": 10.0,
            "beta": 0.5,
            "rigid": True,
            "orientations": [[0, 0, 1], [1, 0, 0]],
        },
        {"name": "tracer", "radius": 0.75, "positions": np.array(tr), "rigid": False, "force": [0.0, 0.0, 0.05]},
    ]
    return {
        m: _with_method(
            tb.scene(L, species, kT=kT, dt=1e-3, steps=steps, seed=seed, tolerance=TOL, steric={"enabled": True}), m
        )
        for m in ("fcm", "fast")
    }


def _with_method(scene, method):
    scene.solver.method = method
    return scene


@pytest.fixture(scope="module")
def pair_models():
    sc = scene_pair()
    return sc, {m: Model(s, threads=2) for m, s in sc.items()}


def test_fast_matches_full_model(pair_models):
    """Model velocities, fast vs fcm, with forced tracers (external force on all of them,
    barrier contacts with both rigid squirmers): within the tolerance of the full model's
    own error budget (both are within TOL of the continuum), on a grid 42³ against 70³."""
    sc, models = pair_models
    Y = np.concatenate([s.positions for s in sc["fcm"].species])
    p = np.zeros((len(Y), 3))
    p[:2] = [[0, 0, 1], [1, 0, 0]]
    out = {m: mod.velocities(Y, p, 0.0) for m, mod in models.items()}
    assert models["fast"].grid[0] < 0.65 * models["fcm"].grid[0]  # 42 vs 70 here
    assert models["fast"].barrier.forces(Y)[2:5].any()
    assert rel(out["fast"][0], out["fcm"][0]) <= 2 * TOL
    # rotation on its natural scale U/a (|Ω| itself is 5e-4 U/a here: measured 2.3e-6 apart)
    assert np.abs(out["fast"][1][:2] - out["fcm"][1][:2]).max() <= TOL * 10.0 / 2.5


def test_measured_plans_give_the_estimate_plans_velocities():
    """fft_planning = "measure" (unnormalised slab transforms, the paper scenes' setting):
    the fast engine's velocities, deterministic and of the random flow at both stages, are
    the estimate plans' to round-off (a missing 1/N on the filtered round trip would be 10^5)."""
    out = {}
    for planning in ("estimate", "measure"):
        sc = scene_pair(kT=1e-3, extra_tracers=5)["fast"]
        sc.solver.fft_planning = planning
        model = Model(sc, threads=1)
        Y = np.concatenate([s.positions for s in sc.species])
        p = np.zeros((len(Y), 3))
        p[:2] = [[0, 0, 1], [1, 0, 0]]
        f = model.random_flow(4)
        out[planning] = (
            model.noise_velocity(Y, f),
            model.velocities(Y, p, 0.0, background=f)[0],
            model.velocities(Y, p, 0.0)[0],
        )
    for a, b in zip(out["estimate"], out["measure"]):
        assert rel(b, a) < 1e-9


# ---------------------------------------------------------------------------- Brownian

L_BR = 14.0
R_BR = np.array([1.5, 1.5] + [0.3] * 6)
Y_BR = np.array(
    [
        [2.0, 2.0, 2.0],
        [5.2, 3.0, 2.5],
        [2.0, 2.0, 4.3],
        [5.0, 5.5, 5.0],
        [9.0, 9.0, 9.0],
        [11.0, 3.0, 7.0],
        [3.0, 11.0, 12.0],
        [7.5, 7.0, 12.0],
    ]
)
N_BR = 3000


@pytest.fixture(scope="module")
def brownian_samples():
    large = R_BR > 1
    e = FastFCM((L_BR,) * 3, ETA, R_BR, large, tolerance=TOL)
    M = tb.mobility(e, Y_BR)
    rf = e.random_flow(1.0, 1.0, 77)
    e.set_positions(Y_BR)
    X = np.empty((N_BR, 3 * len(Y_BR)))
    for s in range(N_BR):
        X[s] = e.average(rf.draw(s))[0].ravel()
    return e, M, X * math.sqrt(0.5)  # sqrt(dt / 2kT): covariance must be the mobility


@pytest.mark.slow
def test_large_particles_fdt(brownian_samples):
    """Large particles on the fast grid: <ṼṼᵀ> dt/2kT = the same engine's mobility (the
    normalisation checks of test_brownian on the large block; power as stated there:
    18000 whitened values, SE 1.05 %, a 5 % error fails at 4.8 SE)."""
    e, M, X = brownian_samples
    idx = np.concatenate([3 * i + np.arange(3) for i in e.il])
    tb._normalisation_checks(M[np.ix_(idx, idx)], X[:, idx])


def test_small_particles_self_diffusion_and_cross_correlation(brownian_samples):
    """Small particles: variance = exact periodic self-mobility (model.md §2), the grid's
    share plus the independent remainder; small-large covariance = the mobility (exact:
    the large envelopes band-limit it).

    Power: 18000 samples of the small self-variance (SE 1.05 %), bound 4 SE, a missing
    remainder (grid share m_s/μ_s printed) or a wrong amplitude fails by far more; each
    small-large entry within 4.5 SE of M.
    """
    e, M, X = brownian_samples
    mu, m = e.small_mobility
    print(f"\n  grid share of the small self-mobility m_s/mu_s = {float(m[0] / mu[0]):.3f}")
    ref = lattice.periodic_self_mobility(0.3, L_BR, ETA)
    assert abs(mu[0] - ref) < 1e-6 * ref
    ids = np.concatenate([3 * i + np.arange(3) for i in e.isml])
    var = np.mean(X[:, ids] ** 2) / ref
    se = math.sqrt(2.0 / (N_BR * ids.size))
    assert abs(var - 1.0) < 4 * se, (var, se)
    assert m[0] / mu[0] < 1 - 10 * se  # the remainder is resolved by this test
    il = np.concatenate([3 * i + np.arange(3) for i in e.il])
    _, z = tb.cov_z(X, 0.5 * (M + M.T))
    assert np.abs(z[np.ix_(ids, il)]).max() < 4.5


def test_small_increments_shared_by_both_stages():
    """The drifter and the corrector of one step see the same small-particle increment
    (keyed on (seed, step, stream)); a new step draws a new one; a redraw is identical."""
    sc = scene_pair(kT=1e-3, extra_tracers=5)["fast"]
    model = Model(sc, threads=1)
    Y = np.concatenate([s.positions for s in sc.species])
    f = model.random_flow(4)
    a = model.noise.small.copy()
    V0 = model.noise_velocity(Y, f)
    model.random_flow(5)
    assert not np.allclose(model.noise.small, a)
    f = model.random_flow(4)
    assert np.array_equal(model.noise.small, a)
    e = model.engine
    ns = e.isml
    # the increments enter both stages: remove them and the spectral part is what is left
    e.noise = None
    V0b = e.average(f)[0]
    e.noise = model.noise
    # the two solves round apart at the velocities' scale (6e-14 of 0.6 on an AMD EPYC),
    # so that sets the tolerance; a missing or redrawn increment is off by ~|a| ~ 0.06
    atol = 1e-12 * np.abs(V0[ns]).max()
    assert atol < 1e-9 * np.abs(a).max()
    assert np.allclose(V0[ns] - V0b[ns], a, rtol=0, atol=atol)
    assert np.array_equal(V0[e.il], V0b[e.il])
    p = np.zeros((len(Y), 3))
    p[:2] = [[0, 0, 1], [1, 0, 0]]
    Ym = Y + 1e-3 * V0
    model.S[:] = 0.0
    model.restore_predictor({})  # the same warm start (no extrapolation) for both solves
    V1 = model.velocities(Ym, p, 0.0, background=f)[0]
    e.noise = None
    model.S[:] = 0.0
    model.restore_predictor({})
    V1b = model.velocities(Ym, p, 0.0, background=f)[0]
    e.noise = model.noise
    assert np.allclose(V1[ns] - V1b[ns], a, rtol=0, atol=1e-9 * np.abs(a).max())


def test_fast_run_steps(tmp_path):
    """A Brownian fast run through the stepper: finite, bit-identical on a rerun and for
    1 and 2 threads (deterministic FFTW_ESTIMATE plans, kernels summing in a fixed order)."""
    sc = scene_pair(kT=1e-3, extra_tracers=5)["fast"]
    Y0 = np.concatenate([s.positions for s in sc.species])
    p0 = np.tile([0.0, 0.0, 1.0], (len(Y0), 1))
    p0[1] = [1, 0, 0]
    outs = []
    for threads in (1, 1, 2):
        model = Model(sc, threads=threads)
        Y, p = Y0.copy(), p0.copy()
        for n in range(3):
            Y, p, _ = steppers.drifter_corrector(model, Y, p, n, sc.time.dt)
        outs.append(Y)
    assert np.all(np.isfinite(outs[0]))
    assert np.array_equal(outs[0], outs[1])
    assert np.array_equal(outs[0], outs[2])


# ------------------------------------------------ no large species: solver.fast_width

L_TR = 16.0
R_TR = np.full(7, 0.5)
Y_TR = np.array(
    [[3, 3, 3], [4.05, 3, 3], [8, 9, 10], [8.3, 9.6, 10.8], [13, 4, 12], [4, 13, 8], [12, 12, 3]], float
)  # two pairs in contact (r = 1.05 and 1.04 for a + a = 1), the rest 6-11 apart
F_TR = np.array(
    [[0, 0, 1], [0.5, -0.2, 0.3], [0, 0, 0], [-0.4, 0.1, 0.6], [0.2, 0.2, -0.2], [0, 0, 0], [0, 0, 0]], float
)
W_TR = 1.2  # Σ, the width solver.fast_width gives: 4.3 times the tracers' σ_Δ


def tracers_alone(**kw):
    return FastFCM((L_TR,) * 3, ETA, R_TR, np.zeros(R_TR.size, bool), tolerance=TOL, width=W_TR, **kw)


@pytest.fixture(scope="module")
def tracer_mobility():
    e = tracers_alone()
    return e, tb.mobility(e, Y_TR)


def test_tracers_alone_meet_the_lattice_oracle(tracer_mobility):
    """No rigid or swimming particle: Σ = solver.fast_width sets the grid (20³ here, where
    the full model needs 56³). Forced tracers, two pairs in contact, against the continuum
    FCM's lattice sum: within the tolerance (measured 2.2e-6 at 1e-4); without the pair
    corrections 9.7e-2, so the test tells them apart. The mobility is symmetric to the
    tolerance (measured 1.6e-6) and positive definite."""
    from squirmsim.fcm import accuracy

    e, M = tracer_mobility
    full = accuracy.auto_grid((L_TR,) * 3, accuracy.max_spacing([(accuracy.sigma_delta(0.5), False)], TOL))
    assert full[0] == 56 and e.grid[0] < 0.5 * full[0] and e.Sigma == W_TR and e.il.size == 0
    ref = lattice.fcm_lattice(L_TR, Y_TR, R_TR, forces=F_TR, eta=ETA)["V"]
    e.set_positions(Y_TR)
    assert rel(e.solve(F=F_TR).V, ref) <= TOL
    bare = tracers_alone(pair_cutoff=1e-9)
    bare.set_positions(Y_TR)
    assert rel(bare.solve(F=F_TR).V, ref) > 100 * TOL
    assert np.abs(M - M.T).max() <= TOL * np.abs(M).max()
    assert np.linalg.eigvalsh(0.5 * (M + M.T)).min() > 0


def test_tracers_alone_brownian_split(tracer_mobility):
    """The split without large particles: each tracer's variance is the exact periodic
    self-mobility (the grid's share, 0.917 here, plus the independent remainder), and the
    covariance of tracers 6-11 apart (beyond the pair terms' reach: the grid carries it
    all) is the mobility.

    Power: 3000 samples of 21 components (SE 0.56 %, bound 4 SE; the components are not
    independent, so the true SE is somewhat larger: measured +2.1 SE); a missing remainder
    is 15 SE off. Each far-pair entry within 4.5 SE of M (measured max 3.0 over 171).
    """
    e, M = tracer_mobility
    rf = e.random_flow(1.0, 1.0, 77)
    e.set_positions(Y_TR)
    n = 3000
    X = np.array([e.average(rf.draw(s))[0].ravel() for s in range(n)]) * math.sqrt(0.5)
    mu, m = e.small_mobility
    ref = lattice.periodic_self_mobility(0.5, L_TR, ETA)
    assert np.allclose(mu, ref, rtol=1e-6)
    se = math.sqrt(2.0 / X.size)
    assert abs(np.mean(X**2) / ref - 1.0) < 4 * se
    assert m[0] / mu[0] < 1 - 10 * se
    _, z = tb.cov_z(X, 0.5 * (M + M.T))
    d = np.linalg.norm((Y_TR[:, None] - Y_TR[None] + L_TR / 2) % L_TR - L_TR / 2, axis=2)
    far = [(i, j) for i in range(R_TR.size) for j in range(i + 1, R_TR.size) if d[i, j] > 5]
    assert len(far) == 19
    assert max(np.abs(z[3 * i : 3 * i + 3, 3 * j : 3 * j + 3]).max() for i, j in far) < 4.5


def test_fast_width_is_for_scenes_without_large_species(tmp_path):
    """solver.fast_width: "auto" by default and kept through the resolved scene; a length
    runs a tracers-only scene on its grid (validate says what set it); refused, by key, with
    a rigid or swimming species present, and as a string other than "auto"."""
    from click.testing import CliRunner

    from squirmsim import cli
    from squirmsim.scene import parse_scene, scene_to_toml

    head = "[domain]\nbox = 30.0\n[fluid]\nviscosity = 1.0\n[thermal]\nkT = 0.001\n"
    tr = '[[species]]\nname = "tr"\nradius = 0.75\ncount = 10\nrigid = false\n'
    tail = '[time]\ndt = 0.01\nsteps = 2\n[output]\npath = "o.h5"\n[solver]\nmethod = "fast"\n'
    assert parse_scene(head + tr + tail).solver.fast_width is None
    sc = parse_scene(head + tr + tail + "fast_width = 2.0\n")
    assert sc.solver.fast_width == 2.0
    assert parse_scene(scene_to_toml(sc)).solver.fast_width == 2.0
    assert 'fast_width = "auto"' in scene_to_toml(parse_scene(head + tr + tail))
    scene = tmp_path / "s.toml"
    scene.write_text(head + tr + tail + "fast_width = 2.0\n")
    r = CliRunner().invoke(cli.main, ["validate", str(scene)])
    assert r.exit_code == 0, r.output
    assert "set by solver.fast_width = 2" in r.output and "spectrally coupled: tr" in r.output
    sq = '[[species]]\nname = "sq"\nradius = 2.5\ncount = 1\nrigid = true\n'
    for bad, words in ((sq + tr, "'sq' sets the fast method's width"), (tr, 'must be "auto" or a positive')):
        scene.write_text(head + bad + tail + ("fast_width = 2.0\n" if "sq" in bad else 'fast_width = "x"\n'))
        r = CliRunner().invoke(cli.main, ["validate", str(scene)])
        lines = r.output.strip().splitlines()
        assert r.exit_code == 2 and len(lines) == 1, r.output
        assert "solver.fast_width" in lines[0] and words in lines[0], r.output


def test_tracers_alone_in_a_film_match_the_full_model():
    """A film between stress-free walls (fcm.walls: the fast engine on the doubled box) with
    tracers alone, all forced towards a wall: the fast method on solver.fast_width's grid
    gives the full model's velocities to within twice the tolerance (both are within it of
    the continuum)."""
    from squirmsim.scene import parse_scene

    text = (
        '[domain]\nbox = [30.0, 30.0, 10.0]\nwalls = "stress-free"\n[fluid]\nviscosity = 1.0\n'
        '[[species]]\nname = "tr"\nradius = 0.75\ncount = 10\nrigid = false\nforce = [0.05, 0.0, 0.1]\n'
        '[time]\ndt = 0.01\nsteps = 2\nseed = 4\n[output]\npath = "o.h5"\n'
        '[solver]\nmethod = "fast"\nfast_width = 2.0\n'
    )
    sc = parse_scene(text)
    Y = np.concatenate([s.positions for s in sc.species])
    p = np.tile([0.0, 0.0, 1.0], (len(Y), 1))
    fast = Model(sc, threads=1)
    V = fast.velocities(Y, p, 0.0)[0]
    sc.solver.method = "fcm"
    full = Model(sc, threads=1)
    assert fast.engine.inner.grid[0] < 0.5 * full.grid[0]
    assert rel(V, full.velocities(Y, p, 0.0)[0]) <= 2 * TOL


# ---------------------------------------------------------------------------- refusals


def test_classify_names_species_and_refuses():
    assert classify([("sq", 5.0, True, True), ("tr", 1.0, False, False)]) == (["sq"], ["tr"])
    with pytest.raises(ValueError, match="rigid or swimming species.*solver.fast_width"):
        classify([("tr", 1.0, False, False)])
    assert classify([("tr", 1.0, False, False)], width=2.0) == ([], ["tr"])
    with pytest.raises(ValueError, match="fast_width.*'sq' sets the width"):
        classify([("sq", 5.0, True, True), ("tr", 1.0, False, False)], width=2.0)
    with pytest.raises(ValueError, match="'tr' is small.*rigid"):
        classify([("sq", 5.0, True, True), ("tr", 1.0, True, False)])
    with pytest.raises(ValueError, match="'tr' is small.*swimming"):
        classify([("sq", 5.0, True, True), ("tr", 1.0, False, True)])


def test_fast_without_large_species_is_a_scene_error():
    sc = tb.scene(20.0, [{"name": "tracer", "radius": 0.5, "count": 4, "rigid": False}], kT=0.0, dt=1e-3, steps=1)
    sc.solver.method = "fast"
    with pytest.raises(SceneError, match="solver.method"):
        Model(sc)


@pytest.mark.parametrize(
    "species, words",
    [
        ('[[species]]\nname = "tracer"\nradius = 0.5\ncount = 4\nrigid = false\n', "rigid or swimming species"),
        (
            (
                '[[species]]\nname = "sq"\nradius = 2.5\ncount = 1\nrigid = true\nswim_speed = 1.0\n'
                '[[species]]\nname = "bead"\nradius = 0.5\ncount = 2\nrigid = true\n'
            ),
            "'bead' is small",
        ),
    ],
)
def test_cli_refuses_fast_in_one_line(tmp_path, species, words):
    from click.testing import CliRunner

    from squirmsim import cli

    scene = tmp_path / "s.toml"
    scene.write_text(
        "[domain]\nbox = 30.0\n[fluid]\nviscosity = 1.0\n"
        + species
        + '[time]\ndt = 0.01\nsteps = 2\n[output]\npath = "o.h5"\n[solver]\nmethod = "fast"\n'
    )
    for cmd in ("validate", "run"):
        r = CliRunner().invoke(cli.main, [cmd, str(scene)])
        assert r.exit_code == 2, r.output
        lines = r.output.strip().splitlines()
        assert len(lines) == 1 and "solver.method" in lines[0] and words in lines[0], r.output
    assert not (tmp_path / "o.h5").exists()


def test_validate_names_species_grids_and_approximation(tmp_path):
    from click.testing import CliRunner

    from squirmsim import cli

    scene = tmp_path / "s.toml"
    scene.write_text(
        "[domain]\nbox = 30.0\n[fluid]\nviscosity = 1.0\n[thermal]\nkT = 0.001\n"
        '[[species]]\nname = "sq"\nradius = 2.5\ncount = 2\nrigid = true\nswim_speed = 1.0\n'
        '[[species]]\nname = "tr"\nradius = 0.75\ncount = 10\nrigid = false\n'
        '[time]\ndt = 0.01\nsteps = 2\n[output]\npath = "o.h5"\n[solver]\nmethod = "fast"\n'
    )
    r = CliRunner().invoke(cli.main, ["validate", str(scene)])
    assert r.exit_code == 0, r.output
    out = r.output
    assert "set by the large species sq" in out and "spectrally coupled: tr" in out
    assert "grids each species alone would need" in out and "tr 70x70x70" in out
    assert "approximation: small particles' Brownian increments" in out
    assert "rigidity CG products: a dense 10x10 matrix" in out


def test_brownian_fast_needs_a_cubic_box():
    from squirmsim.scene import parse_scene

    text = (
        "[domain]\nbox = [30.0, 30.0, 36.0]\n[fluid]\nviscosity = 1.0\n[thermal]\nkT = 0.001\n"
        '[[species]]\nname = "sq"\nradius = 2.5\ncount = 1\nrigid = true\n'
        '[[species]]\nname = "tr"\nradius = 0.75\ncount = 3\nrigid = false\n'
        '[time]\ndt = 0.01\nsteps = 2\n[output]\npath = "o.h5"\n[solver]\nmethod = "fast"\n'
    )
    with pytest.raises(SceneError, match="cubic box"):
        Model(parse_scene(text))
    Model(parse_scene(text.replace("kT = 0.001", "kT = 0.0")))  # deterministic: any box


def test_predictor_sees_forced_small_particles():
    """Forced tracers, three in contact with the squirmers, Brownian, drifter-corrector: the
    coarse predictor includes the small slots' potential dipoles (not only their forces), so
    the warm start meets the CG target with no rigidity correction on the fast grid. Without
    the dipoles the warm residual of the half-box paper scene was 1.5-8x the target in every
    step with a forced tracer (a correction in 138 of 300 steps); now 0 of 200."""
    sc = scene_pair(kT=1e-3, extra_tracers=5)["fast"]
    model = Model(sc, threads=1)
    Y = np.concatenate([s.positions for s in sc.species])
    p = np.tile([0.0, 0.0, 1.0], (len(Y), 1))
    p[1] = [1, 0, 0]
    warm = []
    for n in range(6):
        Y, p, _ = steppers.drifter_corrector(model, Y, p, n, sc.time.dt)
        warm.append(model.warm_residual / model.engine.cg_tolerance)
    assert model.fine_corrections == 0, warm
    assert max(warm[1:]) < 0.5, warm


def test_coarse_predictor_one_flow_for_forces_and_modes(monkeypatch):
    """The fast engine's coarse predictor spreads the forced small slots, the squirming modes
    and the warm start's stresslets in one coarse flow (its forces' grid has the coarse
    grid's own Gaussians at the rigid particles): the CG's right-hand side, hence S, is the
    two-flow one to rounding, for one coarse solve fewer. A width or a slot mixed up in the
    merged flow moves S by far more than 1e-9 of its scale."""
    from squirmsim.fcm import engine
    from squirmsim.physics import squirmers

    sc = scene_pair(kT=0.0, extra_tracers=5)["fast"]
    model = Model(sc, threads=1)
    Y = np.concatenate([s.positions for s in sc.species])
    p = np.tile([0.0, 0.0, 1.0], (len(Y), 1))
    p[1] = [1, 0, 0]
    e = model.engine
    e.set_positions(Y)
    assert e.coarse._coarse_forces_is_coarse()
    rng = np.random.default_rng(4)
    F = np.zeros((model.N, 3))
    small = np.flatnonzero(~model.rigid)
    F[small[::2]] = rng.normal(size=(small[::2].size, 3))  # forced small particles (slots on)
    F[model.rigid] = rng.normal(size=(int(model.rigid.sum()), 3))

    U, B1, B2 = model.beat.modes(0.0)
    H = np.zeros((model.N, 3))
    G = np.zeros((model.N, 3, 3))
    K = np.zeros((model.N, 3, 3))
    H[model.sq], G[model.sq], _, K[model.sq] = squirmers.squirming_modes(
        model.radii[model.sq], B1, B2, p[model.sq], model.eta
    )
    S0 = np.zeros((model.N, 3, 3))
    S0[model.rigid] = 1e-3 * rng.normal(size=(int(model.rigid.sum()), 3, 3))
    S0 = 0.5 * (S0 + np.swapaxes(S0, 1, 2))
    counts = {}
    out = {}
    for merged in (True, False):
        monkeypatch.setattr(engine.FCM, "_coarse_forces_is_coarse", lambda self, m=merged: m)
        e._slots_cache = None
        ca = e.coarse._coarse_forces()
        before = ca.counts["fft"] + e.coarse.coarse.counts["fft"]
        out[merged] = e.coarse_rigidity(F=F, G=G, H=H, K=K, S0=S0)
        counts[merged] = ca.counts["fft"] + e.coarse.coarse.counts["fft"] - before
    scale = np.abs(out[False]).max()
    assert np.abs(out[True] - out[False]).max() <= 1e-9 * scale
    assert counts[True] == counts[False] - 1
