"""The engine contract (squirmsim.fcm.protocol.MobilityEngine), checked on every engine.

Each engine in ENGINES builds itself for one small scene (two rigid spheres of radius 2
and three free ones of radius 1 in a box of 20, tolerance 1e-3); a new engine (e.g. a
wall-bounded one) joins by adding its factory there and its stated tolerances to
STATED. Checked on each: the outputs' shapes; linearity in the forces (exact for the
mobility, to the CG tolerance with rigid particles); symmetry of the mobility matrix
assembled by unit forces; the lattice-sum oracle (tests/reference/lattice.py); warm
starts (the engine's and the RigidityPredictor's) giving the cold start's answer to
the CG tolerance. Every path that a size or count threshold selects runs on both sides
of it, with the same answer: the pair search (direct or cell list), the dense rigidity
map (or the coarse grid's solves), gathers by particle or by plane item, two grids or
one, a background flow's cut to the background grid or the fine gather, two FFT slabs
or eight. And `import squirmsim.fcm` imports neither physics nor scene.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from squirmsim.fcm import accuracy, stokes
from squirmsim.fcm.engine import FCM
from squirmsim.fcm.fast import FastFCM
from squirmsim.fcm.predictor import RigidityPredictor
from squirmsim.fcm.protocol import MobilityEngine
from squirmsim.fcm.walls import MirrorWalls
from tests.reference import lattice

L = 20.0
ETA = 1.0
TOL = 1e-3
R = np.array([2.0, 2.0, 1.0, 1.0, 1.0])
LARGE = R > 1.5
Y = np.array([[4.0, 5.0, 6.0], [11.0, 9.0, 7.5], [7.6, 6.2, 6.4], [14.0, 14.0, 14.0], [15.4, 15.8, 13.1]])
F = np.array([[0.1, 0, 0.3], [0, -0.2, 0.1], [0.5, 0.2, -0.3], [-0.1, 0.4, 0.2], [0.3, -0.3, 0.1]])
N = R.size


def fcm_engine(rigid=True, **kw):
    """The full model on the grid the small spheres need (two_grid "on": a coarse Θ grid)."""
    env = [(accuracy.sigma_delta(1.0), False), (accuracy.sigma_theta(2.0), False)]
    grid = accuracy.auto_grid((L,) * 3, accuracy.max_spacing(env, TOL))
    kw.setdefault("two_grid", "on")
    return FCM((L,) * 3, grid, ETA, R, rigid=LARGE & rigid, rotation=LARGE, tolerance=TOL, **kw)


def fast_engine(rigid=True, **kw):
    """The fast method: the large spheres on their grid, the small ones spectrally."""
    return FastFCM((L,) * 3, ETA, R, LARGE, rigid=LARGE & rigid, rotation=LARGE, tolerance=TOL, **kw)


def film_engine(periodic):
    """The same scene as a film between stress-free walls z = 0 and z = L (fcm.walls): the
    periodic engine on the doubled box, its grid doubled in z."""

    def make(rigid=True, **kw):
        grid = periodic(rigid=rigid, **kw).grid

        def inner(box2, radii2, rigid2, rotation2, _squirms2, _velocity):
            if periodic is fcm_engine:
                kw.setdefault("two_grid", "on")
                return FCM(
                    box2,
                    (grid[0], grid[1], 2 * grid[2]),
                    ETA,
                    radii2,
                    rigid=rigid2,
                    rotation=rotation2,
                    tolerance=TOL,
                    **kw,
                )
            return FastFCM(
                box2,
                ETA,
                radii2,
                radii2 > 1.5,
                rigid=rigid2,
                rotation=rotation2,
                tolerance=TOL,
                grid=(grid[0], grid[1], 2 * grid[2]),
                **kw,
            )

        return MirrorWalls((L,) * 3, R, inner, rigid=LARGE & rigid, rotation=LARGE)

    return make


ENGINES = {
    "fcm": fcm_engine,
    "fast": fast_engine,
    "fcm-walls": film_engine(fcm_engine),
    "fast-walls": film_engine(fast_engine),
}
# stated tolerances, relative to max|V|: the lattice oracle (measured 5.2e-4 full, 4.4e-5
# fast), the mobility's asymmetry (FCM spreads and gathers with one kernel: rounding;
# the fast method evaluates small particles spectrally and adds pair terms: 4.7e-5)
STATED = {"fcm": dict(oracle=TOL, symmetry=1e-12), "fast": dict(oracle=TOL, symmetry=TOL)}
# a film's images are solved with their particles: the inner engine keeps the mirror symmetry
# to rounding (fcm) or to ~1e-8 (fast: measured 4.7e-8), which a warm start from R S R of the
# particles' S then shows
STATED["fcm-walls"] = dict(STATED["fcm"], warm=1e-12)
STATED["fast-walls"] = dict(STATED["fast"], warm=1e-6)


def rel(a, b):
    return float(np.abs(np.asarray(a) - np.asarray(b)).max() / np.abs(np.asarray(b)).max())


@pytest.fixture(params=sorted(ENGINES))
def kind(request):
    return request.param


def placed(kind, rigid=True, **kw):
    e = ENGINES[kind](rigid=rigid, **kw)
    e.set_positions(Y)
    return e


_ORACLES: dict = {}


@pytest.fixture
def oracle(kind):
    """The lattice sum of the scene; for a film, of the particles and their mirror images
    (x, y, -z) in the doubled box (L, L, 2L), each image forced by R F (R = diag(1, 1, -1))."""
    film = kind.endswith("-walls")
    if film not in _ORACLES:
        if film:
            Rm = np.array([1.0, 1.0, -1.0])
            o = lattice.rigid_lattice(
                (L, L, 2 * L),
                np.vstack([Y, Y * Rm]),
                np.concatenate([R, R]),
                np.concatenate([LARGE, LARGE]),
                forces=np.vstack([F, F * Rm]),
                eta=ETA,
            )
            o = {k: o[k][:N] for k in ("V", "S")}
        else:
            o = lattice.rigid_lattice(L, Y, R, LARGE, forces=F, eta=ETA)
        _ORACLES[film] = o
    return _ORACLES[film]


def test_shapes_and_protocol(kind):
    e = placed(kind)
    assert isinstance(e, MobilityEngine)
    assert e.N == N and e.two_grid and np.array_equal(e.rigid, LARGE)
    sol = e.solve(F=F)
    assert sol.V.shape == (N, 3) and sol.Omega.shape == (N, 3)
    assert sol.E.shape == (N, 3, 3) and sol.S.shape == (N, 3, 3) and sol.S_refined.shape == (N, 3, 3)
    assert not sol.S[~LARGE].any() and np.allclose(sol.S, np.swapaxes(sol.S, 1, 2))
    assert abs(np.trace(sol.S, axis1=1, axis2=2)).max() < 1e-12 * abs(sol.S).max()
    assert sol.residual <= e.cg_tolerance
    u = e.last_flow_into()
    V, M = e.average(u, needM=LARGE)
    assert V.shape == (N, 3) and M.shape == (N, 3, 3)
    nr = int(LARGE.sum())
    assert e.rigid_strain(u).shape == (nr, 5) and e.force_strain(F).shape == (nr, 5)
    x, k = e.rigid_response(e.rigid_strain(u), 1e-3)
    assert x.shape == (nr, 5) and k >= 0
    assert e.coarse_rigidity(F=F).shape == (N, 3, 3)
    assert e.memory_bytes() > 0


def test_linear_in_forces(kind):
    """M(aF + bG) = a MF + b MG: to rounding without rigid particles, to the CG tolerance
    with them (measured 2e-5 against cg_tolerance 1e-2)."""
    G = np.random.default_rng(1).normal(size=(N, 3))
    a, b = 0.7, -1.3
    for rigid, tol in ((False, 1e-12), (True, None)):
        e = placed(kind, rigid=rigid)
        got = e.solve(F=a * F + b * G).V
        want = a * e.solve(F=F).V + b * e.solve(F=G).V
        assert rel(got, want) <= (tol or e.cg_tolerance), (rigid, rel(got, want))


def test_mobility_symmetric_positive(kind):
    """The 3N x 3N mobility assembled from unit forces is symmetric to the engine's stated
    tolerance and positive definite."""
    e = placed(kind, rigid=False)
    M = np.zeros((3 * N, 3 * N))
    for j in range(3 * N):
        f = np.zeros((N, 3))
        f.flat[j] = 1.0
        M[:, j] = e.solve(F=f).V.ravel()
    asym = np.abs(M - M.T).max() / np.abs(M).max()
    assert asym <= STATED[kind]["symmetry"], asym
    assert np.linalg.eigvalsh(0.5 * (M + M.T)).min() > 0


def test_lattice_oracle(kind, oracle):
    """Velocities of forced rigid and free spheres within the stated tolerance of the
    continuum FCM's lattice sum (the rigidity constraint solved exactly there)."""
    sol = placed(kind).solve(F=F)
    assert rel(sol.V, oracle["V"]) <= STATED[kind]["oracle"], rel(sol.V, oracle["V"])
    assert rel(sol.S[LARGE], oracle["S"][LARGE]) <= 10 * TOL


def test_warm_start_same_answer(kind):
    """A warm start changes the work, not the answer (to the CG tolerance's velocity error,
    the tolerance): the cold solution as S0 needs no correction and returns it."""
    e = placed(kind)
    cold = e.solve(F=F)
    warm = e.solve(F=F, S0=cold.S)
    assert warm.iterations == 0 and rel(warm.V, cold.V) < STATED[kind].get("warm", 1e-12)
    off = e.solve(F=F, S0=1.3 * cold.S)
    assert off.residual <= e.cg_tolerance and rel(off.V, cold.V) <= TOL


@pytest.mark.parametrize("coarse", [True, False])
def test_predictor_same_answer_as_cold(kind, coarse):
    """RigidityPredictor on either engine: three solves along a drift, with a random flow
    and a force that jumps (the barrier's), each the cold solve's answer to the CG
    tolerance (measured: 3e-4 with the coarse predictor, 2.6e-3 without, against 1e-2);
    with coarse=False the history and the background's and the force change's coarse
    responses make the warm start. The coarse predictor meets the CG target with no fine
    correction (warm residual measured <= 0.09 of it). Its state round-trips."""
    e = ENGINES[kind]()
    pred = RigidityPredictor(N, LARGE, coarse=coarse)
    noise = e.random_flow(1e-2, 1e-3, 7)
    drift = np.array([0.05, -0.03, 0.02])
    for n in range(3):
        e.set_positions(Y + n * drift)
        Fn = F * (1.0 + 0.1 * n) + (n == 2) * np.array([0.0, 0.0, 2.0])
        bg = noise.draw(n)
        sol = pred.solve(e, Fn, background=bg)
        cold = e.solve(F=Fn, background=bg)
        assert sol.residual <= e.cg_tolerance and rel(sol.V, cold.V) <= e.cg_tolerance, (n, rel(sol.V, cold.V))
        if coarse:
            assert sol.warm_residual < 0.5 * e.cg_tolerance and sol.iterations == 0, (n, sol.warm_residual)
    state = pred.state()
    keys = {"S_prev", "F_prev", "F_prev2"} | ({"Sc_history", "D_history"} if coarse else set())
    assert set(state) == keys
    again = RigidityPredictor(N, LARGE, coarse=coarse)
    again.restore(state)
    assert all(np.array_equal(getattr(again, k), v) for k, v in state.items())


# --- thresholds: both sides of every size or count switch ------------------------------
def test_pair_search_direct_or_cell_list():
    """fast_pairs: the direct search (sources x particles <= direct_search_pairs) and the
    cell list give the same pair corrections to rounding."""
    Fs = F.copy()
    Fs[LARGE] = 0.0  # forced small particles only: the pair terms
    out = {}
    for limit in (10**9, 0):
        e = placed("fast", direct_search_pairs=limit)
        out[limit] = e.solve(F=Fs).V
    assert rel(out[0], out[10**9]) < 1e-12


def test_dense_rigidity_map_or_grid_solves():
    """Rigid particles up to dense_max_rigid: the dense map; above: the Θ grid's solves.
    The same solution to the CG tolerance (the maps differ by the grid's ~5e-5)."""
    dense = placed("fast")
    grid = placed("fast", dense_max_rigid=1)
    assert dense.dense_rigidity and not grid.dense_rigidity
    a, b = dense.solve(F=F), grid.solve(F=F)
    assert rel(a.V, b.V) <= TOL and rel(a.S, b.S) <= 10 * TOL


def test_gathers_by_particle_or_plane_items():
    """The gather_by_particle option (the fast method's grid engine sets it): same
    solution to rounding."""
    a = placed("fcm").solve(F=F)
    b = placed("fcm", gather_by_particle=True).solve(F=F)
    assert rel(b.V, a.V) < 1e-12 and rel(b.S, a.S) < 1e-10


def test_two_grids_or_one():
    """two_grid "on" (a coarse Θ grid for the rigidity CG) or "off": the same velocities to
    the tolerance, both converged."""
    on, off = placed("fcm"), placed("fcm", two_grid="off")
    assert on.two_grid and not off.two_grid
    a, b = on.solve(F=F), off.solve(F=F)
    assert a.residual <= on.cg_tolerance and b.residual <= off.cg_tolerance
    assert rel(a.V, b.V) <= TOL


def test_background_grid_cut_or_fine_gather():
    """A fine grid well beyond what the rigid particles' Θ needs gets a background grid
    (engine.background_grid): a background flow's cut there stands for the fine gather at
    the rigid particles (their averages, strains and velocities), to the supports'
    truncation (measured 4e-5 at tolerance 1e-3); the others' velocities are the same."""
    e = FCM((L,) * 3, (48, 48, 48), ETA, R, rigid=LARGE, rotation=LARGE, tolerance=TOL, two_grid="on")
    e.set_positions(Y)
    assert e.background_grid() is not None and placed("fcm").background_grid() is None
    cuts = []
    noise = e.random_flow(1e-2, 1e-3, 3)
    noise.on_spectrum = lambda spec: cuts.append(e.cut_to_background_grid(spec))
    bg = noise.draw(0)
    assert rel(e.solve(F=F, background=bg, background_cut=cuts[-1]).V, e.solve(F=F, background=bg).V) <= TOL
    assert rel(e.rigid_strain(bg, cuts[-1]), e.rigid_strain(bg)) <= TOL
    Vc, Vf = e.velocities_with_cut(bg, cuts[-1]), e.average(bg, needM=np.zeros(N, bool))[0]
    assert rel(Vc, Vf) <= TOL and np.array_equal(Vc[~LARGE], Vf[~LARGE])


def test_fft_slab_count(monkeypatch):
    """Measured plans cut each transform into two slabs on small grids, eight above
    stokes.SMALL_GRID_POINTS (read when the plans are made): the same flow to rounding."""
    out = {}
    for points in (10**9, 0):
        monkeypatch.setattr(stokes, "SMALL_GRID_POINTS", points)
        e = placed("fast", rigid=False, planning="measure")
        out[points] = e.solve(F=F).V
    assert stokes.slab_count((28, 28, 28)) == stokes.SLABS
    assert rel(out[0], out[10**9]) < 1e-12


def test_fcm_imports_neither_physics_nor_scene():
    code = (
        "import sys, squirmsim.fcm.engine, squirmsim.fcm.fast, squirmsim.fcm.predictor, squirmsim.fcm.protocol\n"
        "bad = [m for m in sys.modules if m.startswith(('squirmsim.physics', 'squirmsim.scene'))]\n"
        "assert not bad, bad"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
