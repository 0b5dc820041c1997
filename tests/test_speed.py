"""The levers of the fast step, each against the slow path it replaces.

* measured slab plans ("measure"): the same solve as the estimate plans to rounding, bit-
  identical for any thread count, and bit-identical again after the wisdom is exported,
  forgotten and imported (what a resumed run does);
* float32 grids ("single"): velocities within 1e-5 of float64, far below the tolerance;
* the random flow's uniform draws: a particle's random velocity is Gaussian;
* the rigidity predictor: after two steps of history the fine residual is met without a
  fine correction in most steps, and the residual reached is still below the CG target;
  predicted from the coarse grid's solve of the current configuration, the warm residual
  meets the target from the first step and the displacements agree to the tolerance;
* the background grid (the rigid particles' averages from a flow's modes on a grid their
  Δ and Θ resolve): the same velocities, rotations and random drift velocities as the
  fine gathers to a small fraction of the tolerance, with one fine gather fewer a step.
"""

import math

import numba
import numpy as np
import pyfftw
import pytest

from squirmsim.fcm.accuracy import SUPPORT_SAFETY
from squirmsim.fcm.engine import FCM
from squirmsim.fcm.noise import RandomFlow
from squirmsim.fcm.stokes import SpectralStokes
from squirmsim.integrate import INTEGRATORS
from squirmsim.model import Model, engine_options
from tests.test_brownian import scene

ETA = 1.0e-3
L = 12.0
RADII = [1.0, 1.0, 2.0, 1.5]
Y0 = np.array([[1.0, 2.0, 3.0], [4.1, 2.2, 5.0], [7.5, 8.0, 6.0], [3.0, 9.0, 10.5]])
F0 = np.array([[1.0, 0.0, -0.5], [0.0, 1.0, 0.2], [-0.3, 0.2, 1.0], [0.5, 0.5, 0.0]])


@pytest.fixture(autouse=True)
def _restore_threads():
    n = numba.get_num_threads()
    yield
    numba.set_num_threads(n)


def solve(planning="estimate", precision="double", threads=1, wisdom=None):
    numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
    e = FCM(
        [L] * 3,
        (40, 40, 40),
        ETA,
        RADII,
        rigid=[True, False, True, False],
        tolerance=1e-4,
        threads=threads,
        planning=planning,
        precision=precision,
        wisdom=wisdom,
    )
    e.set_positions(Y0)
    return e.solve(F=F0), e


def rel(a, b):
    return np.abs(a - b).max() / np.abs(b).max()


@pytest.mark.parametrize("serial_points", [0, None])
def test_measured_slab_plans_match_estimate_and_any_thread_count(serial_points, monkeypatch):
    """With the slabs dealt to a pool of workers (serial_points 0) and, on this 40³ grid, run
    on the caller's thread alone (stokes.SERIAL_SLAB_POINTS): the same bits at 1-3 threads."""
    from squirmsim.fcm import stokes

    if serial_points is not None:
        monkeypatch.setattr(stokes, "SERIAL_SLAB_POINTS", serial_points)
    ref, _ = solve("estimate")
    one, _ = solve("measure", threads=1)
    assert rel(one.V, ref.V) < 1e-12
    assert rel(one.S, ref.S) < 1e-10
    for th in (2, 3):
        other, e = solve("measure", threads=th)
        pooled = e.stokes._fwd.__self__._pool is not None  # the SlabTransforms of its plans
        assert pooled == (serial_points == 0), (th, pooled)
        assert np.array_equal(other.V, one.V), th
        assert np.array_equal(other.S, one.S), th


def test_wisdom_reimported_gives_the_same_bits():
    a, e = solve("measure", threads=2)
    wisdom = e.wisdom()
    assert wisdom and all(isinstance(w, bytes) for w in wisdom)
    pyfftw.forget_wisdom()
    b, _ = solve("measure", threads=1, wisdom=wisdom)
    assert np.array_equal(a.V, b.V)
    assert np.array_equal(a.Omega, b.Omega)


def test_float32_grids_stay_far_below_the_tolerance():
    """Single-precision grids move velocities by ~1e-6 relative: 100x below the tolerance."""
    ref, _ = solve("measure", "double")
    got, e = solve("measure", "single")
    assert e.stokes.real.dtype == np.float32
    err = rel(got.V, ref.V)
    assert err < 1e-5, err
    assert rel(got.S, ref.S) < 1e-4 * 0.1 + 1e-5


def test_random_velocity_of_uniform_draws_is_gaussian():
    """The modes are drawn uniform (variance exact; the FDT tests of test_brownian check the
    covariance), so a particle's random velocity, a sum over all modes under its Gaussian,
    must be Gaussian: excess kurtosis 0 within 4 SE (4 sqrt(24/n) = 0.22 for n = 2000 x 3;
    a single-mode draw would give -1.2, a sum over two -0.6)."""
    st = SpectralStokes([L] * 3, (24, 24, 24), ETA)
    rf = RandomFlow(st, 1.0, 1.0, seed=11)
    e = FCM([L] * 3, (24, 24, 24), ETA, [1.0])
    e.set_positions(np.array([[3.3, 4.4, 5.5]]))
    V = np.array([e.average(rf.draw(s))[0][0] for s in range(2000)])
    z = (V - V.mean(0)) / V.std(0)
    kurt = (z**4).mean(0) - 3.0
    assert np.all(np.abs(kurt) < 4 * math.sqrt(24 / 2000)), kurt
    assert np.abs((z**3).mean(0)).max() < 4 * math.sqrt(6 / 2000)


def test_random_flow_does_not_touch_the_solver_buffers():
    e = FCM([L] * 3, (24, 24, 24), ETA, RADII[:1])
    rf = RandomFlow(e.stokes, 1.0, 1.0, seed=1)
    e.set_positions(Y0[:1])
    e.solve(F=F0[:1])
    before = e.last_flow
    f = rf.draw(3)
    assert not np.shares_memory(f, e.stokes.real) and not np.shares_memory(f, e.stokes.spec)
    assert np.array_equal(before, e.last_flow)
    assert not np.shares_memory(e.last_flow, e.stokes.real)
    out = np.empty_like(before)
    assert e.flow(F=F0[:1], out=out) is out


PAIR_SQUIRMERS = dict(  # two Brownian squirmers ~13 um apart in a box of 30 (the predictor tests)
    name="squirmer",
    radius=5.0,
    count=2,
    positions=[[8.0, 8.0, 8.0], [20.0, 19.0, 18.5]],
    orientations=[[0.0, 0.6, 0.8], [1.0, 0.0, 0.0]],
    swim_speed=100.0,
    beta=0.5,
    flow=True,
    rigid=True,
)


def test_rigidity_predictor_skips_fine_corrections():
    """Brownian squirmers (rigid, two-grid) with tracers: from the third step on, the warm
    start (extrapolated stresslets + the coarse response to the step's random flow) meets
    the fine residual in most steps; every step still ends below the CG target."""
    sq = dict(PAIR_SQUIRMERS, positions=[[8.0, 8.0, 8.0], [20.0, 20.0, 21.0]])
    tr = dict(
        name="tracer",
        radius=1.0,
        count=6,
        rigid=False,
        positions=[
            [2.0, 3.0, 4.0],
            [15.0, 5.0, 9.0],
            [20.0, 8.0, 2.0],
            [5.0, 22.0, 14.0],
            [12.0, 14.0, 25.0],
            [25.0, 25.0, 10.0],
        ],
    )
    kT = 6 * math.pi * ETA * 0.34
    sc = scene(30.0, [sq, tr], kT=kT, dt=5e-4, steps=1, tolerance=1e-3, seed=5, steric=dict(enabled=True))
    model = Model(sc)
    assert model.engine.coarse is not None
    Y = np.concatenate([s.positions for s in sc.species]).astype(float)
    p = np.tile([0.0, 0.0, 1.0], (model.N, 1))
    p[:2] = np.array(sq["orientations"])
    step = INTEGRATORS["drifter-corrector"]
    corrections = []
    for n in range(12):
        k = model.fine_corrections
        Y, p, _ = step(model, Y, p, n, sc.time.dt)
        corrections.append(model.fine_corrections - k)
        assert model.cg_residual <= model.engine.cg_tolerance
    assert sum(corrections[2:]) <= 3, corrections


def _predictor_run(coarse_predictor, steps=10, cut=True):
    sq = dict(PAIR_SQUIRMERS)
    tr = dict(
        name="tracer",
        radius=1.0,
        count=4,
        rigid=False,
        positions=[[2.0, 3.0, 4.0], [15.0, 5.0, 9.0], [5.0, 22.0, 14.0], [25.0, 25.0, 10.0]],
    )
    sc = scene(
        30.0, [sq, tr], kT=6 * math.pi * ETA * 0.34, dt=5e-4, steps=1, tolerance=1e-3, seed=5, steric=dict(enabled=True)
    )
    model = Model(sc, coarse_predictor=coarse_predictor)
    if not cut:  # no background grid: the random flow's strain gathered on the fine grid, its own CG
        model.noise.on_spectrum = None
    Y0 = np.concatenate([s.positions for s in sc.species]).astype(float)
    p = np.tile([0.0, 0.0, 1.0], (model.N, 1))
    p[:2] = np.array(sq["orientations"])
    step = INTEGRATORS["drifter-corrector"]
    Y, warm = Y0, []
    for n in range(steps):
        Y, p, _ = step(model, Y, p, n, sc.time.dt)
        assert model.cg_residual <= model.engine.cg_tolerance
        warm.append(model.warm_residual / model.engine.cg_tolerance)
    return np.array(warm), Y - Y0, model


def test_coarse_predictor_beats_extrapolation_and_keeps_velocities():
    """Brownian squirmers and tracers, drifter-corrector, the same seeds: with the warm start
    from the coarse grid's solve of each configuration the warm residual is below the CG
    target from the second step on (none of them needs a fine correction) and stays at a
    fraction of it; on the first step, with no fine history, it carries the coarse grid's
    own error (1.9x the target of 5x the tolerance, measured; below 10x) and is still far
    better than extrapolation, which has no history there. The displacements agree to the
    tolerance. (At the paper's 2.2 % scene extrapolation alone leaves 1-3x the target:
    benchmarks/results/paper_steps_after.txt.)"""
    wc, dc, mc = _predictor_run(True)
    we, de, me = _predictor_run(False)
    assert mc.fine_corrections == 1 and np.all(wc[1:] < 1.0), wc
    assert wc[0] < 0.5 * we[0]
    assert me.fine_corrections > mc.fine_corrections
    assert np.median(wc) < 0.5  # (this pair is far apart: extrapolation does as well after two steps)
    assert np.abs(dc - de).max() < 1e-3 * np.abs(de).max()
    assert {"Sc_history", "D_history"} <= set(mc.predictor_state())


def test_line_ahead_is_the_least_squares_line():
    """fcm.predictor.line_ahead against closed forms: a line's points give its next value
    exactly, two points give 2 p1 - p0 (the predictor's extrapolation before the fit), one
    point itself; the weights sum to 1 and their norm is the stated noise factor
    sqrt(1/n + 3(n+1)/(n(n-1))), which 20 000 draws of unit noise reproduce to 2 % (the
    standard error of a variance from 20 000 draws is 1 %)."""
    from squirmsim.fcm.predictor import line_ahead, line_ahead_noise, line_ahead_weights

    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(2, 4, 3, 3))
    for n in (2, 3, 8):
        pts = [a + b * j for j in range(n)]
        assert np.allclose(line_ahead(pts), a + b * n, atol=1e-12)
        w = line_ahead_weights(n)
        assert math.isclose(float(w.sum()), 1.0, abs_tol=1e-12)
        assert math.isclose(line_ahead_noise(n), math.sqrt(1 / n + 3 * (n + 1) / (n * (n - 1))), rel_tol=1e-12)
        noise = rng.normal(size=(n, 20000))
        assert abs(float(np.std(w @ noise)) / line_ahead_noise(n) - 1.0) < 0.02
    assert np.allclose(line_ahead_weights(2), [-1.0, 2.0])
    assert line_ahead([a]) is a and line_ahead([]) is None
    assert math.isclose(line_ahead_noise(2), math.sqrt(5.0)) and line_ahead_noise(8) < 0.8


def test_fitted_line_takes_the_random_flow_out_of_the_warm_start():
    """The paper's 15 % squirmers in a box of 80 um (147 of them, the split rigidity map
    forced), Brownian, fast method: the warm start's fine-coarse difference carries the
    random flow's response, which the two-point line doubles. The least-squares line of
    the Model's choice (NOISY_HISTORY points, a steady gait) leaves under half the warm
    residual and fewer fine corrections over steps 10-29 (measured: 1.06 against 3.61 of
    the CG target, 10 corrections against 20); both meet the CG tolerance, so their
    positions agree to it times the ~6 um the squirmers swim in 30 steps (6e-3; measured
    2.2e-4)."""
    from squirmsim import Simulation
    from squirmsim.fcm.predictor import NOISY_HISTORY
    from squirmsim.scene import load_scene

    out = {}
    for history in (2, None):
        sc = load_scene(
            "configs/paper/phi_15.toml",
            ['solver.method="fast"', "domain.box=80", "species.tracer.count=20", "solver.threads=2"],
        )
        sim = Simulation(sc)
        assert sim.model.engine.coarse.use_dense_rigidity(max_rigid=0)
        assert sim.model.predictor.history == NOISY_HISTORY
        if history is not None:
            sim.model.predictor.history = history
        warm, fine = [], 0
        for n in range(30):
            k = sim.model.fine_corrections
            sim.step()
            assert sim.model.cg_residual <= sim.model.engine.cg_tolerance
            if n >= 10:
                warm.append(sim.model.warm_residual / sim.model.engine.cg_tolerance)
                fine += sim.model.fine_corrections - k
        out[history] = (float(np.mean(warm)), fine, sim.positions().copy())
    (w2, f2, Y2), (wn, fn, Yn) = out[2], out[None]
    assert wn < 0.5 * w2 and fn < f2, (out[2][:2], out[None][:2])
    assert np.abs(Yn - Y2).max() < 1e-2, np.abs(Yn - Y2).max()


def test_a_beat_gets_a_coarse_grid_its_warm_start_can_follow():
    """The C. reinhardtii scene (beta 0.12, 2.2 %) in a box of 100 um (42 squirmers, fast
    method, Brownian): its modes change within a step (9.4 steps a beat), and so does the
    coarse grid's error on them, which the extrapolated fine-coarse difference then cannot
    follow. At COARSE_ACCURACY of the CG tolerance (50³) the warm residual over steps 10-29
    is 0.84 of the CG target with fine corrections (measured: 3); at the Model's choice for a
    beat, BEATING_COARSE_ACCURACY (54³), 0.19 and none. A steady gait keeps the coarser grid."""
    from squirmsim import Simulation
    from squirmsim import model as model_module
    from squirmsim.fcm.engine import BEATING_COARSE_ACCURACY, COARSE_ACCURACY
    from squirmsim.scene import load_scene

    sets = ['solver.method="fast"', "domain.box=100", "species.tracer.count=10", "solver.threads=2"]
    out = {}
    for acc in (COARSE_ACCURACY, BEATING_COARSE_ACCURACY):
        keep = model_module.BEATING_COARSE_ACCURACY
        model_module.BEATING_COARSE_ACCURACY = acc
        try:
            sim = Simulation(load_scene("configs/paper/chlamy_beta_0.12_2.2.toml", sets))
        finally:
            model_module.BEATING_COARSE_ACCURACY = keep
        warm, fine = [], 0
        for n in range(30):
            k = sim.model.fine_corrections
            sim.step()
            if n >= 10:
                warm.append(sim.model.warm_residual / sim.model.engine.cg_tolerance)
                fine += sim.model.fine_corrections - k
        out[acc] = (float(np.mean(warm)), float(np.max(warm)), fine, sim.model.engine.coarse.coarse.stokes.grid[0])
    (w1, _, f1, g1), (w3, m3, f3, g3) = out[COARSE_ACCURACY], out[BEATING_COARSE_ACCURACY]
    assert g3 > g1 and w3 < 0.5 * w1 and m3 < 1.0 and f3 == 0 < f1, out
    steady = load_scene("configs/paper/steady_beta_0.12_2.2.toml", sets)
    assert engine_options(steady, 1).coarse_accuracy == COARSE_ACCURACY
    assert (
        engine_options(load_scene("configs/paper/chlamy_beta_0.12_2.2.toml", sets), 1).coarse_accuracy
        == BEATING_COARSE_ACCURACY
    )


def test_old_checkpoints_give_the_two_point_history():
    """A checkpoint written before the fitted line kept the last two coarse solutions as
    "Sc" and "Sc_prev": restored, they are the histories' two points, S - Sc the difference."""
    from squirmsim.fcm.predictor import RigidityPredictor

    rng = np.random.default_rng(4)
    S, S_prev, Sc, Sc_prev = rng.normal(size=(4, 3, 3, 3))
    rigid = np.array([True, True, False])
    p = RigidityPredictor(3, rigid, history=8)
    p.S = S
    p.restore({"S_prev": S_prev, "Sc": Sc, "Sc_prev": Sc_prev})
    assert np.array_equal(np.stack(p.Sc_history), np.stack([Sc_prev, Sc]))
    assert np.array_equal(np.stack(p.D_history), np.stack([S_prev - Sc_prev, S - Sc]))
    again = RigidityPredictor(3, rigid, history=8)
    again.S = S
    again.restore(p.state())
    assert np.array_equal(np.stack(again.D_history), np.stack(p.D_history))
    with pytest.raises(ValueError, match="history"):
        RigidityPredictor(3, rigid, history=1)


def _small_run(tmp_path, tag, threads, steps=16):
    import squirmsim.run as runmod

    sc = scene(
        10.0,
        [
            dict(
                name="squirmer",
                radius=2.5,
                count=2,
                positions=[[2.5, 2.5, 2.5], [7.0, 6.5, 6.0]],
                swim_speed=2.0,
                beta=-0.5,
                orientations=[[1.0, 0.2, 0.0], [0.0, -1.0, 0.3]],
            ),
            dict(
                name="tracer",
                radius=0.5,
                count=4,
                rigid=False,
                positions=[[5.6, 2.2, 2.1], [2.0, 5.0, 7.0], [8.0, 8.0, 1.0], [7.0, 3.0, 8.0]],
            ),
        ],
        kT=0.05,
        dt=0.02,
        steps=steps,
        seed=8,
        steric={"enabled": True},
        tolerance=1e-3,
        threads=threads,
        every=2,
        path=str(tmp_path / f"{tag}.h5"),
    )
    sc.solver.fft_planning = "measure"
    sc.solver.precision = "single"
    sc.output.checkpoint_every = 5
    return runmod, sc


def _positions(path):
    import h5py

    with h5py.File(path, "r") as f:
        return {k: f[f"particles/{k}/position/value"][...] for k in ("squirmer", "tracer")}


def test_fast_run_bit_identical_for_1_and_2_threads_and_after_resume(tmp_path):
    """Measured plans + float32 grids + predictor + sub-stepped barrier, a Brownian run:
    threads 1 and 2 give the same bits; a run interrupted at step 7, FFTW's wisdom then
    forgotten (a new process), resumed from its checkpoint (wisdom and predictor history
    restored) on the other thread count, gives the same bits again."""
    from squirmsim.io import checkpoint as ckpt

    runmod, sc1 = _small_run(tmp_path, "t1", 1)
    runmod.run(sc1)
    _, sc2 = _small_run(tmp_path, "t2", 2)
    res = runmod.run(sc2)
    a, b = _positions(tmp_path / "t1.h5"), _positions(tmp_path / "t2.h5")
    for k in a:
        assert np.array_equal(a[k], b[k]), k
    assert res.stats["cg_iterations_sum"] < 16  # the predictor skipped most fine corrections

    class Interrupt:
        def __call__(self, n, steps, info):
            if n == 7:
                import os
                import signal

                os.kill(os.getpid(), signal.SIGTERM)

    _, sc3 = _small_run(tmp_path, "t3", 2)
    r = runmod.run(sc3, progress=Interrupt())
    assert r.interrupted
    state = ckpt.read(r.checkpoint)
    assert state["wisdom"] and {"S_prev", "Sc_history", "D_history"} <= set(state["predictor"])
    pyfftw.forget_wisdom()
    _, sc3b = _small_run(tmp_path, "t3", 1)
    runmod.run(sc3b, resume=True)
    c = _positions(tmp_path / "t3.h5")
    for k in a:
        assert np.array_equal(a[k], c[k]), k


def _squirmers_and_tracers(kT):
    sq = dict(PAIR_SQUIRMERS)
    tr = dict(
        name="tracer",
        radius=1.0,
        count=5,
        rigid=False,
        positions=[[2.0, 3.0, 4.0], [15.0, 5.0, 9.0], [5.0, 22.0, 14.0], [25.0, 25.0, 10.0], [8.0, 8.0, 14.2]],
        force=[0.0, 0.0, 2.0],
    )
    sc = scene(30.0, [sq, tr], kT=kT, dt=5e-4, steps=1, tolerance=1e-3, seed=5, steric=dict(enabled=True))
    sc.solver.fft_planning = "measure"
    sc.solver.precision = "single"
    return sc


@pytest.mark.parametrize("kT", [0.0, 6 * math.pi * ETA * 0.34])
def test_background_grid_averages_match_the_fine_gathers(kT):
    """Forced tracers (one touching a squirmer), rigid squirmers, with and without the random
    flow: the rigid particles' V and M taken from the flow's modes on the background grid
    give the velocities and rotations of the fine gathers to 2 x SUPPORT_SAFETY of the
    tolerance (both CGs converged far below it, so only the averages differ, each by its
    supports' truncation, <= SUPPORT_SAFETY x tolerance; measured ~5e-6 at tolerance 1e-4 on
    the paper's half box). A wrong mode map or scale moves them by O(1). The drifter's random
    velocities of the squirmers (from the cut random flow) agree as closely, and a step makes
    two fine gathers (drifter and corrector), the background grid taking the third."""
    sc = _squirmers_and_tracers(kT)
    model = Model(sc)
    e = model.engine
    b = e.background_grid()
    assert b is not None and all(g < n for g, n in zip(b.stokes.grid, e.stokes.grid))
    e.cg_tolerance = 1e-9
    Y = np.concatenate([s.positions for s in sc.species]).astype(float)
    p = np.tile([0.0, 0.0, 1.0], (model.N, 1))
    p[:2] = np.array([[0.0, 0.6, 0.8], [1.0, 0.0, 0.0]])
    field = model.random_flow(3)
    V1, W1 = model.velocities(Y, p, 0.0, background=field)
    model.S[:] = 0.0
    model.predictor.restore({})  # no history: S_prev, Sc_history, D_history (and F_prev) unset
    cut, model._noise_cut = model._noise_cut, None
    e._bg_fcm = False  # no background grid: every average on the fine grid
    V0, W0 = model.velocities(Y, p, 0.0, background=field)
    tol = 2 * SUPPORT_SAFETY * sc.solver.tolerance
    assert rel(V1, V0) < tol, rel(V1, V0)
    assert rel(W1[:2], W0[:2]) < tol, rel(W1[:2], W0[:2])
    if kT > 0:
        e._bg_fcm = b
        e.set_positions(Y)
        Vd = e.velocities_with_cut(field, cut[1])
        Vf = e.average(field, needM=np.zeros(model.N, bool))[0]
        assert rel(Vd[:2], Vf[:2]) < tol, rel(Vd[:2], Vf[:2])
        assert np.array_equal(Vd[2:], Vf[2:])
        model2 = Model(sc)
        step = INTEGRATORS["drifter-corrector"]
        step(model2, Y, p, 0, sc.time.dt)
        e2 = model2.engine
        e2.counts.clear()
        e2.background_grid().counts.clear()
        step(model2, Y, p, 1, sc.time.dt)
        assert e2.counts["gather"] == 2 + model2.cg_iterations
        assert e2.background_grid().counts["gather"] >= 2


def test_random_flow_joins_the_coarse_predictor_cg(monkeypatch):
    """The random flow's rigid response is solved in the coarse predictor's CG, not a CG of
    its own: two coarse CGs a step (the predictor's and the accepted residual's; a separate
    response made three, 9.9 coarse solves a step instead of 5.9 at the paper's 2.2 %), and
    one more for the first step's fine correction (no fine history there, see above), no
    fine correction after it, the warm residual a fraction of the target after the first step, and
    the same displacements (to the tolerance) whether the random strain at the squirmers
    comes from the background grid or from the fine gather (10 Brownian steps)."""
    import squirmsim.fcm.engine as engine

    calls = []
    pcg = engine._pcg
    monkeypatch.setattr(engine, "_pcg", lambda *a, **k: calls.append(1) or pcg(*a, **k))
    w1, d1, m1 = _predictor_run(True)
    assert len(calls) == 2 * 10 + 1, len(calls)
    w0, d0, m0 = _predictor_run(True, cut=False)
    assert m1.engine.background_grid() is not None and m1._noise_cut is not None and m0._noise_cut is None
    assert m1.fine_corrections == 1 and m0.fine_corrections == 1
    assert np.max(w1[1:]) < 0.5, w1
    assert np.abs(d1 - d0).max() < 1e-3 * np.abs(d0).max()


@pytest.mark.parametrize("precision", ["double", "single"])
def test_gathers_by_particle_match_the_plane_items(precision, monkeypatch):
    """kernels.gather_moments (the fast method's gathers) against gather_planes, an
    independent loop structure over the same tables: V and M of a mix of particles, with
    and without a background, to 1e-12 of their largest values; V of everyone in plane
    order (average_velocity) likewise. A wrong moment term (e.g. dx for dy) misses by O(1).
    The gathers from the interleaved flow (gather_moments_lanes, gather_velocities: taken
    where engine.LANE_POINTS says they pay, forced here both ways) give the same bits."""
    from squirmsim.fcm import engine

    e = FCM([L] * 3, (40, 40, 40), ETA, RADII, rigid=[True, False, True, False], tolerance=1e-4, precision=precision)
    e.set_positions(Y0)
    kw = dict(rigid=[True, False, True, False], tolerance=1e-4, precision=precision, gather_by_particle=True)
    by_particle = FCM([L] * 3, (40, 40, 40), ETA, RADII, **kw)
    by_particle.set_positions(Y0)
    rng = np.random.default_rng(4)
    u = rng.normal(size=e.stokes.real.shape).astype(e.stokes.real_dtype)
    b = rng.normal(size=e.stokes.real.shape).astype(e.stokes.real_dtype)
    needV = np.array([True, False, True, True])
    needM = np.array([True, True, False, True])
    results = {}
    for lanes, points in ((False, np.inf), (True, 0.0)):
        monkeypatch.setattr(engine, "LANE_POINTS", points)
        monkeypatch.setattr(engine, "LANE_POINTS_BACKGROUND", points)
        for fcm in (e, by_particle):
            fcm._lanes.clear()
        out = results[lanes] = []
        for bg in (None, b):
            ref = e.average(u, needV=needV, needM=needM, background=bg)
            got = by_particle.average(u, needV=needV, needM=needM, background=bg)
            for x, y in zip(got, ref):
                assert rel(x, y) < 1e-12
            assert not got[0][1].any() and not got[1][2].any()  # left out as asked
            V = e.average_velocity(u, background=bg)
            assert rel(V, e.average(u, needV=np.ones(4, bool), needM=np.zeros(4, bool), background=bg)[0]) < 1e-12
            # V alone is gather_moments' V bit for bit, for supports read straight along z
            # and for those that wrap
            order = e._by_plane
            assert np.array_equal(V, e._gather_by_particle(u, bg, order, np.zeros(4, bool))[0])
            out += [*got, V]
        assert bool(e._lanes) == lanes and bool(by_particle._lanes) == lanes
    for x, y in zip(results[True], results[False]):
        assert np.array_equal(x, y)
    z0, wz = e._idx[:, 2, 0], 2 * e.m[:, 2] + 1
    straight = z0 + wz <= e.stokes.grid[2]
    assert straight.any() and not straight.all(), (z0, wz)
    assert (e._start[:, 0] < 0).any()  # a support wrapping below x = 0: the plane order's lowest key


def test_prefetched_gathers_are_the_same_bits():
    """kernels.gather_moments with its supports' lines prefetched (ahead > 0, as on fields
    out of L2: engine.prefetch_lines) gives V and M bit for bit as without, for supports
    read straight along z and for those that wrap, with and without a background, and a
    prefetch distance beyond a support's lines. prefetch_lines: on for the fast method's
    72³ float32 flow (4.5 MB), off for its 32³ rigidity grid (393 KB)."""
    from squirmsim.fcm import kernels
    from squirmsim.fcm.engine import prefetch_lines

    e = FCM([L] * 3, (40, 40, 40), ETA, RADII, rigid=[True, False, True, False], tolerance=1e-4)
    e.set_positions(Y0)
    rng = np.random.default_rng(5)
    u = rng.normal(size=e.stokes.real.shape).astype(e.stokes.real_dtype)
    b = rng.normal(size=e.stokes.real.shape).astype(e.stokes.real_dtype)
    sel = np.arange(4)
    needV = np.array([True, False, True, True])
    needM = np.array([True, True, False, True])
    z0, wz = e._idx[:, 2, 0], 2 * e.m[:, 2] + 1
    assert (z0 + wz <= e.stokes.grid[2]).any() and not (z0 + wz <= e.stokes.grid[2]).all()
    lines = int((2 * e.m[:, 0] + 1).max() * (2 * e.m[:, 1] + 1).max())
    for bg in (None, b):
        out = []
        for ahead in (0, 1, 2, lines + 5):
            V, M = np.zeros((4, 3)), np.zeros((4, 3, 3))
            kernels.gather_moments(
                u, u if bg is None else bg, bg is not None, sel, e._idx, e.m, e._tabD, e._tabT, e._dist, e.sigT,
                needV, needM, e.stokes.cell_volume, V, M, ahead,
            )  # fmt: skip
            out.append((V, M))
        assert np.abs(out[0][0]).max() > 0 and np.abs(out[0][1]).max() > 0
        for V, M in out[1:]:
            assert np.array_equal(V, out[0][0]) and np.array_equal(M, out[0][1])
    assert prefetch_lines(np.zeros((3, 72, 72, 72), np.float32)) == 2
    assert prefetch_lines(np.zeros((3, 32, 32, 32), np.float32)) == 0


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_four_lane_line_sums_add_in_the_scalar_order(dtype):
    """lanes.line_sums4 (the tracers' gathers' z-lines) against the same sums in Python
    floats, term by term in the order j = 0, 1, ...: equal to the last bit for lines of 1 to 9
    points, wrapping or not, on values of mixed magnitude (1e8 beside 1: another order of the
    additions, or a fused multiply-add, changes the low bits). interleave_components puts the
    components side by side with a zero fourth lane, and sums a background in float64."""
    from numba import njit

    from squirmsim.fcm import kernels
    from squirmsim.fcm.lanes import line_sums4

    @njit
    def one_line(w, ix, iy, idx, tab, p, n):
        return line_sums4(w, ix, iy, idx, tab, p, n)

    rng = np.random.default_rng(11)
    shape = (5, 6, 7)
    u = (rng.normal(size=(3, *shape)) * 10.0 ** rng.integers(-2, 9, size=(3, *shape))).astype(dtype)
    w = np.empty(shape + (4,), dtype)
    kernels.interleave_components(u, u, False, w)
    assert np.array_equal(w[..., :3], np.moveaxis(u, 0, -1)) and not w[..., 3].any()
    b = rng.normal(size=(3, *shape)).astype(dtype)
    w64 = np.empty(shape + (4,), np.float64)
    kernels.interleave_components(u, b, True, w64)
    assert np.array_equal(w64[..., :3], np.moveaxis(u.astype(np.float64) + b.astype(np.float64), 0, -1))
    tab = rng.normal(size=(4, 3, 9)) * 10.0 ** rng.integers(-3, 4, size=(4, 3, 9))
    idx = np.zeros((4, 3, 9), np.int64)
    idx[:, 2] = (rng.integers(0, shape[2], size=(4, 1)) + np.arange(9)) % shape[2]  # lines that wrap in z
    checked = 0
    for p in range(4):
        for n in range(1, 10):
            ix, iy = int(rng.integers(shape[0])), int(rng.integers(shape[1]))
            got = one_line(w, ix, iy, idx, tab, p, n)
            for c in range(4):
                want = 0.0
                for j in range(n):
                    want += float(tab[p, 2, j]) * float(w[ix, iy, idx[p, 2, j], c])
                assert got[c] == want, (p, n, c, got[c], want)
                checked += 1
    assert checked == 4 * 9 * 4


@pytest.mark.parametrize("precision", ["double", "single"])
def test_spread_into_lanes_is_spread_idx_bit_for_bit(precision, monkeypatch):
    """kernels.spread_lanes (the force density in four lanes, then made planar) against
    spread_idx: the same grid bit for bit, for particles forced by each term alone (F, G,
    S, H), by all of them, and by none, with supports that wrap, forced both ways through
    engine.SPREAD_LANE_POINTS; and the density is not zero (the test sees the terms)."""
    from squirmsim.fcm import engine

    radii = [1.0, 1.2, 0.9, 1.5, 1.1, 1.0]
    Y = np.array([[0.3, 2.0, 11.8], [4.1, 2.2, 5.0], [7.5, 8.0, 6.0], [3.0, 9.0, 10.5], [11.9, 0.2, 3.3], [6, 6, 6]])
    e = FCM([L] * 3, (40, 40, 40), ETA, radii, tolerance=1e-4, precision=precision)
    e.set_positions(Y)
    rng = np.random.default_rng(8)
    F, H = rng.normal(size=(6, 3)), rng.normal(size=(6, 3))
    G, S = rng.normal(size=(6, 3, 3)), rng.normal(size=(6, 3, 3))
    S = S + S.transpose(0, 2, 1)
    keep = {"F": [0, 4], "G": [1, 4], "S": [2, 4], "H": [3, 4]}  # 4 has every term, 5 none
    for name, arr in (("F", F), ("G", G), ("S", S), ("H", H)):
        arr[[p for p in range(6) if p not in keep[name]]] = 0.0
    grids = []
    for points in (np.inf, 0.0):
        monkeypatch.setattr(engine, "SPREAD_LANE_POINTS", points)
        e._lanes.clear()
        grids.append(e.spread(F=F, G=G, S=S, H=H).copy())
        assert bool(e._lanes) == (points == 0.0)
    assert np.abs(grids[0]).max() > 0
    assert np.array_equal(grids[0], grids[1])
    assert (e._start < 0).any() or (e._start + 2 * e.m >= 40).any()  # a support wraps


def test_plane_order_is_numpys_stable_argsort():
    """kernels.stable_order (average_velocity's visiting order, by counting) is NumPy's
    stable argsort of the same keys: many ties (12 550 keys in 5184 planes, as the fast
    method's tracers on 72²), few, none, a key at each end."""
    from squirmsim.fcm import kernels

    rng = np.random.default_rng(8)
    for n, nkeys in ((12550, 72 * 72), (7, 3), (0, 5), (40, 1000)):
        keys = rng.integers(0, nkeys, n)
        if n:
            keys[0], keys[-1] = nkeys - 1, 0
        assert np.array_equal(kernels.stable_order(keys, nkeys), np.argsort(keys, kind="stable"))
    with pytest.raises(ValueError, match="outside"):
        kernels.stable_order(np.array([2, -1]), 3)


def test_nonzero_rows_is_numpys_any():
    """kernels.nonzero_rows (which particles a spread or the fast method's forced set holds)
    is np.any(A != 0, axis=1): rows zero, nonzero in any column, NaN, -0.0, no rows."""
    from squirmsim.fcm import kernels

    rng = np.random.default_rng(9)
    A = rng.normal(size=(500, 9))
    A[rng.random(500) < 0.5] = 0.0
    A[3, 8], A[5, 0], A[7, 4] = np.nan, -0.0, 1e-300
    for X in (A, A[:, :3], np.zeros((0, 3))):
        assert np.array_equal(kernels.nonzero_rows(np.ascontiguousarray(X)), np.any(X != 0, axis=1))


def test_tables_of_the_active_particles_only():
    """set_positions(active=): the spread and the averages of the active particles equal the
    full tables' bit for bit; spreading or averaging one without tables is refused until
    activate() gives it its tables."""
    full = FCM([L] * 3, (40, 40, 40), ETA, RADII, rigid=[True, False, True, False], tolerance=1e-4)
    part = FCM([L] * 3, (40, 40, 40), ETA, RADII, rigid=[True, False, True, False], tolerance=1e-4)
    full.set_positions(Y0)
    part.set_positions(Y0, active=[0, 2])
    F = F0.copy()
    F[[1, 3]] = 0.0
    uf = full.flow(F=F)
    assert np.array_equal(part.flow(F=F), uf)
    only = np.array([True, False, True, False])
    for x, y in zip(part.average(uf, needV=only, needM=only), full.average(uf, needV=only, needM=only)):
        assert np.array_equal(x, y)
    with pytest.raises(ValueError, match="without tables"):
        part.flow(F=F0)
    with pytest.raises(ValueError, match="without tables"):
        part.average(uf)
    part.activate([1, 3])
    assert np.array_equal(part.flow(F=F0), full.flow(F=F0))


def test_positions_wrap_into_the_box_as_np_mod_does():
    """kernels.wrap_into_box is np.mod(Y, box) to the bit, on the values where a wrap can
    round: a tiny negative coordinate (which lands on the edge itself), -0.0, exact
    multiples of the edge, coordinates many boxes out, on an uneven box."""
    from squirmsim.fcm import kernels

    box = np.array([115.0, 57.5, 23.0 / 3.0])
    rng = np.random.default_rng(7)
    Y = rng.uniform(-5, 5, (4000, 3)) * box
    Y[:12] = [
        [-1e-17, -0.0, 0.0],
        [115.0, 57.5, 23.0 / 3.0],
        [-115.0, -57.5, -23.0 / 3.0],
        [230.0, -1e-300, 5e-324],
        [-5e-324, 1e17, -1e17],
        [np.nextafter(115.0, 0), np.nextafter(57.5, 1e3), np.nextafter(0.0, -1)],
        *rng.uniform(-1e6, 1e6, (6, 3)),
    ]
    got = kernels.wrap_into_box(Y, box)
    ref = np.mod(Y, box)
    assert np.array_equal(got.view(np.int64), ref.view(np.int64))  # -0.0 and 0.0 apart
    assert got[0, 0] == box[0]  # -1e-17 wraps onto the edge itself
    assert not np.shares_memory(got, Y)
