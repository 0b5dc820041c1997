"""A film between stress-free walls (squirmsim.fcm.walls), against independent references.

* the lattice-sum oracle with each particle's mirror image (tests/reference/lattice.py on
  the doubled box): one sphere from h = 1.2a to Lz/2, a pair of unequal radii, a
  rectangular box (the contract tests run the same on rigid and free spheres, both
  methods: tests/test_engine_contract.py);
* the image term against the closed-form FCM pair mobility at separation 2h (model.md §2),
  whose far field is μ∥/μ0 = 1 + 3a/(8h), μ⊥/μ0 = 1 - 3a/(4h);
* free slip on the walls: u_z = 0 and a mirror-even u_x, u_y (so ∂u_x/∂z = ∂u_y/∂z = 0);
* the FDT of the symmetrised random flow, and the drifter-corrector's thermal drift
  kT ∂M_zz/∂z against finite differences of the deterministic mobility;
* a squirmer's reorientation by its images, θ̇ = (3a²B2/16) sin θ cos θ (1/h³ + 1/(Lz-h)³)
  (Lopez & Lauga 2014 for one free-slip wall, both walls added);
* the fast method against the full model in a film.
"""

from __future__ import annotations

import numpy as np
import pytest

from squirmsim.fcm import accuracy
from squirmsim.fcm.engine import FCM
from squirmsim.fcm.mirror import MIRROR, doubled_box, mirror_positions, with_images
from squirmsim.fcm.walls import MirrorWalls, film_field
from squirmsim.physics.squirmers import squirming_modes
from tests.reference import lattice
from tests.test_fcm import _mobility_matrix

ETA = 1.0


def film_fcm(box, radii, *, rigid=None, rotation=None, tol=1e-4, derivative=False):
    """The full model in a film, on the grid the radii need (the film's grid doubled in z)."""
    radii = np.asarray(radii, float)
    env = [(accuracy.sigma_delta(a), derivative) for a in radii]
    if rigid is not None:
        env += [(accuracy.sigma_theta(a), derivative) for a in radii[np.asarray(rigid, bool)]]
    g = accuracy.auto_grid(box, accuracy.max_spacing(env, tol))

    def inner(box2, radii2, rigid2, rotation2, _squirms2, velocity):
        return FCM(
            box2,
            (g[0], g[1], 2 * g[2]),
            ETA,
            radii2,
            rigid=rigid2,
            rotation=rotation2,
            tolerance=tol,
            velocity=velocity,
        )

    return MirrorWalls(box, radii, inner, rigid=rigid, rotation=rotation)


def mirrored_oracle(box, Y, radii, F):
    """V of the particles: the lattice sum of particles and images in the doubled box."""
    radii = np.broadcast_to(np.asarray(radii, float), (len(Y),))
    o = lattice.fcm_lattice(
        doubled_box(box), mirror_positions(Y), with_images(radii, "flag"), forces=with_images(F, "vector"), eta=ETA
    )
    return o["V"][: len(Y)]


def rel(a, b):
    return float(np.abs(np.asarray(a) - np.asarray(b)).max() / np.abs(np.asarray(b)).max())


@pytest.mark.parametrize("h", [1.2, 1.5, 2.0, 3.0, 5.0])
def test_one_sphere_against_the_mirrored_lattice(h):
    """h = 1.2a ... Lz/2 in a rectangular film (12 x 10 x 10): within the tolerance 1e-4
    (measured <= 3e-5). Without the image the velocity near the wall misses by > 10 %."""
    box = np.array([12.0, 10.0, 10.0])
    Y = np.array([[3.1, 4.2, h]])
    F = np.array([[0.3, -0.5, 0.7]])
    e = film_fcm(box, [1.0])
    e.set_positions(Y)
    V = e.solve(F=F).V
    want = mirrored_oracle(box, Y, 1.0, F)
    assert rel(V, want) <= 1e-4, rel(V, want)
    if h <= 2.0:
        alone = lattice.fcm_lattice(doubled_box(box), Y, 1.0, forces=F, eta=ETA)["V"]
        assert rel(alone, want) > 0.1


def test_pair_of_unequal_radii_near_the_walls():
    """Radii 1 and 2, one near each wall, in a 14 x 11 x 9 film: within 1e-4 of the oracle."""
    box = np.array([14.0, 11.0, 9.0])
    Y = np.array([[4.0, 5.0, 1.5], [6.5, 5.5, 6.6]])
    F = np.array([[0.2, 0.1, -0.4], [-0.3, 0.5, 0.2]])
    e = film_fcm(box, [1.0, 2.0])
    e.set_positions(Y)
    V = e.solve(F=F).V
    assert rel(V, mirrored_oracle(box, Y, [1.0, 2.0], F)) <= 1e-4


@pytest.mark.parametrize("h", [1.5, 2.0])
def test_image_term_is_the_fcm_pair_mobility_at_twice_the_height(h):
    """μ_wall - μ_self = the FCM pair mobility at 2h with the image's sign (+ along the wall,
    - across it), in films L x L x L/2 (the doubled box a cube). The periodic images' share
    is the lattice Green's function's regular part at 2h: its value at 0 (-2.837297/(6πηL),
    for the pair as for the self term) is removed, its O((2h)²/L³) rest (measured 2e-5 at
    L = 48, 8e-6 at 64: the L⁻³ law) by Richardson extrapolation from L = 48 and 64.
    Tolerance 1e-4 μ0 (the engine's); the image term is 0.27-0.46 μ0. The far field
    1 + 3a/(8h), 1 - 3a/(4h) is within 25 % of it here (its next order is (a/h)³)."""
    a = 1.0
    mu0 = 1.0 / (6 * np.pi * ETA * a)
    M = lattice.pair_mobility_unbounded(np.array([0.0, 0.0, 2 * h]), a, ETA)
    Ls = (48.0, 64.0)
    left = []
    for L in Ls:
        e = film_fcm(np.array([L, L, L / 2]), [a])
        e.set_positions(np.array([[20.0, 20.0, h]]))
        mu_par = e.solve(F=np.array([[1.0, 0.0, 0.0]])).V[0, 0]
        mu_perp = e.solve(F=np.array([[0.0, 0.0, 1.0]])).V[0, 2]
        self_term = lattice.periodic_self_mobility(a, L, ETA)
        regular = -2.837297 / (6 * np.pi * ETA * L)
        image = np.array([mu_par - self_term - regular, mu_perp - self_term + regular])
        left.append(image - np.array([M[0, 0], -M[2, 2]]))
    w = np.array([L**3 for L in Ls])
    extrapolated = (left[1] * w[1] - left[0] * w[0]) / (w[1] - w[0])
    assert np.abs(extrapolated).max() <= 1e-4 * mu0, extrapolated / mu0
    far = np.array([3 * a / (8 * h), -3 * a / (4 * h)])
    assert np.all(np.abs((image - left[1]) / mu0 - far) <= 0.25 * np.abs(far))


def test_the_flow_is_free_slip_on_both_walls():
    """A forced sphere and a squirmer: on the doubled grid u_z vanishes on the planes z = 0
    and z = Lz and u_x, u_y are mirror-even about both (∂/∂z = 0 there by any centred
    difference), to rounding; the film's field (`film_field`) has both walls."""
    box = np.array([16.0, 16.0, 8.0])
    Y = np.array([[5.0, 5.0, 1.6], [10.0, 11.0, 4.5]])
    p = np.array([[0.6, 0.0, 0.8]])
    H, G, _, K = squirming_modes(np.array([1.5]), np.array([1.5]), np.array([0.75]), p, ETA)
    e = film_fcm(box, [1.0, 1.5], rigid=[False, True], rotation=[False, True], tol=1e-3, derivative=True)
    e.set_positions(Y)
    Gf, Hf, Kf = np.zeros((2, 3, 3)), np.zeros((2, 3)), np.zeros((2, 3, 3))
    Gf[1], Hf[1], Kf[1] = G[0], H[0], K[0]
    e.solve(F=np.array([[0.3, 0.2, -0.5], [0, 0, 0]]), G=Gf, H=Hf, K=Kf)
    u = e.last_flow_into()
    n = u.shape[3]
    scale = np.abs(u).max()
    assert np.abs(u[2][:, :, 0]).max() <= 1e-12 * scale
    assert np.abs(u[2][:, :, n // 2]).max() <= 1e-12 * scale
    flip = (-np.arange(n)) % n
    for c in (0, 1):
        assert np.abs(u[c] - u[c][:, :, flip]).max() <= 1e-12 * scale
    assert np.abs(u[2] + u[2][:, :, flip]).max() <= 1e-12 * scale
    f = film_field(u)
    assert f.shape[3] == n // 2 + 1 and np.abs(f[2][:, :, [0, -1]]).max() <= 1e-12 * scale
    # not trivially: the tangential flow slips along the wall (measured 4 % of max |u|, which
    # is the squirmer's surface flow)
    assert np.abs(f[0][:, :, 0]).max() > 0.01 * scale


def test_squirmer_turns_by_its_images():
    """θ̇ = -Ω_y for p = (cos θ, 0, sin θ): within 5 % of (3a²B2/16) sin θ cos θ (1/h³ +
    1/(Lz-h)³) at h = 3a and 6a (measured 1.0 % and 1.6 %: the next far-field order and the
    lateral images), the sign B2's: a puller (B2 > 0) turns towards the wall's normal, a
    pusher towards its plane."""
    box = np.array([48.0, 48.0, 24.0])
    th = np.radians(30.0)
    p = np.array([[np.cos(th), 0.0, np.sin(th)]])
    for B2 in (1.5, -1.5):
        H, G, _, K = squirming_modes(np.array([1.0]), np.array([1.5]), np.array([B2]), p, ETA)
        for h in (3.0, 6.0):
            e = film_fcm(box, [1.0], rigid=[True], rotation=[True], derivative=True)
            e.set_positions(np.array([[10.0, 10.0, h]]))
            thdot = -e.solve(G=G, H=H, K=K).Omega[0, 1]
            far = 3 * B2 / 16 * np.sin(th) * np.cos(th) * (1 / h**3 + 1 / (box[2] - h) ** 3)
            assert np.sign(thdot) == np.sign(B2)
            assert abs(thdot / far - 1) <= 0.05, (B2, h, thdot / far)


def test_mirror_maps():
    """R F, R S R (five coordinates too), the flags unchanged; images at (x, y, -z)."""
    from squirmsim.fcm.engine import from_five, to_five

    rng = np.random.default_rng(3)
    S = rng.normal(size=(4, 3, 3))
    S = 0.5 * (S + np.swapaxes(S, 1, 2))
    S -= np.trace(S, axis1=1, axis2=2)[:, None, None] * np.eye(3) / 3
    R = np.diag(MIRROR)
    img = with_images(S, "tensor")[4:]
    assert np.allclose(img, R @ S @ R)
    assert np.allclose(from_five(with_images(to_five(S), "five")[4:]), img)
    Y = rng.random((4, 3))
    assert np.allclose(mirror_positions(Y)[4:], Y * [1, 1, -1])


def test_random_flow_meets_the_fdt_of_the_wall_bounded_mobility():
    """Cov(V) of the symmetrised random flow = (2kT/dt) M_wall, for a sphere at h = 1.5a and
    one mid-film (6 x 6 blocks, cross terms included), from 4000 draws: every entry within
    4.5 standard errors (SE_ij² = (C_ii C_jj + C_ij²)/n; measured 2.4 at most). Power: the
    doubled box's mobility without the image (an unsymmetrised flow's covariance) is >= 10
    SE away in the near-wall sphere's M_zz (measured 18 SE; with the symmetrisation
    removed this test fails at 13 SE); the flow at the wrong amplitude (x 2) misses every
    diagonal entry by > 20 SE (measured 43)."""
    box = np.array([10.0, 10.0, 6.0])
    Y = np.array([[2.5, 2.5, 1.5], [7.5, 6.5, 3.0]])
    e = film_fcm(box, [1.0, 1.0], tol=1e-3)
    kT, dt, n = 1.0, 1.0, 4000
    M = _mobility_matrix(e, Y)
    noise = e.random_flow(kT, dt, 5)
    V = np.array([e.average(noise.draw(k), needM=np.zeros(2, bool))[0].ravel() for k in range(n)])
    C = V.T @ V / n  # zero mean by construction (the draws are centred)
    want = 2 * kT / dt * M
    d = np.sqrt(np.diag(C))
    se = np.sqrt((np.outer(d, d) ** 2 + C**2) / n)
    assert np.all(np.abs(C - want) <= 4.5 * se), np.abs(C - want).max() / se.max()
    # power: without the image the near-wall M_zz is the doubled box's self-mobility
    F = np.zeros((4, 3))
    F[0, 2] = 1.0
    e.inner.set_positions(mirror_positions(Y))
    unmirrored = 2 * kT / dt * e.inner.solve(F=F).V[0, 2]
    assert abs(unmirrored - C[2, 2]) >= 10 * se[2, 2]
    assert np.all(np.abs(2 * np.diag(want) - np.diag(C)) >= 20 * np.diag(se))


def _dc_minus_em(model, n, idx):
    """(mean, SE) over n steps from the scene's positions of (drifter-corrector step -
    Euler-Maruyama step of the same random flow) / (dt kT), for the particles idx."""
    from squirmsim.integrate.steppers import drifter_corrector, euler_maruyama

    Y = np.concatenate([s.positions for s in model.scene.species]).astype(float)
    p = np.tile([0.0, 0.0, 1.0], (model.N, 1))  # passive particles: not turned
    dt = model.scene.time.dt
    diff = np.empty((n, len(idx), 3))
    for k in range(n):
        step = drifter_corrector(model, Y, p, k, dt)[0] - euler_maruyama(model, Y, p, k, dt)[0]
        diff[k] = step[idx] / (dt * model.kT)
    return diff.mean(axis=0), diff.std(axis=0, ddof=1) / np.sqrt(n)


def _mzz_slopes(engine, Y, idx, delta=0.05):
    """∂M_zz/∂z of each particle of idx by central differences (±delta) of the engine's
    deterministic mobility (its own force, the others at rest)."""
    out = np.empty(len(idx))
    for n, i in enumerate(idx):
        mz = []
        for s in (+1, -1):
            Z = Y.copy()
            Z[i, 2] += s * delta
            engine.set_positions(Z)
            F = np.zeros_like(Y)
            F[i, 2] = 1.0
            mz.append(engine.solve(F=F).V[i, 2])
        out[n] = (mz[0] - mz[1]) / (2 * delta)
    return out


def _brownian_film(box, species, solver):
    """A Brownian film scene (kT = 1, η = 1, no barrier) with its species and solver tables;
    time.dt is left as {dt}."""
    return (
        f'[domain]\nbox = {box}\nwalls = "stress-free"\n[fluid]\nviscosity = 1.0\n[thermal]\nkT = 1.0\n'
        f"{species}[steric]\nenabled = false\n[time]\ndt = {{dt}}\nsteps = 1\n[solver]\n{solver}"
    )


FILM_TRACERS = _brownian_film(
    "[16.0, 16.0, 8.0]",
    '[[species]]\nname = "tracer"\nradius = 1.0\nrigid = false\n'
    "positions = [[3.0, 3.0, 1.5], [11.0, 3.0, 2.0], [3.0, 11.0, 2.5], [11.0, 11.0, 3.0]]\n",
    "tolerance = 1e-3\n",
)


def test_drifter_corrector_carries_the_walls_thermal_drift():
    """The mean drifter-corrector step minus the Euler-Maruyama step of the same random flow
    (whose mean is zero: a control variate that removes the step's O(√dt) noise) is
    dt kT ∂M_zz/∂z, the drift kT ∇·M of a sphere at h = 1.5a, 2a, 2.5a, 3a, against central
    differences of the deterministic wall mobility (±0.05a). Each sphere's mean within 4 SE
    of kT ∂M_zz/∂z and of zero along the wall. Power: the drift (0.25, 0.15, 0.09, 0.05
    μ0 kT/a) is >= 5 SE at 1.5a and 2a (3000 steps: measured 12.7 and 7.5 SE). At 2.5a and
    3a it is 4.5 and 2.5 SE here: benchmarks/wall_drift.py runs the same measurement for
    12 000 steps, where it is 9.0 and 5.1 SE, the deviations -0.50 ... +0.46 SE
    (benchmarks/results/wall_drift.txt; a test of 40 s, kept out of the suite for time)."""
    from squirmsim.model import Model
    from squirmsim.scene import parse_scene

    model = Model(parse_scene(FILM_TRACERS.format(dt=0.05)), threads=1)
    idx = np.arange(4)
    mean, se = _dc_minus_em(model, 3000, idx)
    # ∂M_zz/∂z of each sphere alone (the others' images are far: their share is < 1 % here)
    Y = np.array(model.scene.species[0].positions, float)
    slope = _mzz_slopes(model.engine, Y, idx)
    assert np.all(np.abs(mean[:, 2] - slope) <= 4 * se[:, 2]), (mean[:, 2], slope, se[:, 2])
    assert np.all(np.abs(mean[:, :2]) <= 4 * se[:, :2])
    assert np.all(slope[:2] >= 5 * se[:2, 2]), slope / se[:, 2]


# --- the walls in the barrier ----------------------------------------------------------
def test_wall_barrier_is_the_pair_law_with_the_mirror_image():
    """A sphere at height h feels F_ref (a/a_ref) q⁴ 2h/(2a) along the normal, q = (R² - 4h²)
    / (R² - 4a²), R = 2.2a (the pair law with its image at 2h): from below h = 1.1a, at
    both walls (pointing into the film), nothing beyond; no pair across a wall (the same
    two spheres 1.05a from opposite walls, 2.1a apart through the periodic z of the box,
    feel the walls alone)."""
    from squirmsim.physics.steric import Barrier

    Lz, a, fref = 8.0, 1.0, 10.0
    b = Barrier([a, a, 5.0], [20.0, 20.0, Lz], fref, walls=True)  # a_ref = 5: scale a/5
    Rr = 2.2 * a
    for h in (1.02, 1.05, 1.09, 1.11, 3.0):
        Y = np.array([[3.0, 3.0, h], [10.0, 10.0, Lz - h], [15.0, 15.0, 4.0]])
        F = b.forces(Y)
        q = max((Rr**2 - 4 * h * h) / (Rr**2 - 4 * a * a), 0.0)
        want = fref * (a / 5.0) * q**4 * (2 * h) / (2 * a)
        assert np.allclose(F[0], [0, 0, want], rtol=1e-12, atol=0)
        assert np.allclose(F[1], [0, 0, -want], rtol=1e-12, atol=0)
    Y = np.array([[3.0, 3.0, 1.05], [3.0, 3.0, Lz - 1.05], [15.0, 15.0, 4.0]])
    F = b.forces(Y)
    assert F[0, 2] > 0 and F[1, 2] < 0 and np.allclose(F[0, :2], 0) and np.allclose(F[0, 2], -F[1, 2])


def test_wall_overlap_stop_and_substeps():
    """`Overlap` below h = overlap_stop a names the wall, and so does a centre driven across
    a wall that cannot hold it (the image law alone is even in h); a sphere driven at the
    wall at 5 radii a step is held by the sub-stepped barrier at its force balance."""
    from squirmsim.physics.steric import WALL_LOW, Barrier, ContactSubsteps, Overlap

    b = Barrier([1.0, 1.0], [20.0, 20.0, 8.0], 5000.0, walls=True)
    with pytest.raises(Overlap) as err:
        b.forces(np.array([[3.0, 3.0, 0.69], [10.0, 10.0, 4.0]]))
    assert err.value.j == WALL_LOW and "wall z = 0" in str(err.value)
    Y = np.array([[3.0, 3.0, 1.3], [10.0, 10.0, 4.0]])
    V = np.zeros((2, 3))
    V[0, 2] = -5.0 / 0.1
    out, _ = ContactSubsteps(b, ETA).advance(Y, V, 0.1, np.zeros((2, 3)))
    mob = 1.0 / (6 * np.pi * ETA)
    h = out[0, 2]
    q = (2.2**2 - 4 * h * h) / (2.2**2 - 4)
    assert 1.0 < h < 1.1 and abs(mob * 5000.0 * q**4 * h + V[0, 2]) <= 1e-3 * abs(V[0, 2])
    weak = ContactSubsteps(Barrier([1.0, 1.0], [20.0, 20.0, 8.0], 10.0, walls=True), ETA)
    with pytest.raises(Overlap) as err:
        weak.advance(Y, 10 * V, 0.1, np.zeros((2, 3)))
    assert err.value.j == WALL_LOW


# --- the scene ---------------------------------------------------------------------------
def _film_scene(extra_domain="", species=None, more=""):
    species = species or '[[species]]\nname = "tracer"\nradius = 1.0\nrigid = false\ncount = 40\n'
    return (
        f'[domain]\nbox = [20.0, 20.0, 6.0]\nwalls = "stress-free"\n{extra_domain}'
        f"[fluid]\nviscosity = 1.0\n{species}[time]\ndt = 0.01\nsteps = 2\n{more}"
    )


def test_scene_walls_key():
    """walls = "stress-free" round-trips; random placement keeps each centre clear of both
    walls by the barrier's range times its radius; a placed centre closer to a wall than
    its radius is refused, naming the key; so is an unknown walls value."""
    from squirmsim.scene import SceneError, parse_scene, scene_to_toml

    sc = parse_scene(
        _film_scene(
            species='[[species]]\nname = "sq"\nradius = 2.0\ncount = 5\n'
            '[[species]]\nname = "tracer"\nradius = 1.0\nrigid = false\ncount = 60\n'
        )
    )
    assert sc.domain.film and sc.domain.walls == "stress-free"
    for s in sc.species:
        z = np.asarray(s.positions)[:, 2]
        assert np.all(np.minimum(z, 6.0 - z) >= 1.1 * s.radius)
    again = parse_scene(scene_to_toml(sc))
    assert again.domain == sc.domain and 'walls = "stress-free"' in scene_to_toml(sc)
    assert parse_scene(_film_scene().replace('walls = "stress-free"\n', "")).domain.walls == "periodic"
    with pytest.raises(SceneError) as err:
        parse_scene(_film_scene(species='[[species]]\nname = "t"\nradius = 1.0\npositions = [[5.0, 5.0, 0.9]]\n'))
    assert err.value.key == "species.t.positions" and "across a wall" in str(err.value)
    with pytest.raises(SceneError) as err:
        parse_scene(_film_scene().replace('"stress-free"', '"no-slip"'))
    assert err.value.key == "domain.walls"


def _fast_against_full_model(text):
    """max|ΔV|/max|V| and max|ΔΩ|/max|V| of the fast method against the full model at kT = 0
    (tolerance 1e-3), the squirmer (first particle) along its scene orientation; and the
    fast engine."""
    from squirmsim.model import Model
    from squirmsim.scene import parse_scene

    out, engines = {}, {}
    for method in ("fcm", "fast"):
        sc = parse_scene(text + f'[solver]\nmethod = "{method}"\ntolerance = 1e-3\n')
        m = Model(sc, threads=1)
        Y = np.concatenate([s.positions for s in sc.species])
        p = np.tile([0.0, 0.0, 1.0], (m.N, 1))
        p[0] = sc.species[0].orientations[0]
        out[method], engines[method] = m.velocities(Y, p, 0.0), m.engine
    V, W = out["fcm"]
    return rel(out["fast"][0], V), np.abs(out["fast"][1] - W).max() / np.abs(V).max(), engines["fast"]


def test_fast_method_between_walls():
    """At kT = 0 the fast method in a film gives the full model's velocities and rotations
    (a squirmer 1.5 radii from the wall among tracers) within the tolerance 1e-3 of max|V|
    (measured 1.0e-4, rotation 1.4e-5), as tests/test_fast.py checks in the box. In a film
    thinner than the squirmer's pair cut-off (Lz = 6.6, cut-off 10.1 in the doubled box of
    height 13.2, forced tracers: the corrections add the images one period away) the same
    (measured 2.1e-4, 4.3e-6); a film whose doubled height is below the cut-off itself is
    refused, naming solver.method."""
    from squirmsim.model import Model
    from squirmsim.scene import SceneError, parse_scene

    species = (
        '[[species]]\nname = "sq"\nradius = 3.0\nswim_speed = 1.0\nbeta = 0.5\n'
        "positions = [[10.0, 10.0, 4.5]]\norientations = [[0.6, 0.0, -0.8]]\n"
        '[[species]]\nname = "tracer"\nradius = 1.0\nrigid = false\n'
        "positions = [[14.2, 10.0, 3.0], [10.0, 6.5, 1.5], [6.0, 10.0, 10.0], [15.0, 15.0, 1.3]]\n"
    )
    dV, dW, _ = _fast_against_full_model(
        _film_scene(species=species).replace("[20.0, 20.0, 6.0]", "[32.0, 32.0, 12.0]")
    )
    assert dV <= 1e-3 and dW <= 1e-3
    thin_species = (
        '[[species]]\nname = "sq"\nradius = 3.0\nswim_speed = 1.0\nbeta = 0.5\n'
        "positions = [[10.0, 10.0, 3.3]]\norientations = [[0.6, 0.0, -0.8]]\n"
        '[[species]]\nname = "tracer"\nradius = 1.0\nrigid = false\nforce = [0.3, -0.2, 0.5]\n'
        "positions = [[14.2, 10.0, 3.0], [10.0, 5.5, 1.5], [6.0, 10.0, 5.0], [15.0, 15.0, 1.3], [10.0, 14.3, 5.4]]\n"
    )
    thin = _film_scene(species=thin_species).replace("[20.0, 20.0, 6.0]", "[32.0, 32.0, 6.6]")
    dV, dW, fast = _fast_against_full_model(thin)
    assert fast.inner.pair_cutoff > 6.6  # beyond half the doubled box: images
    assert dV <= 1e-3 and dW <= 1e-3
    with pytest.raises(SceneError) as err:  # the cut-off (13.2 at 1e-6) beyond the doubled height
        thinner = thin.replace("[32.0, 32.0, 6.6]", "[32.0, 32.0, 6.2]").replace("3.3]]", "3.1]]")
        thinner = thinner.replace("[6.0, 10.0, 5.0]", "[6.0, 10.0, 4.6]").replace(
            "[10.0, 14.3, 5.4]", "[10.0, 14.3, 4.9]"
        )
        Model(parse_scene(thinner + '[solver]\nmethod = "fast"\ntolerance = 1e-6\n'))
    assert err.value.key == "solver.method" and "too small" in str(err.value)


def test_film_diffusivity_pools_the_film_plane(tmp_path):
    """In a film the MSD and D_eff pool x and y only: tracers diffusing with D in the plane
    and held in z (bounded by the walls) give D (16 blocks, 3 SE ~ 3 %); pooling z too
    would give 2D/3, 30 SE off. H5MD's box boundary across a film is "none"."""
    from squirmsim.analysis.diffusion import fit_msd
    from squirmsim.analysis.msd import scene_msd
    from squirmsim.analysis.pool import SeedPool
    from squirmsim.io import h5md
    from tests.test_analysis_synth import brownian, write_trajectory

    rng = np.random.default_rng(4)
    d, dtf = 0.5, 0.01
    u = brownian(rng, 300, 400, d, dtf, 10.0)
    u[:, :, 2] = 3.0 + 0.1 * np.sin(np.arange(400))[:, None]  # held between the walls
    scene = '[domain]\nbox = [10.0, 10.0, 6.0]\nwalls = "stress-free"\n'
    path = tmp_path / "film.h5"
    write_trajectory(path, {"tracer": {"unwrapped": u, "radius": 1.0}}, [10.0, 10.0, 6.0], dtf, scene=scene)
    with SeedPool([path], "tracer", blocks_per_file=16) as pool:
        msd = scene_msd(pool)
    assert msd.axes == (0, 1)
    fit = fit_msd(msd)
    assert abs(fit.d_eff - d) < 3 * fit.d_eff_se and fit.d_eff_se < 0.02 * d
    assert h5md._boundary(scene) == [b"periodic", b"periodic", b"none"]
    from click.testing import CliRunner

    from squirmsim.analysis.cli import analyze  # the tables say which directions they pool

    out = tmp_path / "a"
    r = CliRunner().invoke(analyze, ["msd", str(path), "-o", str(out), "--no-figures"])
    assert r.exit_code == 0, r.output
    assert "averaged over x, y;" in (out / "msd.csv").read_text().splitlines()[0]
    assert "x/y pooled" in (out / "msd_d_of_lag.csv").read_text().splitlines()[0]


def test_film_run_end_to_end(tmp_path):
    """`squirmsim run` of a film (a squirmer, Brownian tracers, the barrier): the stored
    field has both walls' planes with u_z = 0 there (to float32 rounding of max |u|) and
    slips along them; the box boundary across the film is "none"; positions stay inside;
    `validate` names the walls."""
    import subprocess

    import h5py

    from tests.conftest import cli, env

    scene = tmp_path / "film.toml"
    scene.write_text(
        _film_scene(
            species='[[species]]\nname = "sq"\nradius = 2.0\ncount = 2\nswim_speed = 1.0\nbeta = 0.5\n'
            '[[species]]\nname = "tracer"\nradius = 1.0\nrigid = false\ncount = 30\n',
            more='[thermal]\nkT = 0.05\n[output]\npath = "film.h5"\nevery = 1\nfields_every = 2\n'
            "[solver]\ntolerance = 1e-3\n",
        )
    )
    p = subprocess.run(cli("run", scene), cwd=tmp_path, env=env(), capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    with h5py.File(tmp_path / "film.h5") as f:
        assert list(f["particles/tracer/box"].attrs["boundary"]) == [b"periodic", b"periodic", b"none"]
        u = f["fields/velocity/value"][-1]
        z = f["particles/tracer/position/value"][:, :, 2]
    scale = np.abs(u).max()
    assert scale > 0 and np.abs(u[2][:, :, [0, -1]]).max() <= 1e-6 * scale
    assert np.abs(u[0][:, :, 0]).max() > 1e-3 * scale
    assert z.min() > 1.0 and z.max() < 5.0
    v = subprocess.run(cli("validate", scene), cwd=tmp_path, env=env(), capture_output=True, text=True, timeout=300)
    assert v.returncode == 0 and "stress-free at z = 0 and z = 6" in v.stdout


def test_film_run_interrupted_then_resumed_is_bit_identical(tmp_path):
    """A Brownian film with squirmers (drifter-corrector, the wall barrier, fields),
    interrupted by SIGTERM at step 7 and resumed, ends bit-identical to the uninterrupted
    run; so does a rerun on 2 threads (the random flow is keyed on (seed, step, stream))."""
    from squirmsim import run as R
    from squirmsim.scene import load_scene
    from tests.conftest import assert_same_file
    from tests.test_resume import Interrupt

    text = _film_scene(
        species='[[species]]\nname = "sq"\nradius = 2.0\ncount = 2\nswim_speed = 1.0\nbeta = 0.5\n'
        '[[species]]\nname = "tracer"\nradius = 1.0\nrigid = false\ncount = 12\n',
        more="[thermal]\nkT = 0.05\n[output]\nevery = 2\nfields_every = 4\ncheckpoint_every = 5\n"
        "[solver]\ntolerance = 1e-3\nthreads = 1\n",
    ).replace("steps = 2", "steps = 12")
    sc = tmp_path / "film.toml"
    sc.write_text(text)
    ref = tmp_path / "ref.h5"
    R.run(load_scene(sc), path=ref)
    out = tmp_path / "run.h5"
    res = R.run(load_scene(sc), path=out, progress=Interrupt(7))
    assert res.interrupted and res.step == 7
    res2 = R.run(load_scene(sc), path=out, resume=True)
    assert not res2.interrupted and res2.start_step == 7
    assert_same_file(out, ref)
    two = tmp_path / "two.h5"
    R.run(load_scene(sc), path=two, threads=2)
    assert_same_file(two, ref)


# --- the fast method's small particles in a film ------------------------------------------
FAST_FILM = _brownian_film(
    "[40.0, 40.0, 14.0]",
    '[[species]]\nname = "big"\nradius = 3.0\npositions = [[30.0, 30.0, 7.0]]\n'
    '[[species]]\nname = "tracer"\nradius = 1.0\nrigid = false\n'
    "positions = [[5.0, 5.0, 1.3], [15.0, 5.0, 2.0], [5.0, 15.0, 3.0], [15.0, 15.0, 7.0]]\n",
    'method = "fast"\ntolerance = 1e-3\n',
)


def _fast_film_model(dt=0.05, method="fast"):
    """FAST_FILM's model, with the fast method or (method="fcm") the full one as reference."""
    from squirmsim.model import Model
    from squirmsim.scene import parse_scene

    return Model(parse_scene(FAST_FILM.format(dt=dt).replace('method = "fast"', f'method = "{method}"')), threads=1)


def test_small_particles_remainder_completes_the_grid_to_the_exact_mobility():
    """fcm.film_remainder: the part of a small particle's film mobility that the grid's modes
    do not carry. Its self term plus the grid's modes (summed here directly) is the doubled
    box's exact periodic FCM self-mobility, and its image term plus theirs the exact pair
    mobility of the particle and its image at 2z ẑ (the lattice oracle), to 1e-9 μ0, at
    h = 1.3a and 3.5a; in the cube it is the Hasimoto self-mobility less the grid's share
    that fcm.fast draws (rel 1e-10)."""
    from squirmsim.fcm.fast import FastFCM
    from squirmsim.fcm.film_remainder import SmallRemainder

    m = _fast_film_model()
    e = m.engine
    m.engine.random_flow(1.0, 0.05, 1)
    box2, grid2 = e.inner.stokes.box, e.inner.stokes.grid
    sig = float(e.inner.sigD[e._small[0]])
    mu0 = 1.0 / (6 * np.pi * ETA)
    # the grid's modes, summed here: (1/V) Σ e^{-k²σ²} G (I - k̂k̂) e^{ik·x} over |m_i| < n_i/2
    ms = [np.arange(-((n - 1) // 2), (n - 1) // 2 + 1) for n in grid2]
    kx, ky, kz = np.meshgrid(*[2 * np.pi * mm / L for mm, L in zip(ms, box2)], indexing="ij")
    k2 = kx**2 + ky**2 + kz**2
    k2[k2 == 0] = np.inf
    g = np.exp(-k2 * sig**2) / (ETA * k2) / np.prod(box2)
    proj = [1 - kx**2 / k2, 1 - ky**2 / k2, 1 - kz**2 / k2]
    for z in (1.3, 3.5):
        r, _ = e._remainder.diagonal(np.full(e._small.size, z))
        grid_self = np.array([np.sum(g * p) for p in proj])
        grid_image = np.array([np.sum(g * p * np.cos(2 * kz * z)) for p in proj])
        M = lattice.mobility_lattice(box2, [[3.0, 4.0, z], [3.0, 4.0, -z]], [1.0, 1.0], eta=ETA)
        exact_self, exact_image = np.diag(M[:3, :3]), np.diag(M[:3, 3:])
        r_self = e._remainder.self_term()[0]
        assert np.abs(r_self + grid_self - exact_self).max() <= 1e-9 * mu0
        assert np.abs((r[0] - r_self) * MIRROR + grid_image - exact_image).max() <= 1e-9 * mu0
    # the cube: fcm.fast's remainder
    L, R = 20.0, np.array([2.0, 2.0, 1.0])
    f = FastFCM((L,) * 3, ETA, R, R > 1.5, rigid=R > 1.5, tolerance=1e-3)
    f.random_flow(1.0, 1.0, 1)
    mu, mg = f.small_mobility
    cube = SmallRemainder(f.stokes.box, f.stokes.grid, f.sigD[f.isml], ETA).self_term()
    assert np.allclose(cube, (mu - mg)[:, None], rtol=1e-10, atol=0)


def test_fast_method_random_velocities_meet_the_film_fdt():
    """The fast method's small particles in a film: the symmetrised grid flow at their
    Gaussian plus the height-dependent remainder have the covariance (2kT/dt) M of the full
    model's wall mobility (each tracer's 3 x 3 block, h = 1.3a ... mid-film), 4000 draws,
    every entry within 4.5 SE (measured 1.9 at most). Power: the unmirrored grid noise (the
    doubled box's M_zz at h = 1.3a) is >= 10 SE away (measured 45); the remainder itself is ~1 % of μ0 on
    this grid, below this test's power: the test above holds it to 1e-9."""
    m = _fast_film_model()
    e = m.engine
    Y = np.concatenate([s.positions for s in m.scene.species])
    e.set_positions(Y)
    n, kT, dt = 4000, m.kT, m.scene.time.dt
    V = np.array([e.average(m.noise.draw(k), needM=np.zeros(m.N, bool))[0][1:] for k in range(n)])
    full = film_fcm(m.box, m.radii, tol=1e-3)
    M = _mobility_matrix(full, Y)
    worst = 0.0
    for t in range(4):
        C = V[:, t].T @ V[:, t] / n
        i = 3 * (1 + t)
        want = 2 * kT / dt * M[i : i + 3, i : i + 3]
        d = np.sqrt(np.diag(C))
        se = np.sqrt((np.outer(d, d) ** 2 + C**2) / n)
        worst = max(worst, float((np.abs(C - want) / se).max()))
        if t == 0:
            F = np.zeros((2 * m.N, 3))
            F[1, 2] = 1.0
            full.inner.set_positions(mirror_positions(Y))
            unmirrored = 2 * kT / dt * full.inner.solve(F=F).V[1, 2]
            full.set_positions(Y)
            assert abs(unmirrored - C[2, 2]) >= 10 * se[2, 2]
    assert worst <= 4.5, worst


def test_fast_method_carries_the_films_thermal_drift():
    """As test_drifter_corrector_carries_the_walls_thermal_drift, with the fast method: the
    mean drifter-corrector step less the Euler-Maruyama step of the same noise is kT ∂M_zz/∂z
    of the full model's wall mobility (central differences), within 4 SE at h = 1.3a, 2a, 3a
    and zero mid-film and along the wall; the drift at 1.3a is >= 5 SE (700 steps, ~15 s;
    measured 7.3 SE, deviations <= 2.2 SE). benchmarks/wall_drift.py --method fast runs it
    for 3000 steps, where the drift is >= 5 SE at 2a too
    (benchmarks/results/wall_drift_fast.txt). The remainder's own share of the drift,
    kT ∂r_zz/∂z, is ~1 % of it on this grid."""
    m = _fast_film_model()
    idx = np.arange(1, 5)
    mean, se = _dc_minus_em(m, 700, idx)
    full = _fast_film_model(method="fcm")
    slope = _mzz_slopes(full.engine, np.concatenate([s.positions for s in m.scene.species]), idx)
    assert np.all(np.abs(mean[:, 2] - slope) <= 4 * se[:, 2]), (mean[:, 2], slope, se[:, 2])
    assert np.all(np.abs(mean[:, :2]) <= 4 * se[:, :2])
    assert slope[0] >= 5 * se[0, 2], slope / se[:, 2]


def test_preflight_memory_counts_the_doubled_box():
    """A film's engine holds the doubled box and the images: the preflight estimate is the
    X
        the box's estimate would be half of it."""
    from squirmsim import preflight
    from squirmsim.model import Model
    from squirmsim.scene import parse_scene

    sc = parse_scene(
        _film_scene(
            species='[[species]]\nname = "sq"\nradius = 2.0\ncount = 3\n'
            '[[species]]\nname = "tracer"\nradius = 1.0\nrigid = false\ncount = 30\n',
            more='[thermal]\nkT = 0.05\n[solver]\ntolerance = 1e-3\ntwo_grid = "off"\n',
        )
    )
    need, _ = preflight.memory_needed(sc)
    have = Model(sc, threads=1).memory_bytes()
    assert abs(need / have - 1) <= 0.1, need / have
