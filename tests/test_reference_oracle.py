"""Proves the lattice-sum oracle (tests/reference/lattice.py) against closed forms.

The engine is tested against the oracle elsewhere; these tests establish that the
oracle itself is right, using only exact results of docs/model.md §2-3 and classical
Stokes singularities.  Nothing here imports squirmsim.

Periodic images: in a cube of edge L the lattice Green's function is the unbounded
one plus a smooth regular part R(x) = R0/L + R2(x)/L^3 + R4(x)/L^5 + ... (degree-n
harmonic-plus-background polynomials; odd degrees vanish by cubic symmetry).  So a
quantity built from k derivatives of the Green's function at separation x has image
corrections in powers 1/L, 1/L^3, 1/L^5 ... with the first ones dropping out for
higher derivatives.  Several tests remove them by Richardson extrapolation in L.
"""

import numpy as np
import pytest

from tests.reference.lattice import (
    blake_flow,
    fcm_lattice,
    mobility_lattice,
    pair_mobility_unbounded,
    periodic_self_mobility,
    rigid_lattice,
    sigma_delta,
    sigma_theta,
    squirmer_lattice,
    squirmer_modes,
    stresslet_basis,
)

# Hasimoto's constant to full precision.  model.md quotes 2.837297 (7 digits), which
# alone limits agreement with an exact lattice sum to ~1.5e-7 at L/a = 6.
HASIMOTO_XI = 2.8372974794806


def _richardson(Ls, values, powers):
    """Extrapolate values(L) = v_inf + sum_p c_p L^-p to L -> infinity."""
    A = np.array([[1.0] + [L**-p for p in powers] for L in Ls])
    vals = np.stack([np.ravel(v) for v in values])
    return np.linalg.solve(A, vals)[0].reshape(np.shape(values[0]))


# --------------------------------------------------------------------------------
# model.md §2: self-mobility in a periodic cube
# --------------------------------------------------------------------------------


@pytest.mark.parametrize("L_over_a", [6.0, 10.0, 20.0])
def test_self_mobility_periodic(L_over_a):
    a, eta = 1.3, 0.7
    L = L_over_a * a
    F = np.array([[0.3, -1.1, 0.6]])
    V = fcm_lattice(L, [[0.37, -0.21, 0.05]], a, forces=F, eta=eta)["V"][0]
    mu = periodic_self_mobility(a, L, eta)
    # cubic symmetry: the self-mobility is isotropic, V = mu F
    assert np.allclose(V, mu * F[0], rtol=1e-6, atol=0)
    # With the full Hasimoto constant the formula is exact up to terms of order
    # erfc(L/2 sigma) (< 1e-12 here): the oracle reproduces it to round-off, which
    # shows the k-sum (cut at |k| sigma = 8) is converged.
    x = a / L
    mu_exact = (1.0 - HASIMOTO_XI * x + 4.0 * x**3) / (6.0 * np.pi * eta * a)
    assert np.allclose(V, mu_exact * F[0], rtol=1e-11, atol=0)


# --------------------------------------------------------------------------------
# model.md §2: pair mobility, unbounded closed form vs periodic lattice
# --------------------------------------------------------------------------------


@pytest.mark.slow
def test_pair_mobility_image_decay():
    a, eta = 1.0, 1.0
    x = np.array([1.0, 2.0, -1.5])
    x *= 3.0 * a / np.linalg.norm(x)  # r = 3a, generic direction
    M_unb = pair_mobility_unbounded(x, a, eta)
    Y0 = np.array([0.11, 0.23, -0.31])
    D, resid = {}, {}
    for L in (40.0, 80.0):
        # |k| sigma_D < 6: the tail of Delta^2 is e^-36, round-off level, and it
        # saves 2.4x in run time at L = 80a against the default 8.
        M = mobility_lattice(L, [Y0 + x, Y0], a, eta=eta, kmax_factor=6.0)
        D[L] = M[0:3, 3:6] - M_unb  # V of particle 0 per F on 1
        # The leading image term is the same constant shift as in the self-
        # mobility: -xi/(6 pi eta L) I (regular part R0/L of the lattice Green's
        # function); what remains is O(r^2/L^3).
        resid[L] = D[L] + HASIMOTO_XI / (6 * np.pi * eta * L) * np.eye(3)
    norm = np.linalg.norm
    # discrepancy ~ 1/L: halves when L doubles
    assert 0.45 < norm(D[80.0]) / norm(D[40.0]) < 0.55
    # at L = 80a it is ~10% (this is the 2.84 a/L image flow, not an error) ...
    assert norm(D[80.0]) < 0.15 * norm(M_unb)
    # ... and after the known leading image term the oracle matches the closed form
    # to ~1e-4, with a remainder that scales as L^-3 (measured ratio 7.97).
    assert norm(resid[80.0]) < 1e-3 * norm(M_unb)
    assert 7.5 < norm(resid[40.0]) / norm(resid[80.0]) < 8.5


def test_pair_closed_form_limits():
    """A(0) = 1/(6 pi eta a), smooth through the series/closed-form switch."""
    a, eta = 0.8, 2.0
    M0 = pair_mobility_unbounded(np.zeros(3), a, eta)
    assert np.allclose(M0, np.eye(3) / (6 * np.pi * eta * a), rtol=1e-14)
    s = sigma_delta(a)
    xs = np.array([[0.0, 0.0, 2 * s * t] for t in (0.5 - 1e-9, 0.5 + 1e-9)])
    M = pair_mobility_unbounded(xs, a, eta)
    assert np.allclose(M[0], M[1], rtol=1e-7)
    # far field: Oseen tensor (I + x x / r^2) / (8 pi eta r)
    x = np.array([30.0, -20.0, 10.0])
    r = np.linalg.norm(x)
    oseen = (np.eye(3) + np.outer(x, x) / r**2) / (8 * np.pi * eta * r)
    assert np.allclose(pair_mobility_unbounded(x, a, eta), oseen, rtol=1e-3)


# --------------------------------------------------------------------------------
# Symmetry of the mobility
# --------------------------------------------------------------------------------


def test_mobility_symmetric_positive_definite():
    # unequal radii, so the symmetry is not an artefact of identical envelopes
    Y = [[0.2, 0.4, -0.3], [2.3, 1.5, -1.1]]
    M = mobility_lattice(9.0, Y, [1.0, 1.6], eta=0.9)
    assert np.allclose(M, M.T, rtol=0, atol=1e-13 * np.abs(M).max())
    assert np.linalg.eigvalsh(0.5 * (M + M.T)).min() > 0


def test_grand_mobility_reciprocity():
    """S:E_n(F_m) = -F_m.V_m(S_n); the S -> E block is symmetric negative definite.

    Both follow from k -> -k in the lattice sum (with the sign convention f = S.grad
    Theta); they check the wiring of the stresslet source and the strain gather.
    """
    L, radii = 8.0, [1.0, 1.3]
    Y = np.array([[0.1, -0.2, 0.3], [1.9, 1.2, -1.4]])
    basis = stresslet_basis()
    Mf = np.zeros((10, 6))  # E coordinates (n, alpha) per unit force (m, j)
    Ms = np.zeros((6, 10))  # V per unit basis stresslet
    Mes = np.zeros((10, 10))
    for m in range(2):
        for j in range(3):
            F = np.zeros((2, 3))
            F[m, j] = 1.0
            E = fcm_lattice(L, Y, radii, forces=F)["E"]
            Mf[:, 3 * m + j] = np.einsum("nij,aij->na", E, basis).ravel()
    for n in range(2):
        for al in range(5):
            S = np.zeros((2, 3, 3))
            S[n] = basis[al]
            r = fcm_lattice(L, Y, radii, stresslets=S)
            Ms[:, 5 * n + al] = r["V"].ravel()
            Mes[:, 5 * n + al] = np.einsum("nij,aij->na", r["E"], basis).ravel()
    scale = np.abs(Mf).max()
    assert np.allclose(Mf, -Ms.T, rtol=0, atol=1e-12 * scale)
    assert np.allclose(Mes, Mes.T, rtol=0, atol=1e-12 * np.abs(Mes).max())
    assert np.linalg.eigvalsh(Mes).max() < 0
    # rigid_lattice assembles the same map directly (_es_block), not by basis runs
    A = rigid_lattice(L, Y, radii, [True, True])["M_ES"]
    assert np.allclose(A, Mes, rtol=0, atol=1e-12 * np.abs(Mes).max())


def test_self_strain_of_stresslet():
    """E = -3S/(20 pi eta a^3) for an isolated stresslet (model.md §2, rigidity).

    Images change it at O((a/L)^3) (second derivatives of the R2/L^3 part; measured
    ~4.5 (a/L)^3 relative to max|E| for this S), then at O(sigma^2 a^3/L^5) from the
    envelopes seeing R4; Richardson in L^-3, L^-5 removes both.
    """
    a, eta = 1.2, 1.0
    S = stresslet_basis()[2] + 0.5 * stresslet_basis()[1]
    Es = [fcm_lattice(La * a, [[0.1, 0.0, 0.2]], a, stresslets=[S], eta=eta)["E"][0] for La in (8.0, 10.0, 12.0)]
    expect = -3.0 * S / (20 * np.pi * eta * a**3)
    assert np.allclose(Es[-1], expect, rtol=0, atol=20 / 12.0**3 * np.abs(expect).max())
    E_inf = _richardson([8.0, 10.0, 12.0], Es, [3, 5])
    assert np.allclose(E_inf, expect, rtol=0, atol=1e-5 * np.abs(expect).max())


def test_force_induced_rotation_and_strain_far_field():
    """Omega and E of particle n from a force on m at r = 4a, images extrapolated.

    Unbounded references: the source is spread with Delta_m and averaged with
    Theta_n, i.e. the Stokeslet J is smoothed by one Gaussian of variance s^2 =
    sigma_D,m^2 + sigma_T,n^2.  J is biharmonic, so outside the support
    (exponentially small corrections, here e^-15) J * Gauss = J + (s^2/2) lap J
    exactly (lap^2 J = 0).  Rotation (the rotlet F x x/(8 pi eta r^3) is harmonic)
    is not changed at all; the strain picks up the lap J term.
    """
    eta = 1.0
    a_n, a_m = 1.0, 1.4
    x = np.array([2.0, -2.5, 1.7])
    x *= 4.0 / np.linalg.norm(x)  # x = Y_n - Y_m
    F = np.array([0.4, 0.9, -0.3])
    Y = np.array([[0.1, 0.2, 0.3], [0.1, 0.2, 0.3]])
    Y[0] += x
    Ls = (16.0, 20.0, 24.0)
    Oms, Es = [], []
    for L in Ls:
        r = fcm_lattice(L, Y, [a_n, a_m], forces=[np.zeros(3), F], eta=eta)
        Oms.append(r["Omega"][0])
        Es.append(r["E"][0])
    # gradients of the Green's function: images at L^-3, L^-5 (L^-7 left, ~1e-4)
    Om = _richardson(Ls, Oms, [3, 5])
    E = _richardson(Ls, Es, [3, 5])
    rr = np.linalg.norm(x)
    xF = x @ F
    Om_ref = np.cross(F, x) / (8 * np.pi * eta * rr**3)
    E0 = (np.eye(3) * xF / rr**3 - 3 * np.outer(x, x) * xF / rr**5) / (8 * np.pi * eta)
    s2 = sigma_delta(a_m) ** 2 + sigma_theta(a_n) ** 2
    # sym grad of (s^2/2) lap J F, with lap J = (I - 3 xx/r^2)/(4 pi eta r^3)
    E2 = (
        (s2 / 2)
        / (4 * np.pi * eta)
        * (
            -3 * (np.outer(F, x) + np.outer(x, F)) / rr**5
            - 3 * np.eye(3) * xF / rr**5
            + 15 * np.outer(x, x) * xF / rr**7
        )
    )
    assert np.allclose(Om, Om_ref, rtol=0, atol=1e-3 * np.abs(Om_ref).max())
    assert np.allclose(E, E0 + E2, rtol=0, atol=1e-3 * np.abs(E0).max())
    # the regularisation term is resolved, not lost in the tolerance
    assert np.abs(E2).max() > 20 * 1e-3 * np.abs(E0).max()


# --------------------------------------------------------------------------------
# Rigidity
# --------------------------------------------------------------------------------


def test_rigid_pair_constraint_and_mobility():
    """Rigid stresslets meet E_n = 0, and the rigid mobility is SPD and below FCM's."""
    L, radii = 8.0, [1.0, 1.2]
    Y = np.array([[0.0, 0.1, 0.2], [2.4, 0.3, -0.2]])  # gap 0.2 a: strong coupling
    Mr = np.zeros((6, 6))
    for m in range(2):
        for j in range(3):
            F = np.zeros((2, 3))
            F[m, j] = 1.0
            r = rigid_lattice(L, Y, radii, [True, True], forces=F)
            assert np.abs(r["E"]).max() < 1e-12
            assert r["residual"] < 1e-12
            assert np.allclose(r["S"], np.swapaxes(r["S"], 1, 2))
            assert np.abs(np.trace(r["S"], axis1=1, axis2=2)).max() < 1e-12
            Mr[:, 3 * m + j] = r["V"].ravel()
    M = mobility_lattice(L, Y, radii)
    assert np.allclose(Mr, Mr.T, rtol=0, atol=1e-12 * np.abs(Mr).max())
    assert np.linalg.eigvalsh(Mr).min() > 0
    # M_rigid = M - M_VS M_ES^-1 M_EF with -M_ES SPD: the difference is PSD and,
    # this close to contact, clearly nonzero.
    ev = np.linalg.eigvalsh(M - Mr)
    assert ev.min() > -1e-12 * ev.max() and ev.max() > 1e-3 * np.abs(M).max()


# --------------------------------------------------------------------------------
# model.md §3: squirmers
# --------------------------------------------------------------------------------


def test_squirmer_mode_constants():
    # model.md prints the constants to 6 digits (0.139796 is 0.13979576 rounded, a
    # 1.8e-6 relative step), hence 5e-6 tolerances.
    a, U, eta = 2.0, 3.0, 1.5
    B2 = 0.7 * 1.5 * U
    p = np.array([0.0, 0.6, 0.8])
    m = squirmer_modes(a, U, B2, p, eta)
    assert np.isclose(m["C"] * a**3, 0.166869, rtol=5e-6)
    assert np.allclose(m["W"], 0.698979 * U * p, rtol=5e-6)
    assert np.allclose(m["W"], 0.465986 * 1.5 * U * p, rtol=5e-6)
    K = -0.139796 * (B2 / a) * (3 * np.outer(p, p) - np.eye(3))
    assert np.allclose(m["K"], K, rtol=0, atol=5e-6 * np.abs(K).max())
    assert np.allclose(m["H"], -(4 / 3) * np.pi * eta * a**3 * 1.5 * U * p)
    assert np.allclose(m["G"], (4 / 3) * np.pi * eta * a**2 * B2 * (3 * np.outer(p, p) - np.eye(3)))


@pytest.mark.parametrize("beta", [-3.0, 0.5, 3.0])
def test_isolated_squirmer_swims_at_backflow_speed(beta):
    """V = U (1 - (4 pi/3)(a/L)^3) p for any beta, zero rotation, E = 0 when rigid."""
    rng = np.random.default_rng(int(100 + 10 * beta))
    p = rng.normal(size=3)
    p /= np.linalg.norm(p)
    a, U, eta, L = 1.1, 2.5, 0.8, 10.0
    r = squirmer_lattice(L, [[0.3, -0.4, 0.2]], a, U, beta, [p], [True], eta=eta)
    V_ref = U * (1 - (4 * np.pi / 3) * (a / L) ** 3) * p
    assert np.allclose(r["V"][0], V_ref, rtol=0, atol=1e-6 * U)
    assert np.abs(r["Omega"]).max() < 1e-10 * U / a
    assert np.abs(r["E"]).max() < 1e-10 * U / a
    # the image strain makes the rigidity stresslet small but not zero (model.md §3)
    G = np.abs(r["G"]).max()
    assert 0 < np.abs(r["S"]).max() < 0.05 * G


@pytest.mark.parametrize("beta,seed", [(3.0, 2), (-2.0, 5)])
@pytest.mark.slow
def test_blake_far_field(beta, seed):
    """Oracle flow of one squirmer (modes only, no rigidity) vs Blake at r = 6a..8a.

    Two differences are expected, both accounted for:
    1. Regularisation.  Outside the envelopes the FCM flow is the singular one with
       J replaced by J + (sigma_D^2/2) lap J for the G (on grad Delta) term, while
       H (on lap Theta) is exact (lap^2 J = 0).  The extra term
       (sigma_D^2/2) G:grad lap J is a potential quadrupole with exactly the angular
       form of Blake's (a/r)^4 terms, with coefficient 3 sigma_D^2/a^2 = 3/pi instead
       of 1.  So  u_FCM = u_Blake + (3/pi - 1) u_4, u_4 = Blake's (a/r)^4 terms
       (4.5% of them; ~1e-3 of the flow here).
    2. Images.  G images grow like x/L^3 and H images like 1/L^3 (zero-mean
       back-flow), then L^-5, L^-7, ...: at L = 24a the image flow is comparable to
       the flow itself at r = 8a.  Richardson extrapolation over L = 24..48a in
       L^-3, L^-5, L^-7 removes them.  Its error is bounded by the change from the
       one-order-lower fit (L = 32..48a, L^-3, L^-5), which is the size of that
       lower fit's error; successive orders shrink it (measured ~7x), so the
       bound is conservative.
    """
    rng = np.random.default_rng(seed)
    a, U, eta = 1.0, 1.0, 1.0
    p = rng.normal(size=3)
    p /= np.linalg.norm(p)
    d = rng.normal(size=(10, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    rr = rng.uniform(6.0, 8.0, size=10)
    x = d * rr[:, None]
    Y0 = np.array([0.3, -0.2, 0.1])
    B2 = beta * 1.5 * U
    m = squirmer_modes(a, U, B2, p, eta)
    Ls = (24.0, 32.0, 40.0, 48.0)
    # |k| sigma_T < 6: the bare Theta^ tail is e^-18 ~ 1e-8 of the near field and
    # the phases at r >= 6a cancel it further; checked against 8: 1.5e-8 of |u|.
    us = [fcm_lattice(L, [Y0], a, G=[m["G"]], H=[m["H"]], eta=eta, points=Y0 + x, kmax_factor=6.0)["u"] for L in Ls]
    u_inf = _richardson(Ls, us, [3, 5, 7])
    u_low = _richardson(Ls[1:], us[1:], [3, 5])
    norm = lambda v: np.linalg.norm(v, axis=1)  # noqa: E731
    image_bound = norm(u_inf - u_low) + 1e-12

    u_blake = blake_flow(x, p, a, U, beta)
    c = d @ p
    q = a / rr
    u4 = (B2 * q**4 * 0.5 * (3 * c**2 - 1))[:, None] * d - (B2 * q**4 * c)[:, None] * (p - c[:, None] * d)
    # the image bound is fine enough to resolve the regularisation difference
    assert np.all(image_bound < 0.5 * (1 - 3 / np.pi) * norm(u4))
    # vs Blake: within 10% of its regularisation-dependent (a/r)^4 part + images
    # (measured: |u_inf - u_Blake| = 5.1-5.2% of |u_4|, 0.7-1.7% of |u|)
    assert np.all(norm(u_inf - u_blake) <= 0.1 * norm(u4) + image_bound)
    # vs the regularised far field: only the extrapolation remainder is left
    # (measured 1e-4 of |u|, 4% of the regularisation term)
    assert np.all(norm(u_inf - (u_blake + (3 / np.pi - 1) * u4)) <= image_bound)
