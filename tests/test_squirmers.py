"""Squirmers (model.md §3) against closed forms and the lattice-sum oracle."""

import math

import numpy as np
import pytest

from squirmsim.integrate import steppers
from squirmsim.model import Model
from squirmsim.physics import squirmers
from squirmsim.scene import parse_scene
from tests.reference import lattice

TOL = 1e-4


def _rows(a):
    return "[" + ", ".join("[" + ", ".join(f"{float(x)!r}" for x in r) + "]" for r in np.atleast_2d(a)) + "]"


def scene(L, species, *, steric=False, dt=1e-3, steps=1, tol=TOL, integrator="auto", extra=""):
    """A scene in code: species = list of dicts of TOML keys (positions/orientations arrays)."""
    parts = [f'[domain]\nbox = {L!r}\ngrid = "auto"\n[fluid]\nviscosity = 1.0\n']
    for sp in species:
        lines = ["[[species]]"]
        for k, v in sp.items():
            if isinstance(v, np.ndarray):
                lines.append(f"{k} = {_rows(v)}")
            elif isinstance(v, str):
                lines.append(f'{k} = "{v}"')
            elif isinstance(v, bool):
                lines.append(f"{k} = {'true' if v else 'false'}")
            else:
                lines.append(f"{k} = {v!r}")
        parts.append("\n".join(lines) + "\n")
    parts.append(f"[steric]\nenabled = {'true' if steric else 'false'}\n")
    parts.append(f'[time]\ndt = {dt!r}\nsteps = {steps}\nintegrator = "{integrator}"\n')
    parts.append(f'[solver]\ntolerance = {tol!r}\nthreads = 0\n[output]\npath = "unused.h5"\n{extra}')
    return parse_scene("\n".join(parts))


def unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


@pytest.mark.parametrize("beta", [-3.0, 0.0, 0.5, 3.0])
def test_isolated_squirmer_swims_at_periodic_speed(beta):
    a, L, U = 1.0, 10.0, 2.0
    rng = np.random.default_rng(int(10 * beta) + 40)
    p = unit(rng.standard_normal(3))
    Y = rng.uniform(0, L, 3)
    m = Model(scene(L, [dict(name="sq", radius=a, positions=Y[None], orientations=p[None], swim_speed=U, beta=beta)]))
    V, W = m.velocities(Y[None], p[None], 0.0)
    ref = U * (1 - 4 * math.pi / 3 * (a / L) ** 3) * p
    assert np.abs(V[0] - ref).max() <= TOL * U
    assert np.abs(W[0]).max() <= TOL * U / a
    if beta != 0.0:
        # the image strain gives a small but non-zero rigidity stresslet (model.md §3)
        assert np.abs(m.S[0]).max() > 0


def _grid_nodes(m, centre, rmin, count, rng):
    h = m.engine.h
    n = np.asarray(m.grid)
    idx = np.stack(np.meshgrid(*[np.arange(k) for k in n], indexing="ij"), -1).reshape(-1, 3)
    x = idx * h
    d = x - centre
    d -= m.box * np.round(d / m.box)
    r = np.linalg.norm(d, axis=1)
    keep = np.flatnonzero(r >= rmin)
    pick = rng.choice(keep, size=min(count, keep.size), replace=False)
    return idx[pick], x[pick], d[pick]


def test_flow_field_against_lattice_and_blake():
    """The stored flow field at nodes r >= 3a.

    A nodal field carries the band-limit error of one Gaussian factor (an averaged
    velocity carries two): measured 2.0e-4 U at solver tolerance 1e-4 and 1.8e-5 U at
    1e-5 (support widening changes nothing), so the 1e-4 U requirement is tested at 1e-5.
    """
    a, L, U, beta = 1.0, 16.0, 1.0, 0.5
    p = unit([0.3, -0.4, 0.87])
    Y = np.array([7.9, 8.3, 8.1])
    m = Model(
        scene(
            L, [dict(name="sq", radius=a, positions=Y[None], orientations=p[None], swim_speed=U, beta=beta)], tol=1e-5
        )
    )
    m.velocities(Y[None], p[None], 0.0)
    u = m.engine.last_flow
    rng = np.random.default_rng(3)
    idx, x, d = _grid_nodes(m, Y, 3 * a, 150, rng)
    ug = u[:, idx[:, 0], idx[:, 1], idx[:, 2]].T
    ref = lattice.squirmer_lattice(L, Y[None], [a], U, beta, p[None], [True], points=x)["u"]
    assert np.abs(ug - ref).max() <= 1e-4 * U
    # Blake's unbounded flow differs by (i) the periodic back-flow -(4 pi/3)(a/L)^3 U p,
    # (ii) the image stresslets' linear flow, |G|/(eta L^3) r with |G| = (8 pi/3) eta a^2 |B2|,
    # and (iii) the Gaussian regularisation, which outside the envelope multiplies Blake's
    # (a/r)^4 terms of the G mode by 3/pi instead of 1 (derived in tests/reference/lattice.py):
    # |3/pi - 1| |B2| (a/r)^4 times at most 2 for the two angular factors.
    blake = lattice.blake_flow(d, p, a, U, beta)
    r = np.linalg.norm(d, axis=1)
    B2 = beta * 1.5 * U
    bound = (
        (4 * math.pi / 3) * (a / L) ** 3 * U
        + (8 * math.pi / 3) * a**2 * abs(B2) * r / L**3
        + 2 * abs(3 / math.pi - 1) * abs(B2) * (a / r) ** 4
    )
    err = np.linalg.norm(ug - blake, axis=1)
    assert np.all(err <= bound), (err / bound).max()
    # and Blake is a real reference near the squirmer, where its flow dwarfs the bound
    near = r < 4 * a
    assert near.sum() >= 5 and np.median(np.linalg.norm(blake[near], axis=1) / bound[near]) > 2


@pytest.mark.parametrize("case", ["pushers", "pullers", "mixed_with_tracers"])
def test_squirmer_groups_against_lattice(case):
    L = 10.0
    Y = np.array([[2.0, 3.0, 4.0], [4.6, 3.4, 4.2], [3.1, 5.7, 3.0]])
    p = unit([[1.0, 0.2, 0.0], [-0.7, 0.1, 0.7], [0.1, -1.0, 0.3]])
    if case == "pushers":
        species = [dict(name="sq", radius=1.0, positions=Y[:2], orientations=p[:2], swim_speed=1.0, beta=-2.0)]
        radii, U, beta, rigid, n = [1.0, 1.0], [1.0, 1.0], [-2.0, -2.0], [True, True], 2
        Y, p = Y[:2], p[:2]
    elif case == "pullers":
        species = [dict(name="sq", radius=1.0, positions=Y, orientations=p, swim_speed=1.0, beta=1.5)]
        radii, U, beta, rigid, n = [1.0] * 3, [1.0] * 3, [1.5] * 3, [True] * 3, 3
    else:
        T = np.array([[3.3, 3.0, 6.0], [5.5, 5.0, 4.8]])
        species = [
            dict(name="sq", radius=1.2, positions=Y[:2], orientations=p[:2], swim_speed=1.0, beta=0.5),
            dict(name="tracer", radius=0.5, positions=T, rigid=False),
        ]
        Y = np.vstack([Y[:2], T])
        p = np.vstack([p[:2], [[0, 0, 1], [0, 0, 1]]])
        radii, U, beta, rigid, n = (
            [1.2, 1.2, 0.5, 0.5],
            [1.0, 1.0, 0, 0],
            [0.5, 0.5, 0, 0],
            [True, True, False, False],
            4,
        )
    m = Model(scene(L, species))
    V, W = m.velocities(Y, p, 0.0)
    ref = lattice.squirmer_lattice(L, Y, radii, U, beta, p, rigid)
    assert np.abs(V - ref["V"]).max() <= TOL
    sw = np.asarray(U) > 0
    assert np.abs(W[sw] - ref["Omega"][sw]).max() <= TOL / min(radii)
    assert m.cg_residual <= m.engine.cg_tolerance
    # the test can tell: pair interactions move each squirmer by far more than TOL
    iso = 1.0 * (1 - 4 * math.pi / 3 * (radii[0] / L) ** 3)
    assert np.abs(V[0] - iso * p[0]).max() > 30 * TOL
    assert n == len(Y)


def test_passive_switch_is_bit_identical_to_passive_spheres():
    L = 10.0
    Y = np.array([[2.0, 3.0, 4.0], [4.6, 3.4, 4.2]])
    p = unit([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    base = dict(name="big", radius=1.0, positions=Y, force=[0.0, 0.1, -1.0])
    a = Model(scene(L, [dict(base, swim_speed=0.0, flow=False, orientations=p, beta=0.5)]))
    b = Model(scene(L, [base]))
    Va, _ = a.velocities(Y, p, 0.0)
    Vb, _ = b.velocities(Y, p, 0.0)
    assert np.array_equal(Va, Vb)


def test_no_flow_swimmers_go_straight_until_they_collide():
    L = 20.0
    Y = np.array([[3.0, 3.0, 3.0], [3.0, 12.0, 10.0], [10.0, 10.0, 15.0], [14.5, 10.0, 15.0]])
    p = unit([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
    U, dt = 1.0, 0.02
    m = Model(
        scene(
            L, [dict(name="sq", radius=1.0, positions=Y, orientations=p, swim_speed=U, flow=False)], steric=True, dt=dt
        )
    )
    Yt, pt = Y.copy(), p.copy()
    # the last pair closes its gap of 2.5 a at 2U and enters the barrier range (2.2 a) after 57 steps
    for n in range(50):
        Yt, pt, V = steppers.midpoint(m, Yt, pt, n, dt)
    np.testing.assert_allclose(Yt, Y + U * 50 * dt * p, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(pt, p)
    for n in range(50, 150):
        Yt, pt, V = steppers.midpoint(m, Yt, pt, n, dt)
    # the colliding pair is stopped by the barrier, inside its range (barrier forces make
    # flow, so the free swimmers now drift slightly: no exactness asserted after contact)
    r = np.linalg.norm(Yt[3] - Yt[2])
    assert 2.0 * 0.9 < r < 2.0 * 1.1


def _chlamy_shapes(t, phase):
    """model.md §3 verbatim (phased terms as written there): U(t)/a, B2(t)/a."""
    w = 2 * math.pi / 0.0189
    x = w * t + phase
    u = 49.54 + 122.24 * np.sin(x) - 34.724 * np.cos(x) - 8.44 * np.sin(2 * x) - 12.76 * np.cos(2 * x)
    b = (
        4.5347
        + 91.4529 * np.sin(x + 0.1666)
        + 64.0530 * np.cos(x + 1.7373)
        - 92.6420 * np.sin(2 * x + 2.0054)
        - 84.7192 * np.cos(2 * x + 3.5761)
        - 5.9849 * np.sin(3 * x - 1.7125)
        - 10.4545 * np.cos(3 * x - 0.9154)
    )
    return u, b


@pytest.mark.parametrize("beta", [0.12, 0.5, -1.0, 0.0])
def test_chlamydomonas_gait_rule(beta):
    """model.md §3: one common factor scales U(t) and B2(t) so that mean U = swim_speed,
    then B2 x beta/0.12 (the fitted shapes are the paper's tuned beta-bar = 0.12)."""
    from squirmsim.scene import CHLAMYDOMONAS as g

    U, phase = 100.0, 0.7
    beat = squirmers.Beat(
        [U],
        [beta],
        [g.period],
        [(g.U.mean, g.U.sin, g.U.cos)],
        [(g.B2.mean, g.B2.sin, g.B2.cos)],
        [phase],
        ["chlamydomonas"],
    )
    t = np.arange(64) * g.period / 64  # exact means for trigonometric polynomials of degree < 32
    U_t, B1, B2 = np.array([beat.modes(ti) for ti in t])[:, :, 0].T
    assert abs(U_t.mean() / U - 1) < 1e-13
    np.testing.assert_allclose(B1, 1.5 * U_t, rtol=1e-15)
    u_shape, b_shape = _chlamy_shapes(t, phase)
    s = U / 49.54  # the common factor
    np.testing.assert_allclose(U_t, s * u_shape, rtol=0, atol=1e-11 * U)
    np.testing.assert_allclose(B2, s * b_shape * beta / 0.12, rtol=0, atol=1e-11 * U)
    if beta == 0.12:  # the fitted gait unchanged: its B2/U ratio at every t, mean(B2)/mean(B1) 0.061
        np.testing.assert_allclose(B2 * u_shape, U_t * b_shape, rtol=0, atol=1e-9 * U * 100)
        assert abs(B2.mean() / B1.mean() - 4.5347 / (1.5 * 49.54)) < 1e-12


def test_model_uses_the_chlamydomonas_rule():
    """The engine's beat of a scene with gait = "chlamydomonas" follows the tuned rule."""
    import dataclasses

    from squirmsim.scene import CHLAMYDOMONAS

    a, L, U, beta = 1.0, 10.0, 3.0, 0.5
    sc = scene(
        L,
        [
            dict(
                name="sq",
                radius=a,
                positions=np.array([[5.0, 5.0, 5.0]]),
                orientations=np.array([[0.0, 0.0, 1.0]]),
                swim_speed=U,
                beta=beta,
            )
        ],
    )
    sc.species[0] = dataclasses.replace(sc.species[0], gait=CHLAMYDOMONAS, phases=np.zeros(1))
    m = Model(sc)
    t = np.arange(64) * CHLAMYDOMONAS.period / 64
    Ut, _, B2 = np.array([m.beat.modes(ti) for ti in t])[:, :, 0].T
    u_shape, b_shape = _chlamy_shapes(t, 0.0)
    np.testing.assert_allclose(Ut, U / 49.54 * u_shape, rtol=0, atol=1e-11 * U)
    np.testing.assert_allclose(B2, U / 49.54 * b_shape * beta / 0.12, rtol=0, atol=1e-11 * U)


def test_custom_gait_mean_ratio_is_beta():
    """A custom table has no tuned beta: its shapes are scaled so mean(B2)/mean(B1) = beta."""
    U, beta, T = 2.0, 0.7, 1.0
    beat = squirmers.Beat([U], [beta], [T], [(3.0, (1.0,), (0.5,))], [(0.8, (0.3, 0.2), ())], [0.4], ["fourier"])
    t = np.arange(16) * T / 16
    U_t, B1, B2 = np.array([beat.modes(ti) for ti in t])[:, :, 0].T
    assert abs(U_t.mean() / U - 1) < 1e-13
    assert abs(B2.mean() / B1.mean() - beta) < 1e-13
    # one common factor for U: the shape U(t)/mean is kept
    x = 2 * math.pi * t / T + 0.4
    np.testing.assert_allclose(U_t, U / 3.0 * (3.0 + np.sin(x) + 0.5 * np.cos(x)), rtol=1e-13)


def test_gait_series_of_unequal_lengths():
    """A cos-only or longer-sin series is a real beat, not a silent steady one."""
    beat = squirmers.Beat([1.0], [0.5], [1.0], [(1.0, (), (0.5,))], [(1.0, (0.2, 0.1), ())], [0.0])
    assert beat.time_dependent
    assert abs(beat.speed(0.0)[0] - 1.5) < 1e-14  # mean 1 + 0.5 cos(0)
    assert abs(beat.modes(0.25)[2][0] - 0.75 * (1.0 + 0.2)) < 1e-14  # B2 = 0.75 (1 + 0.2 sin(pi/2) + 0.1 sin(pi))


def test_time_dependent_squirmer_advances_one_mean_speed_per_beat():
    a, L, U = 1.0, 10.0, 1.0
    T = 1.0
    p = unit([0.2, 0.5, -0.84])
    Y = np.array([[5.0, 5.0, 5.0]])
    gait = (
        "{ period = 1.0, U = { mean = 1.0, sin = [2.0, 0.3], cos = [-0.5, 0.1] }, "
        "B2 = { mean = 0.4, sin = [1.0], cos = [0.5] } }"
    )
    txt_scene = scene(L, [dict(name="sq", radius=a, positions=Y, orientations=p[None], swim_speed=U, beta=0.5)])
    sp = txt_scene.species[0]
    from squirmsim.scene_types import FourierSeries, Gait

    sp.gait = Gait("fourier", T, FourierSeries(1.0, (2.0, 0.3), (-0.5, 0.1)), FourierSeries(0.4, (1.0,), (0.5,)))
    sp.phases = np.zeros(1)
    m = Model(txt_scene)
    assert m.physics.time_dependent and gait
    steps = 40
    dt = T / steps
    Yt, pt = Y.copy(), p[None].copy()
    for n in range(steps):
        Yt, pt, V = steppers.midpoint(m, Yt, pt, n, dt)
    disp = Yt[0] - Y[0]
    ref = U * T * (1 - 4 * math.pi / 3 * (a / L) ** 3) * p
    # the midpoint rule integrates a degree-2 trigonometric polynomial over its period exactly
    assert np.abs(disp - ref).max() <= TOL * U * T


def test_beat_window_means_are_the_quadrature_of_the_series():
    """modes(t, span) is the mean of modes over [t - span/2, t + span/2]: against a dense
    trapezoid rule of the point values (error ~1e-9 here); span = T gives the beat means."""
    U, beta, T = 2.0, 0.7, 1.0
    U_shape, B2_shape = (3.0, (1.0, 0.4), (0.5,)), (0.8, (0.3, 0.2), (0.1,))
    beat = squirmers.Beat([U], [beta], [T], [U_shape], [B2_shape], [0.4], ["fourier"])
    for t, span in ((0.13, 0.1), (0.6, 0.37), (0.25, 0.9), (0.4, T)):
        ts = np.linspace(t - span / 2, t + span / 2, 20001)
        pts = np.array([np.array(beat.modes(x))[:, 0] for x in ts])
        w = np.full(ts.size, 1.0)
        w[0] = w[-1] = 0.5
        quad = (w[:, None] * pts).sum(axis=0) / w.sum()
        np.testing.assert_allclose(np.array(beat.modes(t, span))[:, 0], quad, rtol=1e-8, atol=1e-10)
    Um, B1m, B2m = (x[0] for x in beat.modes(0.3, T))
    assert Um == pytest.approx(U, rel=1e-13) and B2m / B1m == pytest.approx(beta, rel=1e-13)
    assert beat.modes(0.3, 0.0)[0][0] == beat.speed(0.3)[0]  # span 0: the point value


@pytest.mark.parametrize("stepper", ["euler", "midpoint", "drifter_corrector"])
def test_each_step_moves_a_beating_squirmer_by_the_beat_integral(stepper):
    """One step of a third of a beat, started mid-beat: the swimmer moves by the exact
    integral of U over the step (times the periodic box's self-mobility factor), whatever
    the stepper. Point values of U would be off by tens of percent here (a degree-2 beat
    sampled at 1 or 2 points in a third of its period)."""
    a, L, T = 1.0, 10.0, 1.0
    p = unit([0.2, 0.5, -0.84])
    Y = np.array([[5.0, 5.0, 5.0]])
    sc = scene(L, [dict(name="sq", radius=a, positions=Y, orientations=p[None], swim_speed=1.0, beta=0.5)])
    from squirmsim.scene_types import FourierSeries, Gait

    U_t, B2_t = FourierSeries(1.0, (2.0, 0.3), (-0.5, 0.1)), FourierSeries(0.4, (1.0,), (0.5,))
    sc.species[0].gait = Gait("fourier", T, U_t, B2_t)
    sc.species[0].phases = np.zeros(1)
    m = Model(sc)
    dt, n = T / 3, 1  # the step [T/3, 2T/3]
    t0, t1 = n * dt, (n + 1) * dt

    def antiderivative(t):  # of U(t) = 1 + 2 sin wt + 0.3 sin 2wt - 0.5 cos wt + 0.1 cos 2wt
        w = 2 * math.pi / T
        return (
            t
            - 2 * math.cos(w * t) / w
            - 0.3 * math.cos(2 * w * t) / (2 * w)
            - 0.5 * math.sin(w * t) / w
            + (0.1 * math.sin(2 * w * t) / (2 * w))
        )

    ref = (antiderivative(t1) - antiderivative(t0)) * (1 - 4 * math.pi / 3 * (a / L) ** 3) * p
    Yn, _, _ = getattr(steppers, stepper)(m, Y.copy(), p[None].copy(), n, dt)
    assert np.abs(Yn[0] - Y[0] - ref).max() <= TOL * np.linalg.norm(ref)


def test_orientation_stays_unit_over_a_million_steps():
    rng = np.random.default_rng(0)
    p = unit(rng.standard_normal((1, 3)))
    theta = 1e-2 * rng.standard_normal((1_000_000, 3))
    for k in range(1_000_000):
        p = squirmers.rotate(p, theta[k : k + 1])
    assert abs(np.linalg.norm(p) - 1) < 1e-14


def test_crossing_the_boundary_keeps_velocity():
    a, L, U = 1.0, 10.0, 1.0
    p = unit([1.0, 0.3, 0.0])
    m = Model(
        scene(
            L, [dict(name="sq", radius=a, positions=[[5.0, 5.0, 5.0]], orientations=p[None], swim_speed=U, beta=-1.0)]
        )
    )
    ref = U * (1 - 4 * math.pi / 3 * (a / L) ** 3) * p
    for x in (9.6, 9.99, 10.0, 10.2, 0.1):
        V, _ = m.velocities(np.array([[x, 5.0, 5.0]]), p[None], 0.0)
        assert np.abs(V[0] - ref).max() <= TOL * U


@pytest.mark.slow
def test_head_on_collision_and_pinned_tracer():
    L = 16.0
    Y = np.array([[5.0, 8.0, 8.0], [11.0, 8.0, 8.0], [8.0, 8.0, 8.0]])
    p = unit([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    sc = scene(
        L,
        [
            dict(name="sq", radius=2.0, positions=Y[:2], orientations=p[:2], swim_speed=1.0, beta=0.5),
            dict(name="tracer", radius=0.5, positions=Y[2:], rigid=False),
        ],
        steric=True,
        dt=0.005,
        tol=1e-3,
    )
    m = Model(sc)
    Yt, pt = Y.copy(), p.copy()
    rmin = np.inf
    # the squirmers touch the tracer after ~0.25 time units (50 steps), then squeeze it;
    # dt keeps the tracer's relaxation in the barrier (rate ~ 70 / time unit) resolved
    for n in range(250):
        Yt, pt, V = steppers.midpoint(m, Yt, pt, n, 0.005)
        assert np.all(np.isfinite(Yt))
        for i, j in ((0, 1), (0, 2), (1, 2)):
            s = m.radii[i] + m.radii[j]
            d = Yt[i] - Yt[j]
            d -= L * np.round(d / L)
            rmin = min(rmin, np.linalg.norm(d) / s)
    assert rmin > 0.7  # the barrier held (the overlap stop would have raised)
    assert rmin < 1.1  # and it was needed


@pytest.mark.slow
def test_strong_squirmers_dense_suspension_stays_stable():
    """beta = +-5 at phi = 15 %: no blow-up, CG converges every step (iterations printed)."""
    L, a = 8.0, 1.0
    n = int(round(0.15 * L**3 / (4 / 3 * math.pi)))
    half = n // 2
    txt = f"""
[domain]
box = {L}
[fluid]
viscosity = 1.0
[[species]]
name = "pushers"
radius = {a}
count = {half}
swim_speed = 1.0
beta = -5.0
[[species]]
name = "pullers"
radius = {a}
count = {n - half}
swim_speed = 1.0
beta = 5.0
[time]
dt = 0.01
steps = 2000
integrator = "euler"
seed = 4
[solver]
tolerance = 1e-3
[output]
path = "unused.h5"
"""
    m = Model(parse_scene(txt))
    from squirmsim.run import initial_state

    Y, p = initial_state(m.scene, m)
    its = []
    for k in range(2000):
        Y, p, V = steppers.euler(m, Y, p, k, 0.01)
        its.append(m.cg_iterations)
        assert m.cg_residual <= m.engine.cg_tolerance
    assert np.all(np.isfinite(Y)) and np.all(np.isfinite(p))
    print(f"beta=+-5, phi=15%: {n} squirmers, CG iterations mean {np.mean(its):.1f} max {max(its)}")
    assert np.abs(np.linalg.norm(p, axis=1) - 1).max() < 1e-12


def test_two_grid_rigidity_matches_lattice_and_single_grid():
    """Large rigid squirmers among small tracers: the rigidity CG runs on a coarse grid.

    The fine-grid residual still decides convergence, so both solvers must meet the same
    tolerance against the lattice sum; the two-grid one with fewer fine solves."""
    from squirmsim.fcm import accuracy
    from squirmsim.fcm.engine import FCM

    L = 20.0
    Y = np.array([[5.0, 5.0, 5.0], [12.5, 6.0, 5.5], [8.6, 9.7, 5.2], [14.0, 13.0, 12.0]])
    radii = np.array([3.0, 3.0, 0.6, 0.6])
    rigid = np.array([True, True, False, False])
    p = unit([[1, 0, 0], [-0.6, 0.8, 0], [0, 0, 1], [0, 0, 1.0]])
    U, beta = np.array([1.0, 1.0, 0, 0]), np.array([0.5, -1.0, 0, 0])
    H, G, W, K = squirmers.squirming_modes(radii[:2], 1.5 * U[:2], 1.5 * U[:2] * beta[:2], p[:2], 1.0)
    GG, HH, KK = np.zeros((4, 3, 3)), np.zeros((4, 3)), np.zeros((4, 3, 3))
    GG[:2], HH[:2], KK[:2] = G, H, K
    grid = accuracy.auto_grid((L,) * 3, accuracy.max_spacing([(accuracy.sigma_delta(0.6), False)], TOL))
    ref = lattice.squirmer_lattice(L, Y, radii, U, beta, p, rigid, kmax_factor=6.0)
    out = {}
    for mode in ("auto", "off"):
        e = FCM((L,) * 3, grid, 1.0, radii, rigid=rigid, rotation=rigid, tolerance=TOL, two_grid=mode)
        assert (e.coarse is not None) == (mode == "auto")
        e.set_positions(Y)
        s = e.solve(G=GG, H=HH, K=KK)
        V = s.V.copy()
        V[:2] += U[:2, None] * p[:2] - W
        assert s.residual <= e.cg_tolerance
        assert np.abs(V - ref["V"]).max() <= TOL
        out[mode] = s
    assert out["auto"].iterations < out["off"].iterations
    assert out["auto"].coarse_iterations > 0
