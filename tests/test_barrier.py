"""The steric barrier sub-stepped within each step (steric.ContactSubsteps): stable at any
time step the hydrodynamics allows, and converged in dt where the explicit barrier was not.

References are the same scenes at a time step 8x smaller (a converged reference: the
explicit scheme is stable there); the tolerances are the issue's (5 %).
"""

import math
from pathlib import Path

import numpy as np
import pytest

from squirmsim.integrate import INTEGRATORS
from squirmsim.model import Model
from squirmsim.physics.steric import (
    Barrier,
    ContactSubsteps,
    Overlap,
    contact_relaxation_rate,
)
from tests.test_brownian import ETA as tb_ETA
from tests.test_brownian import scene

ETA = tb_ETA  # the viscosity the scene helper writes (kT and rates below must use it)


def run_scene(sc, steps):
    model = Model(sc)
    step = INTEGRATORS["drifter-corrector" if sc.thermal.kT > 0 else "midpoint"]
    Y = np.concatenate([s.positions for s in sc.species]).astype(float)
    p = np.tile([0.0, 0.0, 1.0], (model.N, 1))
    for s in sc.species:
        if s.orientations is not None:
            p[model.slices[s.name]] = s.orientations
    worst = np.inf
    for n in range(steps):
        Y, p, _ = step(model, Y, p, n, sc.time.dt)
        assert np.all(np.isfinite(Y)), n
        d = Y[:, None, :] - Y[None, :, :]
        d -= model.box * np.floor(d / model.box + 0.5)
        r = np.sqrt((d**2).sum(-1)) / (model.radii[:, None] + model.radii[None, :])
        np.fill_diagonal(r, np.inf)
        worst = min(worst, r.min())
    return Y, worst, model


SQUIRMER = dict(
    name="squirmer",
    radius=5.0,
    count=1,
    positions=[[10.0, 10.0, 4.0]],
    orientations=[[0.0, 0.0, 1.0]],
    swim_speed=100.0,
    beta=0.5,
    flow=True,
    rigid=True,
)


def passing(dt, T=0.16):
    tracer = dict(name="tracer", radius=1.0, count=1, positions=[[11.5, 10.0, 14.0]], rigid=False)
    sc = scene(
        28.0,
        [SQUIRMER, tracer],
        kT=0.0,
        dt=dt,
        steps=1,
        tolerance=1e-2,
        steric=dict(enabled=True),
        integrator="midpoint",
    )
    Y, worst, model = run_scene(sc, int(round(T / dt)))
    return Y[1] - np.array([11.5, 10.0, 14.0]), worst, model


@pytest.mark.slow
def test_squirmer_passing_tracer_converged_at_dt_2e3():
    """Impact parameter 1.5 um: the squirmer (a = 5) runs into the tracer (a = 1), pushes it
    aside through the barrier (r down to 1.03 (a_i + a_j)) and passes it. The tracer's
    displacement at dt = 2e-3 is within 5 % of dt = 2.5e-4 (the contact would relax at
    ~3000/s, dt * rate = 5.9 at 2e-3). The explicit barrier meets this too (error 3e-4:
    the pair never reaches the stiff part of the law); the test guards that sub-stepping
    keeps the dynamics, the head-on test below is the one the explicit barrier fails."""
    ref, w_ref, m = passing(2.5e-4)
    got, _, _ = passing(2e-3)
    b = m.barrier
    assert 2e-3 * contact_relaxation_rate(1.0, 5.0, b.a_ref, b.strength, b.range, ETA) > 2.0
    assert w_ref < 1.1  # the barrier acted (the pair came within its range)
    assert np.linalg.norm(ref) > 2.0  # the tracer was displaced by more than its radius
    err = np.linalg.norm(got - ref) / np.linalg.norm(ref)
    assert err < 0.05, (got, ref, err)


def test_head_on_squirmers_with_squeezed_brownian_tracers_clean_at_dt_2e3():
    """Two squirmers swimming at each other with three Brownian tracers between them: at
    dt = 2e-3 no overlap stop and nothing non-finite, and the pairs hold near contact. (The
    explicit barrier stops here with an overlap, r = 0.63 (a_i + a_j), tracer-squirmer.)"""
    sq = dict(
        SQUIRMER,
        count=2,
        positions=[[15.0, 15.0, 6.0], [15.0, 15.0, 24.0]],
        orientations=[[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]],
    )
    tr = dict(
        name="tracer",
        radius=1.0,
        count=3,
        rigid=False,
        positions=[[15.0, 15.0, 13.0], [15.3, 15.0, 15.4], [14.8, 15.2, 17.8]],
    )
    kT = 6 * math.pi * ETA * 1.0 * 0.34
    sc = scene(30.0, [sq, tr], kT=kT, dt=2e-3, steps=1, tolerance=1e-2, seed=3, steric=dict(enabled=True))
    _, worst, model = run_scene(sc, 60)
    assert worst > model.barrier.overlap_stop
    assert worst < 1.1  # they were squeezed into the barrier's range
    assert model.contacts.substeps > 1


def test_substeps_relax_a_pressed_pair_to_the_force_balance():
    """Two tracers pressed together by opposite forces F: the barrier balances F where
    F_b(r) = F. One step of dt = 10 / rate (50x the explicit bound) ends there."""
    radii = np.array([1.0, 1.0])
    box = np.array([20.0] * 3)
    F = 2.0
    bar = Barrier(radii, box, strength=10.0)
    cs = ContactSubsteps(bar, ETA)
    mu = 1 / (6 * math.pi * ETA)
    Y = np.array([[10.0, 10, 10], [12.15, 10, 10]])
    V = np.array([[F * mu, 0, 0], [-F * mu, 0, 0]])  # the external forces' velocities
    rate = contact_relaxation_rate(1.0, 1.0, 1.0, 10.0, 1.1, ETA)
    dt = 10.0 / rate
    for _ in range(20):
        Fb = bar.forces(Y)
        Y, _ = cs.advance(Y, V + mu * Fb, dt, Fb)
    r = Y[1, 0] - Y[0, 0]
    s, R = 2.0, 2.2

    def excess(x):  # |F_b(x)| - F, decreasing in x on (s, R)
        q = (R * R - x * x) / (R * R - s * s)
        return 10.0 * q**4 * x / s - F

    lo, hi = 1.5, R
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if excess(mid) > 0 else (lo, mid)
    assert abs(r - lo) < 1e-6 * s, (r, lo)
    # the explicit update at this dt does not settle there (it overlaps or oscillates)
    Y = np.array([[10.0, 10, 10], [12.15, 10, 10]])
    try:
        for _ in range(20):
            Fb = bar.forces(Y)
            Y = Y + dt * (V + mu * Fb)
        assert abs((Y[1, 0] - Y[0, 0]) - lo) > 0.01
    except Overlap:
        pass


def _pressed_clusters(seed=5):
    """64 clusters of 2 or 3 spheres (radii 1 and 2) on a lattice 12 apart in a box of 48,
    each pressed together by random velocities at different strengths (so that their
    sub-step counts differ), with the lowest indices at the stiffest: the barrier's
    clusters, as the squirmers' are in a suspension."""
    rng = np.random.default_rng(seed)
    Y, radii, V = [], [], []
    for n, c in enumerate(np.ndindex(4, 4, 4)):
        centre = 6.0 + 12.0 * np.array(c, float)
        k = 2 + n % 2
        a = np.where(rng.random(k) < 0.5, 2.0, 1.0) if k == 2 else np.ones(k)
        gap = 1.01 if n < 8 else 1.2  # the first eight near contact, stiff; the rest beyond reach
        x = np.cumsum(np.concatenate([[0.0], gap * (a[1:] + a[:-1])]))
        for i in range(k):
            Y.append(centre + np.array([x[i] - x[-1] / 2, 0.1 * rng.standard_normal(), 0.0]))
            radii.append(a[i])
            V.append((4.0 if n < 8 else 1.0) * rng.standard_normal(3) * np.array([1.0, 0.2, 0.2]))
    return np.array(Y), np.array(radii), np.array(V)


def test_clusters_substep_alone_whatever_the_threads():
    """The barrier's clusters are sub-stepped in parallel: a cluster's path is the same, bit
    for bit, with one thread or two and when it is the only cluster in the box (the barrier
    reaches 1.1 (a_i + a_j) and lists pairs a step's travel beyond: the clusters are further
    apart than both), and the sub-step counts differ
    between clusters (the stiff ones are not imposed on the others)."""
    import numba

    Y, radii, V = _pressed_clusters()
    box = np.array([48.0] * 3)
    bar = Barrier(radii, box, strength=200.0)
    F0 = bar.forces(Y)
    dt = 0.05
    n0 = numba.get_num_threads()
    try:
        outs = []
        for threads in (1, 2):
            numba.set_num_threads(threads)
            outs.append(ContactSubsteps(bar, ETA).advance(Y, V + F0 / (6 * math.pi * ETA * radii[:, None]), dt, F0)[0])
    finally:
        numba.set_num_threads(n0)
    np.testing.assert_array_equal(outs[0], outs[1])
    counts = []
    start = 0
    for n in range(64):
        k = 2 + n % 2
        sl = slice(start, start + k)
        start += k
        alone = Barrier(radii[sl], box, strength=200.0)
        alone.a_ref = bar.a_ref  # the barrier's strength is scaled by the suspension's largest radius
        cs = ContactSubsteps(alone, ETA)
        Vn = V[sl] + F0[sl] / (6 * math.pi * ETA * radii[sl, None])
        np.testing.assert_array_equal(cs.advance(Y[sl], Vn, dt, F0[sl])[0], outs[0][sl])
        counts.append(cs.substeps)
    assert min(counts) < max(counts) / 3, counts


PAPER = sorted((Path(__file__).resolve().parents[1] / "configs" / "paper").glob("*.toml"))


def test_a_big_cluster_substeps_in_parallel_to_the_same_bits():
    """A cluster of many pairs (a dense suspension's candidates percolate) is sub-stepped in
    parallel over its pairs and particles (steric._big_cluster_substeps): the same
    positions, bit for bit, as the serial loop and at 1 or 2 threads, on a jittered lattice
    of 1000 spheres whose candidate pairs form one cluster with pairs in contact (many
    sub-steps), plus the small clusters of `_pressed_clusters` beside it."""
    import numba

    rng = np.random.default_rng(11)
    lattice = 2.3 * np.array(list(np.ndindex(10, 10, 10)), float) + 0.04 * rng.standard_normal((1000, 3))
    Yc, rc, Vc = _pressed_clusters()
    Y = np.concatenate([lattice, Yc * 0.5 + 100.0])  # the small clusters beyond the lattice's reach
    radii = np.concatenate([np.ones(1000), rc * 0.5])
    box = np.array([200.0] * 3)
    V = np.concatenate([5.0 * rng.standard_normal((1000, 3)), Vc])
    bar = Barrier(radii, box, strength=200.0)
    F0 = bar.forces(Y)
    dt = 0.05
    Vn = V + F0 / (6 * math.pi * ETA * radii[:, None])
    n0 = numba.get_num_threads()
    outs, counts = [], []
    try:
        for big, threads in ((10**9, 1), (10**9, 2), (64, 1), (64, 2)):
            numba.set_num_threads(threads)
            cs = ContactSubsteps(bar, ETA, big_cluster_pairs=big)
            outs.append(cs.advance(Y, Vn, dt, F0)[0])
            counts.append(cs.substeps)
    finally:
        numba.set_num_threads(n0)
    for out in outs[1:]:
        np.testing.assert_array_equal(out, outs[0])
    assert min(counts) == max(counts) > 10, counts  # contacts in the lattice: many sub-steps
    moved = np.abs(outs[0] - (Y + dt * Vn)).max(axis=1)
    assert (moved[:1000] > 1e-3).sum() > 100  # the barrier acted across the lattice
    from squirmsim.physics.steric import _clusters

    I, J = bar.candidates(Y, 2.0 * np.abs(Vn).max() * dt + 0.05 * radii.min())
    _, ps, _, _ = _clusters(Y.shape[0], I, J)
    sizes = np.diff(ps)
    assert sizes.max() >= 1000 and (sizes < 64).sum() > 5, sizes  # one big cluster, small ones beside it


@pytest.mark.parametrize("path", PAPER, ids=[p.stem for p in PAPER])
def test_paper_scenes_validate_without_stability_warning(path):
    """Every shipped paper scene: a time step of at least 1e-3 and `validate`'s stability
    line states the sub-steps, with no warning (report._stiffness is what validate prints)."""
    from squirmsim.model import make_barrier
    from squirmsim.report import _stiffness
    from squirmsim.scene import load_scene

    sc = load_scene(path)
    assert sc.time.dt >= 1e-3 or any(s.gait.kind != "steady" for s in sc.species), sc.time.dt
    b = make_barrier(sc)
    if b is None:
        return
    line = _stiffness(sc, b)
    assert "sub-stepped" in line and "unstable" not in line and "marginal" not in line, line


def _tracer_diffusivity(dt, mode, T=0.2, integrator="drifter-corrector"):
    """Tracers' MSD / (6 T) over T in the half-box paper scene at 10 % (fast method)."""
    from squirmsim.simulation import Simulation

    ov = [
        "domain.box=57.5",
        "species.tracer.count=157",
        'solver.method="fast"',
        'solver.fft_planning="estimate"',
        f"time.dt={dt}",
        f'time.integrator="{integrator}"',
    ]
    sim = Simulation(Path(__file__).resolve().parents[1] / "configs" / "paper" / "phi_10.toml", overrides=ov)
    sim.model = Model(sim.scene, barrier_force=mode)
    it = sim.model.slices["tracer"]
    Y0 = sim.positions()[it].copy()
    sim.step(int(round(T / dt)))
    return float(np.mean(np.sum((sim.positions()[it] - Y0) ** 2, axis=1)) / (6 * T))


@pytest.mark.slow
def test_contact_rich_suspension_converged_in_dt():
    """Half-box 10 % scene (36 squirmers, 157 Brownian tracers, many contacts), 0.2 s: the
    tracers' diffusivity at dt = 2e-3 within 25 % of dt = 5e-4. The solve carries the force
    the barrier exerted over the last step; with its value at the drifter's midpoint (where
    the pairs sit deeper in the barrier than they ever get) the neighbours' kicks grew with
    dt: 98.7 against 24.0 um^2/s here (8.8 against 8.6 now, and 7.34 against 7.30 for
    seed 2; D0 = 0.34). The two time steps draw different noise: the 25 % is sampling room.
    That failure is the paper's drifter's, which moves the particles to the midpoint by noise
    and swimming only; the drifter that carries the previous step's velocity puts the pairs
    where they go, and even the midpoint's force then converges (measured 8.83)."""
    fine = _tracer_diffusivity(5e-4, "mean")
    coarse = _tracer_diffusivity(2e-3, "mean")
    assert abs(coarse - fine) < 0.25 * fine, (coarse, fine)
    # the evaluation-point force fails it with the paper's drifter
    assert _tracer_diffusivity(2e-3, "point", integrator="drifter-corrector-paper") > 2 * fine
    point = _tracer_diffusivity(2e-3, "point")
    assert abs(point - fine) < 0.25 * fine, (point, fine)


def _law(r, ai, aj, fref, scale, rng=1.1):
    """|F| of the barrier law (model.md §4) at distance r, written out independently."""
    s = ai + aj
    R = rng * s
    return fref * scale * ((R * R - r * r) / (R * R - s * s)) ** 4 * r / s


def test_barrier_scaling_pair_changes_only_small_pairs():
    # two tracers in contact range, a tracer near a squirmer: "largest" scales both by
    # a_min / a_largest = 1/5, "pair" by a_min / max(a_i, a_j): 1 for the tracers, 1/5 for
    # the squirmer-tracer pair (Delmotte's a_min/a_max both ways)
    box = np.full(3, 100.0)
    radii = np.array([1.0, 1.0, 5.0, 1.0])
    Y = np.array([[10.0, 10, 10], [12.1, 10, 10], [50.0, 50, 50], [50.0, 50, 56.3]])
    fref = 37.7
    F_largest = Barrier(radii, box, fref).forces(Y)
    F_pair = Barrier(radii, box, fref, scaling="pair").forces(Y)
    tt = _law(2.1, 1, 1, fref, 1.0)
    st = _law(6.3, 5, 1, fref, 0.2)
    assert np.allclose(F_pair[0], [-tt, 0, 0], rtol=1e-12)
    assert np.allclose(F_largest[0], [-tt / 5, 0, 0], rtol=1e-12)
    assert np.allclose(F_pair[3], [0, 0, st], rtol=1e-12)
    assert np.allclose(F_largest[3], F_pair[3], rtol=1e-12)
    # the sub-stepper's contact stiffness follows the same scaling
    k_pair = contact_relaxation_rate(1.0, 1.0, 0.0, fref, 1.1, ETA)
    k_largest = contact_relaxation_rate(1.0, 1.0, 5.0, fref, 1.1, ETA)
    assert k_pair == pytest.approx(5 * k_largest, rel=1e-12)
    with pytest.raises(ValueError, match="scaling"):
        Barrier(radii, box, fref, scaling="min")


def test_scene_steric_scaling_key():
    from squirmsim.scene import SceneError, load_scene, parse_scene, scene_to_toml

    qs = Path(__file__).parent.parent / "configs" / "quickstart.toml"
    assert load_scene(qs).steric.scaling == "largest"
    sc = load_scene(qs, ['steric.scaling="pair"'])
    assert sc.steric.scaling == "pair"
    assert parse_scene(scene_to_toml(sc)).steric.scaling == "pair"  # stored with the run
    with pytest.raises(SceneError, match=r"steric\.scaling"):
        load_scene(qs, ['steric.scaling="most"'])
