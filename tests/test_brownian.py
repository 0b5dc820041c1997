"""Brownian motion: fluctuating FCM, drifter-corrector, thermal drift (model.md §5).

Every test has a fixed seed, so it is deterministic; the comment of each states its
statistical power (how large a defect it detects, in standard errors). The exact
references are the deterministic mobilities of the same engine on the same grid
(fluctuation-dissipation holds exactly at the grid level, noise.py docstring), the
closed-form periodic self-mobility of model.md §2, the lattice-sum oracle of
tests/reference/lattice.py, and the Boltzmann/drift identities of model.md §5.

Tests come in pairs where it helps to localise a failure: "shape" tests check the
noise up to one scalar factor (structure, correlations, Gaussianity), "normalisation"
tests check that factor. (They caught the random-flow amplitude of noise.py being
sqrt(nx ny nz) too small, fixed in e9d67c5: every normalisation test failed by a factor
~1/N in variance while the shape tests passed.)
"""

from __future__ import annotations

import math
import re

import h5py
import numba
import numpy as np
import pytest
from scipy import linalg, stats

from squirmsim import run as runmod
from squirmsim.fcm.engine import FCM
from squirmsim.fcm.noise import RandomFlow
from squirmsim.integrate import steppers
from squirmsim.model import Model
from squirmsim.scene import parse_scene
from tests.reference import lattice

ETA = 1.0
KT = 1.0


# ----------------------------------------------------------------------------- helpers


def engine(L, grid, radii, rigid=False, rotation=None, tol=1e-4):
    radii = np.asarray(radii, float)
    return FCM(
        (L,) * 3,
        (grid,) * 3,
        ETA,
        radii,
        rigid=np.broadcast_to(rigid, radii.shape).copy(),
        rotation=rotation,
        tolerance=tol,
    )


def mobility(e, Y, cg=1e-10):
    """(3N, 3N) translational mobility of the engine's own grid, from unit forces
    (rigid particles: the rigid-sphere mobility M_VF - M_VS M_ES^-1 M_EF, CG to `cg`)."""
    old, e.cg_tolerance = e.cg_tolerance, cg
    try:
        e.set_positions(Y)
        n = 3 * len(Y)
        M = np.empty((n, n))
        for c in range(n):
            F = np.zeros((len(Y), 3))
            F.flat[c] = 1.0
            M[:, c] = e.solve(F=F).V.ravel()
    finally:
        e.cg_tolerance = old
    return M


def random_velocities(e, Y, n, seed, rigid=False, kT=KT, dt=1.0, with_omega=False):
    """n samples of the random velocities, scaled by sqrt(dt/(2kT)) so that their
    covariance must be the mobility M (model.md §5)."""
    rf = RandomFlow(e.stokes, kT, dt, seed)
    e.set_positions(Y)
    N = len(Y)
    V = np.empty((n, 3 * N))
    W = np.empty((n, 3 * N)) if with_omega else None
    for s in range(n):
        f = rf.draw(s)
        if rigid:
            sol = e.solve(background=f)
            V[s] = sol.V.ravel()
            if with_omega:
                W[s] = sol.Omega.ravel()
        else:
            v, g = e.average(f)
            V[s] = v.ravel()
            if with_omega:
                W[s] = (
                    0.5 * np.stack([g[:, 2, 1] - g[:, 1, 2], g[:, 0, 2] - g[:, 2, 0], g[:, 1, 0] - g[:, 0, 1]], axis=1)
                ).ravel()
    k = math.sqrt(dt / (2.0 * kT))
    return (V * k, W * k) if with_omega else V * k


def cov_z(X, M):
    """Sample covariance (known zero mean) and its entrywise z-scores against M.

    For Gaussian samples, var(C_ij) = (M_ii M_jj + M_ij^2) / n."""
    n = X.shape[0]
    C = X.T @ X / n
    d = np.diag(M)
    return C, (C - M) / np.sqrt((np.outer(d, d) + M**2) / n)


def frobenius_expected(M, n):
    """Expected ||C - M||_F / ||M||_F of the sample covariance of n Gaussian samples."""
    d = np.diag(M)
    return math.sqrt(np.sum(np.outer(d, d) + M**2) / n) / np.linalg.norm(M)


def whiten(X, M):
    Lc = np.linalg.cholesky(M)
    return linalg.solve_triangular(Lc, X.T, lower=True).T


def scene(
    box,
    species,
    *,
    kT,
    dt,
    steps,
    grid=None,
    seed=0,
    steric=None,
    tolerance=1e-4,
    threads=2,
    integrator="auto",
    every=1,
    path="brownian.h5",
):
    """A scene from plain Python values (architecture.md schema), through parse_scene."""

    def val(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return f'"{v}"'
        if isinstance(v, (list, tuple, np.ndarray)):
            return "[" + ", ".join(val(x) for x in v) + "]"
        return repr(float(v)) if isinstance(v, float) else repr(v)

    lines = [
        "[domain]",
        f"box = {val(float(box))}",
        f"grid = {val(grid if grid else 'auto')}",
        "[fluid]",
        f"viscosity = {ETA!r}",
        "[thermal]",
        f"kT = {float(kT)!r}",
    ]
    for sp in species:
        lines.append("[[species]]")
        lines += [f"{k} = {val(np.asarray(v).tolist() if isinstance(v, np.ndarray) else v)}" for k, v in sp.items()]
    lines.append("[steric]")
    if steric is None:
        lines.append("enabled = false")
    else:
        lines += [f"{k} = {val(v)}" for k, v in steric.items()]
    lines += [
        "[time]",
        f"dt = {float(dt)!r}",
        f"steps = {int(steps)}",
        f"seed = {int(seed)}",
        f'integrator = "{integrator}"',
        "[output]",
        f'path = "{path}"',
        f"every = {int(every)}",
        "checkpoint_every = 0",
        "[solver]",
        f"tolerance = {tolerance!r}",
        f"threads = {int(threads)}",
    ]
    return parse_scene("\n".join(lines) + "\n")


class GivenNoise:
    """A model whose random_flow(step) is a given field (a valid draw of the noise); all
    else is the wrapped Model, so the steppers run unchanged."""

    def __init__(self, model, field):
        self._model = model
        self._field = field

    def __getattr__(self, name):
        return getattr(self._model, name)

    def random_flow(self, step):
        return self._field


@pytest.fixture(autouse=True, scope="module")
def _restore_threads():
    n = numba.get_num_threads()
    yield
    numba.set_num_threads(n)


# -------------------------------------------------------------- 2. fluctuation-dissipation

L_FDT = 8.0
Y_FDT = np.array([[1.0, 1.2, 1.5], [3.6, 2.0, 2.2], [2.4, 4.0, 4.6], [5.6, 5.4, 5.9]])
R_FDT = np.array([1.0, 1.5, 1.0, 1.5])  # closest pairs at 1.12, 1.34, 1.49 (a_i + a_j)
N_FDT = 6000


@pytest.fixture(scope="module")
def fdt_free():
    # grid 16: sigma_Delta/h = 1.13 for a = 1 (spectral error exp(-(pi sigma/h)^2) ~ 4e-6)
    e = engine(L_FDT, 16, R_FDT)
    M = mobility(e, Y_FDT)
    X = random_velocities(e, Y_FDT, N_FDT, seed=101)
    return M, X


# three spheres, two radii, two pairs nearly touching (1.045 and 1.033 (a_i + a_j)):
# there the stresslets change the mobility most (generalised eigenvalues of
# (M_free, M_rigid) spread from 0.93 to 1.25)
Y_RIG = np.array([[1.0, 1.2, 1.5], [3.55, 1.6, 1.9], [4.2, 4.0, 2.6]])
R_RIG = np.array([1.0, 1.5, 1.0])
N_RIG = 3000


@pytest.fixture(scope="module")
def fdt_rigid():
    # grid 18: sigma_Theta/h = 1.02 for a = 1 (rigidity needs Theta)
    e = engine(L_FDT, 18, R_RIG, rigid=True)
    M = mobility(e, Y_RIG)
    Mfree = mobility(engine(L_FDT, 18, R_RIG), Y_RIG)
    X = random_velocities(e, Y_RIG, N_RIG, seed=202, rigid=True)
    return M, Mfree, X


def _shape_checks(M, X):
    """Covariance proportional to M: fitted scale c = tr(M^-1 C)/d, then C/c against M
    entrywise (d(d+1)/2 distinct entries, bound 4.5 sigma), the whitened statistic T
    below its 0.999 quantile, and the whitened samples against N(0, 1) by
    Kolmogorov-Smirnov after removing c."""
    n, d = X.shape
    W = whiten(X, M)
    c = float(np.mean(W**2))
    C, z = cov_z(X / math.sqrt(c), M)
    iu = np.triu_indices(d)
    assert np.abs(z[iu]).max() < 4.5, np.abs(z[iu]).max()
    T = whitened_T(W / math.sqrt(c))
    assert T < stats.chi2.ppf(0.999, d * (d + 1) // 2 - 1), T
    ks = stats.kstest((W / math.sqrt(c)).ravel(), "norm")
    print(
        f"\n  scale c = {c:.4f}, max |z| = {np.abs(z[iu]).max():.2f}, T = {T:.1f} "
        f"({d * (d + 1) // 2 - 1} dof), KS p = {ks.pvalue:.3f}"
    )
    assert ks.pvalue > 1e-3, ks
    return c, C, z, W


def whitened_T(W):
    """(n/2) ||W^T W/n - I||_F^2: chi-square with d(d+1)/2 degrees of freedom for white
    Gaussian samples (one fewer once the scale is fitted); sensitive to the spread of
    the generalised eigenvalues of (true covariance, assumed M)."""
    n = W.shape[0]
    return 0.5 * n * float(np.sum((W.T @ W / n - np.eye(W.shape[1])) ** 2))


def test_fdt_free_shape(fdt_free):
    """Non-rigid spheres: <Ṽ Ṽ^T> is proportional to the grid's own mobility M.

    Power: 6000 samples of 12 velocities; off-diagonal couplings of the close pairs
    are 10-30 % of the diagonal, so a covariance with the wrong structure (e.g. one
    particle's position or radius mixed up, or a wrong envelope width: M changes by
    > 5 %) fails the 4.5-sigma entrywise bound (sigma ~ 1.8 % of M_ii). The KS test on
    72000 whitened values rejects non-Gaussian shapes with a CDF defect > 0.8 %.
    """
    M, X = fdt_free
    assert np.allclose(M, M.T, rtol=0, atol=1e-6 * np.abs(M).max())
    assert np.all(np.linalg.eigvalsh(0.5 * (M + M.T)) > 0)
    _shape_checks(0.5 * (M + M.T), X)


def _normalisation_checks(M, X):
    """Whitened variance 1 within 4 SE, every covariance entry within 4.5 SE, and the
    relative Frobenius error within 1.3x its sampling expectation; returns the whitened samples."""
    M = 0.5 * (M + M.T)
    n, d = X.shape
    W = whiten(X, M)
    C, z = cov_z(X, M)
    print(
        f"\n  whitened variance {np.mean(W**2):.4f} +- {math.sqrt(2.0 / (n * d)):.4f}, "
        f"||C - M||/||M|| = {np.linalg.norm(C - M) / np.linalg.norm(M):.4f} "
        f"(sampling expectation {frobenius_expected(M, n):.4f}), max |z| = {np.abs(z).max():.2f}"
    )
    assert abs(np.mean(W**2) - 1.0) < 4 * math.sqrt(2.0 / (n * d)), np.mean(W**2)
    assert np.abs(z[np.triu_indices(d)]).max() < 4.5
    assert np.linalg.norm(C - M) / np.linalg.norm(M) < 1.3 * frobenius_expected(M, n)
    return W


def test_fdt_free_normalisation(fdt_free):
    """<Ṽ Ṽ^T> (dt / 2kT) = M exactly (no free constant): the whitened variance is 1.

    Power: mean of 72000 squared whitened values, SE sqrt(2/72000) = 0.53 %; a 5 %
    normalisation error is a 9-sigma failure (bound 4 SE). Also the relative Frobenius
    error ||C - M|| / ||M|| must be below 1.3 x its sampling expectation (4.5 % here; its
    SD is ~ 8 % of it, so the bound is ~ 4 SD).
    """
    M, X = fdt_free
    W = _normalisation_checks(M, X)
    assert stats.kstest(W.ravel(), "norm").pvalue > 1e-3


@pytest.mark.slow
def test_fdt_rigid_shape(fdt_rigid):
    """Rigid spheres (stresslets solved in the random flow, Ẽ_n = 0): <Ṽ Ṽ^T> is
    proportional to the rigid mobility M_VF - M_VS M_ES^-1 M_EF of the same engine.

    Power: 3000 samples of 9 velocities. The same samples are checked against the
    NON-rigid mobility, which they must fail clearly: the whitened statistic T (chi-square,
    44 dof, mean 44, SD 9.4; measured 52 against the rigid M) is expected near
    44 + 3000 x 0.054 = 205 there (measured 146), against the 0.999 quantile 79: this
    shows that the test resolves the stresslet correction.
    """
    M, Mfree, X = fdt_rigid
    M = 0.5 * (M + M.T)
    assert np.all(np.linalg.eigvalsh(M) > 0)
    _shape_checks(M, X)
    # discrimination: the same samples against the free mobility
    Wf = whiten(X, 0.5 * (Mfree + Mfree.T))
    Tf = whitened_T(Wf / math.sqrt(np.mean(Wf**2)))
    d = X.shape[1]
    q = stats.chi2.ppf(0.999, d * (d + 1) // 2 - 1)
    print(f"  T against the non-rigid mobility: {Tf:.1f} (0.999 quantile {q:.1f})")
    assert Tf > q, Tf


@pytest.mark.slow
def test_fdt_rigid_normalisation(fdt_rigid):
    """Rigid version of test_fdt_free_normalisation (27000 whitened values, SE 0.86 %;
    a 5 % error fails at 5.8 sigma, bound 4 SE)."""
    M, _, X = fdt_rigid
    _normalisation_checks(M, X)


# ------------------------------------------------- 3. Fourier draw vs real-space stress


def real_space_flow(grid, L, kT, dt, rng):
    """ũ = solve(∇·P) from the real-space fluctuating stress of model.md §5, written here
    from scratch with numpy FFTs: var(P_ii) = 4kTη/(ΔVΔt), var(P_ij) = 2kTη/(ΔVΔt),
    spectral divergence, Stokes projection, û = 0 at k = 0 and on the Nyquist planes.
    Returns (u (3, n, n, n), û (3, n, n, n//2+1))."""
    n = grid
    dV = (L / n) ** 3
    sd = math.sqrt(4 * kT * ETA / (dV * dt))
    so = math.sqrt(2 * kT * ETA / (dV * dt))
    P = np.empty((3, 3, n, n, n))
    for i in range(3):
        P[i, i] = sd * rng.standard_normal((n, n, n))
        for j in range(i + 1, 3):
            P[i, j] = P[j, i] = so * rng.standard_normal((n, n, n))
    Ph = np.fft.rfftn(P, axes=(2, 3, 4))
    k1 = 2 * np.pi * np.fft.fftfreq(n, L / n)
    kr = 2 * np.pi * np.fft.rfftfreq(n, L / n)
    K = np.stack(np.meshgrid(k1, k1, kr, indexing="ij"))
    k2 = np.sum(K**2, axis=0)
    keep = k2 > 0
    if n % 2 == 0:
        keep &= (np.abs(K[0]) < np.pi * n / L - 1e-9) & (np.abs(K[1]) < np.pi * n / L - 1e-9)
        keep[:, :, n // 2] = False
    fh = 1j * np.einsum("lxyz,jlxyz->jxyz", K, Ph)
    kf = np.einsum("jxyz,jxyz->xyz", K, fh) / np.where(keep, k2, 1.0)
    uh = np.where(keep, (fh - K * kf) / (ETA * np.where(keep, k2, 1.0)), 0.0)
    return np.fft.irfftn(uh, s=(n, n, n), axes=(1, 2, 3)), uh, K, keep


def _spectrum(uh, K, keep, L, n, kT, dt, shells):
    """Per-shell mean of sum_c |û_c|^2 over its theory N^2 (2kT/(V dt)) tr(I - k̂k̂)/(η k^2)."""
    k2 = np.sum(K**2, axis=0)
    theory = (n**3) ** 2 * 2 * kT / (L**3 * dt) * 2.0 / (ETA * np.where(keep, k2, 1.0))
    p = np.sum(np.abs(uh) ** 2, axis=0) / theory
    kk = np.sqrt(k2)
    return np.array([p[keep & (kk >= lo) & (kk < hi)].mean() for lo, hi in shells])


N_SPEC = 150
L_SP, G_SP = 8.0, 16


@pytest.fixture(scope="module")
def spectra():
    """Shell-averaged mode spectra of both draws (N_SPEC draws each) and structure checks."""
    e = engine(L_SP, G_SP, [1.0])
    rf = RandomFlow(e.stokes, KT, 1.0, seed=303)
    rng = np.random.default_rng(304)
    # 8 shells of |k| with equal numbers of active modes (k != 0, off the Nyquist planes)
    _, _, K, keep = real_space_flow(G_SP, L_SP, KT, 1.0, np.random.default_rng(0))
    kk = np.sqrt(np.sum(K**2, axis=0))[keep]
    edges = np.quantile(kk, np.linspace(0, 1, 9))
    edges[-1] *= 1.0001
    shells = list(zip(edges[:-1], edges[1:]))
    sF, sR, div, nyq = [], [], [], []
    for s in range(N_SPEC):
        u = rf.draw(s)
        uhF = np.fft.rfftn(u, axes=(1, 2, 3))
        _, uhR, K, keep = real_space_flow(G_SP, L_SP, KT, 1.0, rng)
        for uh, out in ((uhF, sF), (uhR, sR)):
            out.append(_spectrum(uh, K, keep, L_SP, G_SP, KT, 1.0, shells))
            scale = np.abs(uh).max() * np.sqrt(np.sum(K**2, axis=0)).max()
            div.append(np.abs(np.einsum("jxyz,jxyz->xyz", K, uh)).max() / scale)
            nyq.append(np.abs(uh[:, ~keep]).max() / np.abs(uh).max())
    return np.array(sF), np.array(sR), np.array(div), np.array(nyq)


def test_random_flow_structure(spectra):
    """Both draws: divergence-free to round-off, nothing on k = 0 and the Nyquist planes,
    and a spectrum with the shape of (I - k̂k̂)/k^2 (the per-shell power divided by its
    mean is flat to within sampling error; 8 shells of ~ 225 modes, 150 draws: SE 0.5 %
    per shell; a spectrum going as 1/k or 1/k^3 instead fails by > 20 sigma)."""
    sF, sR, div, nyq = spectra
    print(f"\n  max |k.u|/(|k| |u|) = {div.max():.1e}, max |u| on k = 0 / Nyquist = {nyq.max():.1e}")
    assert div.max() < 1e-12
    assert nyq.max() < 1e-12
    for name, s in (("Fourier", sF), ("real-space", sR)):
        shell = s.mean(0) / s.mean()
        se = s.std(0) / math.sqrt(len(s)) / s.mean()
        print(f"  {name}: shell power / mean = {np.round(shell, 4).tolist()} (SE {se.max():.4f})")
        assert np.all(np.abs(shell - 1) < 5 * se + 1e-3), (shell, se)


def test_fourier_spectrum_normalisation(spectra):
    """Each mode's power equals N^2 (2kT/(V dt)) (I - k̂k̂)/(η k^2) in both draws, and the
    two agree shell by shell. Power: the pooled mean of ~ 1800 modes x 150 draws has
    SE 0.15 %; a 2 % normalisation error fails at > 10 sigma (shell bounds 5 SE + 0.1 %)."""
    sF, sR, _, _ = spectra
    for name, s in (("real-space", sR), ("Fourier", sF)):
        se = s.std(0) / math.sqrt(len(s))
        print(f"\n  {name}: power / theory = {s.mean():.4f} +- {s.mean(1).std() / math.sqrt(len(s)):.4f}")
        assert np.all(np.abs(s.mean(0) - 1) < 5 * se + 1e-3), (s.mean(0), se)
    assert abs(sF.mean() / sR.mean() - 1) < 0.02


N_RS = 3000
Y_RS = np.array([[1.3, 2.2, 3.1], [3.6, 3.0, 2.5]])  # r = 2.54 (1.02 (a_i + a_j)): strongly coupled
R_RS = np.array([1.0, 1.5])


@pytest.fixture(scope="module")
def real_vs_fourier():
    e = engine(L_SP, G_SP, R_RS)
    M = mobility(e, Y_RS)
    M = 0.5 * (M + M.T)
    rng = np.random.default_rng(305)
    e.set_positions(Y_RS)
    XR = np.empty((N_RS, 6))
    for s in range(N_RS):
        u, *_ = real_space_flow(G_SP, L_SP, KT, 1.0, rng)
        XR[s] = e.average(np.ascontiguousarray(u))[0].ravel()
    XR *= math.sqrt(1.0 / (2 * KT))
    XF = random_velocities(e, Y_RS, N_RS, seed=306)
    return M, XR, XF


@pytest.mark.slow
def test_real_space_stress_gives_the_mobility(real_vs_fourier):
    """The real-space fluctuating stress (written in this test) gives <Ṽ Ṽ^T> = (2kT/dt) M
    for the engine's mobility: validates model.md §5's stress variances and the grid
    FDT independently of noise.py. Power: 3000 x 6 whitened values, SE 1.05 %; a 5 %
    error fails at 4.7 sigma (bound 4 SE); entrywise bound 4.5 sigma."""
    M, XR, _ = real_vs_fourier
    n, d = XR.shape
    W = whiten(XR, M)
    print(f"\n  real-space stress: whitened variance {np.mean(W**2):.4f} +- {math.sqrt(2 / (n * d)):.4f}")
    assert abs(np.mean(W**2) - 1) < 4 * math.sqrt(2 / (n * d)), np.mean(W**2)
    _, z = cov_z(XR, M)
    assert np.abs(z[np.triu_indices(d)]).max() < 4.5
    assert stats.kstest(W.ravel(), "norm").pvalue > 1e-3


@pytest.mark.slow
def test_fourier_draw_equals_real_space_stress(real_vs_fourier):
    """Same velocity covariance from the Fourier-space draw (noise.py) and the real-space
    stress: two-sample z-scores of the 21 distinct entries below 4.5, and equal whitened
    variances (SE of the difference 1.5 %, bound 4 SE: a 7 % discrepancy fails here at
    4.7 sigma; test_fourier_spectrum_normalisation resolves 2 %)."""
    M, XR, XF = real_vs_fourier
    n, d = XR.shape
    CR, CF = XR.T @ XR / n, XF.T @ XF / n
    dg = np.diag(M)
    z = (CR - CF) / np.sqrt(2 * (np.outer(dg, dg) + M**2) / n)
    assert np.abs(z[np.triu_indices(d)]).max() < 4.5
    vR, vF = np.mean(whiten(XR, M) ** 2), np.mean(whiten(XF, M) ** 2)
    print(
        f"\n  whitened variance: Fourier {vF:.4f}, real-space {vR:.4f} (SE of the difference "
        f"{math.sqrt(4 / (n * d)):.4f}); max two-sample |z| = {np.abs(z).max():.2f}"
    )
    assert abs(vF - vR) < 4 * math.sqrt(4 / (n * d)), (vF, vR)


# ------------------------------------------------------------ 4. isolated sphere: D = kT mu


@pytest.mark.slow
def test_isolated_sphere_diffusion():
    """One Brownian sphere through Model + drifter_corrector: D = kT mu, mu the periodic
    self-mobility (1 - 2.837297 a/L + 4 (a/L)^3)/(6 pi eta a) of model.md §2.

    The step displacements are independent and Gaussian (the random velocity is linear in
    the Gaussian noise; an isolated sphere has no drift), so D_hat = <Δx^2>/(2 dt) over
    3 x 18000 components has relative SE sqrt(2/54000) = 0.61 %: the required 2 % is
    3.3 SE. At L = 6a the periodic correction is 45 %, so the unbounded 1/(6 pi eta a)
    fails by 70 SE. The lag-50 MSD (non-overlapping windows, SE 4.3 %) must agree too
    (no spurious correlation between steps), and the step autocorrelation vanishes.
    """
    L, a, n = 6.0, 1.0, 18000
    mu = lattice.periodic_self_mobility(a, L, ETA)
    dt = 0.5
    sc = scene(
        L,
        [dict(name="tracer", radius=a, count=1, positions=[[1.3, 2.1, 4.4]], rigid=False)],
        kT=KT,
        dt=dt,
        steps=n,
        grid=12,
        seed=7,
    )
    model = Model(sc)
    Y = np.array([[1.3, 2.1, 4.4]])
    p = np.tile([0.0, 0.0, 1.0], (1, 1))
    traj = np.empty((n + 1, 3))
    traj[0] = Y[0]
    for s in range(n):
        Y, p, _ = steppers.drifter_corrector(model, Y, p, s, dt)
        traj[s + 1] = Y[0]
    dx = np.diff(traj, axis=0)
    D_ref = KT * mu
    D1 = np.mean(dx**2) / (2 * dt)
    se1 = D_ref * math.sqrt(2.0 / dx.size)
    assert se1 / D_ref < 0.02 / 3
    lag = 50
    w = traj[::lag]
    D50 = np.mean(np.diff(w, axis=0) ** 2) / (2 * lag * dt)
    print(
        f"\n  D/(kT mu) = {D1 / D_ref:.4f} +- {se1 / D_ref:.4f} (lag 1), {D50 / D_ref:.4f} (lag 50); "
        f"D/(kT/(6 pi eta a)) = {D1 * 6 * math.pi * ETA * a / KT:.4f}"
    )
    assert abs(D1 / D_ref - 1) < 0.02, D1 / D_ref
    assert abs(D50 / D_ref - 1) < 4 * math.sqrt(2.0 / (3 * (len(w) - 1))), D50 / D_ref
    for c in range(3):
        assert abs(np.corrcoef(dx[:-1, c], dx[1:, c])[0, 1]) < 4 / math.sqrt(n)
    assert abs(np.mean(dx)) < 4 * math.sqrt(2 * D_ref * dt / dx.size)


# ----------------------------------------------------------------- 5. rotational diffusion


def rotational_mobility_lattice(a, L, eta=ETA, kmax_factor=8.0):
    """Continuum FCM rotational self-mobility in a periodic cube (per component):
    mu_r = (1/(4 eta V)) sum_{k != 0} exp(-k^2 sigma_T^2) tr(I - k̂k̂)/3  (torque on
    ½∇×(TΘ), rotation ½∫(∇×u)Θ; model.md §2)."""
    sT = float(lattice.sigma_theta(a))
    dk = 2 * np.pi / L
    m = int(math.ceil(kmax_factor / sT / dk))
    k1 = dk * np.arange(-m, m + 1)
    k2 = k1[:, None, None] ** 2 + k1[None, :, None] ** 2 + k1[None, None, :] ** 2
    g = np.exp(-k2 * sT**2)
    g[m, m, m] = 0.0
    return float(g.sum() * (2.0 / 3.0) / (4 * eta * L**3))


def rotational_mobility_closed_form(a, L, eta=ETA):
    """1/(8 pi eta a^3) (1 - (4 pi/3)(a/L)^3): the k-sum is the unbounded value minus its
    k = 0 term tr(I - k̂k̂)/3 / (4 eta V) = 1/(6 eta L^3) (Poisson summation); the image
    rotlet couplings are traceless (I - 3x̂x̂)/r^3 and cancel in the cubic lattice, up to
    Gaussian overlap terms exp(-L^2/(4 sigma_T^2)) (< 1e-20 here)."""
    return (1 - 4 * math.pi / 3 * (a / L) ** 3) / (8 * math.pi * eta * a**3)


def test_rotational_mobility_reference():
    """The closed form above against the lattice sum: they differ by the Gaussian overlap
    of neighbouring images only (measured 6 exp(-L^2/(4 sigma_T^2)): 2.6e-8 at L = 4a,
    5e-13 at 5a, round-off beyond), not by any power of a/L."""
    sT2 = float(lattice.sigma_theta(1.0)) ** 2
    for L in (4.0, 5.0, 8.0, 12.0):
        rel = rotational_mobility_lattice(1.0, L) / rotational_mobility_closed_form(1.0, L) - 1
        assert abs(rel) < 10 * math.exp(-(L**2) / (4 * sT2)) + 1e-13, (L, rel)


L_ROT = 5.0


@pytest.mark.slow
def test_rotational_fdt():
    """<Ω̃ Ω̃^T> dt/(2kT) = mu_r I for one sphere (grid 12, sigma_Theta/h = 1.09), and
    Ω̃ uncorrelated with Ṽ. 20000 draws x 3 components: SE of mu_r 0.58 %; bound 4 SE
    (2.3 %). The periodic correction (4 pi/3)(a/L)^3 = 3.35 % is 5.8 SE, so the
    unbounded 1/(8 pi eta a^3) must be rejected (> 4 SE away).
    """
    n = 20000
    e = engine(L_ROT, 12, [1.0], rotation=[True])
    V, W = random_velocities(e, np.array([[1.1, 2.7, 3.3]]), n, seed=505, with_omega=True)
    mu_r = rotational_mobility_closed_form(1.0, L_ROT)
    C = W.T @ W / n
    est = np.trace(C) / 3
    se = mu_r * math.sqrt(2 / (3 * n))
    print(
        f"\n  mu_r(grid)/mu_r(L) = {est / mu_r:.4f} +- {se / mu_r:.4f}; "
        f"mu_r(grid) 8 pi eta a^3 = {est * 8 * math.pi * ETA:.4f} "
        f"(periodic prediction {mu_r * 8 * math.pi * ETA:.4f})"
    )
    assert abs(est - mu_r) < 4 * se, (est / mu_r, se / mu_r)
    assert abs(est - 1 / (8 * math.pi * ETA)) > 4 * se
    off = C[~np.eye(3, dtype=bool)]
    assert np.abs(off).max() < 4.5 * mu_r / math.sqrt(n)
    mu = lattice.periodic_self_mobility(1.0, L_ROT, ETA)
    CVW = V.T @ W / n
    assert np.abs(CVW).max() < 4.5 * math.sqrt(mu * mu_r / n)


def test_rotational_fdt_shape():
    """Normalisation-free part of test_rotational_fdt: Ω̃ is isotropic, its components
    uncorrelated with each other and with Ṽ, and var(Ω̃)/var(Ṽ) = mu_r/mu (SE 1.3 %,
    bound 4 SE: an envelope of the wrong width, e.g. sigma_Delta in place of sigma_Theta
    for the rotation, changes the ratio by a factor (0.564/0.455)^3 = 1.9)."""
    n = 8000
    e = engine(L_ROT, 12, [1.0], rotation=[True])
    V, W = random_velocities(e, np.array([[1.1, 2.7, 3.3]]), n, seed=506, with_omega=True)
    mu_r = rotational_mobility_closed_form(1.0, L_ROT)
    mu = lattice.periodic_self_mobility(1.0, L_ROT, ETA)
    ratio = np.mean(W**2) / np.mean(V**2)
    print(f"\n  (var Omega / var V) / (mu_r / mu) = {ratio / (mu_r / mu):.4f} +- {math.sqrt(4 / (3 * n)):.4f}")
    assert abs(ratio / (mu_r / mu) - 1) < 4 * math.sqrt(4 / (3 * n)), ratio / (mu_r / mu)
    vc = np.mean(W**2, axis=0) / np.mean(W**2)
    assert np.all(np.abs(vc - 1) < 4.5 * math.sqrt(2 / n))
    C = np.corrcoef(np.hstack([V, W]).T)
    assert np.abs(C[~np.eye(6, dtype=bool)]).max() < 4.5 / math.sqrt(n)


@pytest.mark.slow
def test_orientation_autocorrelation():
    """A squirmer with flow = false and a negligible swim speed, kT > 0, through Model +
    drifter_corrector: <p(t)·p(0)> decays as exp(-2 D_r t), D_r = kT mu_r.

    Exact discrete prediction: one step rotates p by a Gaussian vector of per-component
    variance s^2 = 2 D_r dt, so <p_{n+1}·p_n> = c = 1/3 + (2/3)(1 - s^2) exp(-s^2/2)
    and <p(n dt)·p(0)> = c^n = exp(-2 D_r t)(1 - n s^4/12 + ...) (s^2 = 0.02 here: 0.3 %
    at n = 100, far below the errors).
    Power: D_r from the 12000 one-step products has SE 0.9 % (1 - p'·p is exponential
    with relative SD ~1); bound 4 SE (3.6 %), so the unbounded 1/(8 pi eta a^3) (+3.5 %)
    is only marginally excluded here (test_rotational_fdt does that); the lag-25/50/100
    autocorrelations (2 D_r t = 0.5, 1, 2) agree with c^n within 4 block SE (~5-15 %).
    """
    a, n = 1.0, 12000
    mu_r = rotational_mobility_closed_form(a, L_ROT)
    Dr = KT * mu_r
    s2 = 0.02
    dt = s2 / (2 * Dr)
    sc = scene(
        L_ROT,
        [
            dict(
                name="sq",
                radius=a,
                count=1,
                positions=[[2.2, 1.7, 3.1]],
                rigid=False,
                swim_speed=1e-9,
                flow=False,
                orientations=[[0.0, 0.0, 1.0]],
            )
        ],
        kT=KT,
        dt=dt,
        steps=n,
        grid=12,
        seed=9,
        tolerance=1e-3,
    )
    model = Model(sc)
    Y = np.array([[2.2, 1.7, 3.1]])
    p = np.array([[0.0, 0.0, 1.0]])
    P = np.empty((n + 1, 3))
    P[0] = p[0]
    for s in range(n):
        Y, p, _ = steppers.drifter_corrector(model, Y, p, s, dt)
        P[s + 1] = p[0]
    assert np.allclose(np.linalg.norm(P, axis=1), 1.0, atol=1e-12)
    dots = np.sum(P[1:] * P[:-1], axis=1)
    c = dots.mean()
    se_c = dots.std() / math.sqrt(n)
    # invert c(s^2) by bisection
    f = lambda x: 1 / 3 + (2 / 3) * (1 - x) * math.exp(-x / 2) - c  # noqa: E731
    lo, hi = 0.0, 1.0
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if f(mid) > 0 else (lo, mid)
    s2_hat = 0.5 * (lo + hi)
    dc_ds2 = -(2 / 3) * math.exp(-s2_hat / 2) * (1.5 - 0.5 * s2_hat)
    Dr_hat = s2_hat / (2 * dt)
    se_Dr = se_c / abs(dc_ds2) / (2 * dt)
    print(f"\n  D_r / (kT mu_r) = {Dr_hat / Dr:.4f} +- {se_Dr / Dr:.4f}")
    assert abs(Dr_hat - Dr) < 4 * se_Dr, (Dr_hat / Dr, se_Dr / Dr)
    assert se_Dr / Dr < 0.012
    c_exact = 1 / 3 + (2 / 3) * (1 - s2) * math.exp(-s2 / 2)
    blocks = 20
    B = n // blocks
    for lag in (25, 50, 100):
        vals = [
            np.mean(np.sum(P[b * B + lag : (b + 1) * B] * P[b * B : (b + 1) * B - lag], axis=1)) for b in range(blocks)
        ]
        est, se = np.mean(vals), np.std(vals, ddof=1) / math.sqrt(blocks)
        print(
            f"  <p(t).p(0)> at 2 D_r t = {2 * Dr * lag * dt:.2f}: {est:.4f} +- {se:.4f} "
            f"(c^n = {c_exact**lag:.4f}, exp(-2 D_r t) = {math.exp(-2 * Dr * lag * dt):.4f})"
        )
        assert abs(est - c_exact**lag) < 4 * se, (lag, est, c_exact**lag, se)
        assert abs(c_exact**lag / math.exp(-2 * Dr * lag * dt) - 1) < lag * s2**2 / 12 * 1.1


# ---------------------------------------------------------------------- 6. thermal drift

L_DR, G_DR = 8.0, 20
X_HAT = np.array([2.0, 0.8, 0.5]) / np.linalg.norm([2.0, 0.8, 0.5])
Y_DR = np.array([[2.96, 3.92, 4.24], [0.0, 0.0, 0.0]])
Y_DR[1] = Y_DR[0] + 2.3 * X_HAT  # centre distance 2.3 a: outside the barrier (2.2 a)


def divergence_fd(mob_column, Y, h=1e-3):
    """(∇·M)_i = sum_j dM_ij/dY_j by central differences; mob_column(Y, j) is column j."""
    div = np.zeros(Y.size)
    for j in range(Y.size):
        Yp, Ym = Y.copy(), Y.copy()
        Yp.flat[j] += h
        Ym.flat[j] -= h
        div += (mob_column(Yp, j) - mob_column(Ym, j)) / (2 * h)
    return div


def engine_column(e):
    def col(Y, j):
        old, e.cg_tolerance = e.cg_tolerance, 1e-11
        try:
            e.set_positions(Y)
            F = np.zeros(Y.shape)
            F.flat[j] = 1.0
            return e.solve(F=F).V.ravel()
        finally:
            e.cg_tolerance = old

    return col


def lattice_column(Y, j):
    F = np.zeros(Y.shape)
    F.flat[j] = 1.0
    return lattice.rigid_lattice(L_DR, Y, [1.0, 1.0], [True, True], forces=F, eta=ETA)["V"].ravel()


@pytest.fixture(scope="module")
def drift_reference():
    """kT ∇·M of the rigid pair by finite differences of the engine's deterministic rigid
    mobility, checked against the same derivative of the continuum lattice oracle."""
    e = engine(L_DR, G_DR, [1.0, 1.0], rigid=True)
    div = divergence_fd(engine_column(e), Y_DR)
    div_free = divergence_fd(engine_column(engine(L_DR, G_DR, [1.0, 1.0])), Y_DR)
    div_lat = divergence_fd(lattice_column, Y_DR)
    return div, div_free, div_lat


def test_drift_reference(drift_reference):
    """The finite-difference ∇·M: engine = lattice oracle to 1 % (measured 2e-4); equal and
    opposite on the two spheres; zero (< 1e-3 of it) without rigidity, since the FCM
    mobility of Gaussian blobs is divergence-free (the projector kills ∇Δ)."""
    div, div_free, div_lat = drift_reference
    print(
        f"\n  div M (engine) = {np.round(div, 7).tolist()}\n  rel. diff to the lattice oracle "
        f"{np.abs(div - div_lat).max() / np.abs(div_lat).max():.1e}; "
        f"non-rigid |div M| max {np.abs(div_free).max():.1e}"
    )
    assert np.abs(div - div_lat).max() < 0.01 * np.abs(div_lat).max()
    assert np.abs(div[:3] + div[3:]).max() < 0.01 * np.abs(div).max()
    assert np.abs(div_free).max() < 1e-3 * np.abs(div).max()
    assert np.dot(div[3:] - div[:3], X_HAT) > 0  # the drift pushes the pair apart


N_DRIFT = 300
N_EM = 40
ELL = 0.08  # rms step per component, in units of a


def drift_design_fields(ef, Mf, u, rng):
    """Twelve fields E[ũ | Ṽ0 = V_k] for the drift estimator (see drift_samples).

    ef: the NON-rigid engine at Y_DR, Mf its mobility (the covariance of Ṽ0 = ∫ũΔ is
    (2kT/dt) Mf). E[ũ | Ṽ0] is the flow of the forces Mf^-1 Ṽ0 (Gaussian noise whose
    covariance is the grid's Stokes operator; the scale cancels). V_k = ±rho C q_k with
    C C^T = Mf, rho = |C^-1 Ṽ0| of the draw u and q_k a Haar-random orthonormal basis:
    each V_k is distributed exactly as Ṽ0."""
    ef.set_positions(Y_DR)
    V0 = ef.average(u, needM=np.zeros(2, bool))[0].ravel()
    C = np.linalg.cholesky(Mf)
    rho = np.linalg.norm(linalg.solve_triangular(C, V0, lower=True))
    Q, R = np.linalg.qr(rng.standard_normal((6, 6)))
    Q *= np.sign(np.diag(R))
    fields = []
    for k in range(6):
        for sign in (1.0, -1.0):
            Vk = sign * rho * (C @ Q[:, k])
            fields.append(ef.flow(F=np.linalg.solve(Mf, Vk).reshape(2, 3)).copy())
    return fields


@pytest.fixture(scope="module")
def drift_samples(drift_reference):
    """Mean one-step displacement of drifter-corrector and Euler-Maruyama at Y_DR.

    Step: rms ell = sqrt(2 kT mu dt) = 0.08 a per component. The midpoint scheme is in its
    asymptotic regime there: its bias in the mean is O(ell^2/a^2) relative, and in
    development ell = 0.04 a and 0.08 a gave drift/ell^2 equal to 0.25 % with the same
    noise (the SE here is 3 %). The model's own CG tolerance is used (1e-3 with
    solver.tolerance = 1e-4); CG to 1e-7 changed the mean by 0.05 %.

    Variance reduction. Plain antithetic pairs (ũ, -ũ) have a per-pair SD ~ 22 x the
    drift here (the drift is a small mean of the large correlation between the drifter
    move and the corrector's random velocity gradient), so a 5-sigma test would need
    ~ 10^4 pairs. Instead, per noise draw:
    * Rao-Blackwellisation: split ũ = E[ũ | Ṽ0] + ũ_perp. ũ_perp is independent of the
      drifter velocity Ṽ0 and enters the step only through the corrector, linearly at a
      fixed midpoint; so E[Δ | Ṽ0] = Δ(E[ũ | Ṽ0]) exactly: step with that field;
    * spherical stratification of the 6-dimensional Ṽ0: twelve drifter velocities ±rho C q_k
      (drift_design_fields), each distributed as Ṽ0, averaged.
    The estimator is the plain mean over draws of an unbiased per-draw value; its
    per-draw SD is 0.5 x the drift (mostly from rho^2 ~ chi^2_6): 300 draws give SE 3 %.
    """
    mu = lattice.periodic_self_mobility(1.0, L_DR, ETA)
    dt = ELL**2 / (2 * KT * mu)
    sp = dict(name="bead", radius=1.0, count=2, positions=Y_DR.tolist(), rigid=True)
    model = Model(scene(L_DR, [sp], kT=KT, dt=dt, steps=1, grid=G_DR, seed=606))
    ef = engine(L_DR, G_DR, [1.0, 1.0])
    Mf = mobility(ef, Y_DR)
    Mf = 0.5 * (Mf + Mf.T)
    rng = np.random.default_rng(607)
    p = np.tile([0.0, 0.0, 1.0], (2, 1))
    DC = np.empty((N_DRIFT, 6))
    EM = np.empty((N_EM, 6))
    EM1 = np.empty((N_DRIFT, 6))
    for s in range(N_DRIFT):
        u = model.random_flow(s).copy()
        EM1[s] = (steppers.euler_maruyama(model, Y_DR, p, s, dt)[0] - Y_DR).ravel()
        fields = drift_design_fields(ef, Mf, u, rng)
        DC[s] = np.mean(
            [steppers.drifter_corrector(GivenNoise(model, f), Y_DR, p, s, dt)[0] - Y_DR for f in fields], axis=0
        ).ravel()
        if s < N_EM:
            EM[s] = np.mean(
                [steppers.euler_maruyama(GivenNoise(model, f), Y_DR, p, s, dt)[0] - Y_DR for f in fields], axis=0
            ).ravel()
    # the steppers take the step's random flow from model.random_flow(step), at both stages
    for s in (0, 1):
        model.S[:] = 0.0
        model.restore_predictor({})  # the same warm start (no extrapolation) for both
        direct = steppers.drifter_corrector(model, Y_DR, p, s, dt)[0]
        model.S[:] = 0.0
        model.restore_predictor({})
        given = steppers.drifter_corrector(GivenNoise(model, model.random_flow(s).copy()), Y_DR, p, s, dt)[0]
        assert np.array_equal(direct, given)
    return dict(drift=dt * KT * drift_reference[0], dt=dt, DC=DC, EM=EM, EM1=EM1)


def _axial(x):
    """Relative displacement of the pair along its axis, (Δ2 - Δ1)·x̂."""
    return (x[..., 3:] - x[..., :3]) @ X_HAT


@pytest.mark.slow
def test_drifter_corrector_gives_thermal_drift(drift_samples):
    """The key test: mean one-step displacement of the drifter-corrector = dt kT ∇·M.

    300 draws (drift_samples): SE 3 % of the drift, on the pair axis and per component.
    Bounds 3 SE. A missing drift (Euler-Maruyama) fails at ~30 sigma; a drift wrong by
    a factor 2 (e.g. a full-step drifter) at ~15 sigma, by 10 % at 3 sigma.
    """
    d = drift_samples["drift"]
    x = drift_samples["DC"]
    n = len(x)
    m, se = x.mean(0), x.std(0, ddof=1) / math.sqrt(n)
    ax = _axial(x)
    ax_m, ax_se, ax_d = ax.mean(), ax.std(ddof=1) / math.sqrt(n), _axial(d)
    print(
        f"\ndrift along the pair axis: DC {ax_m:.4e} +- {ax_se:.1e}, dt kT div M {ax_d:.4e} "
        f"(ratio {ax_m / ax_d:.3f} +- {ax_se / ax_d:.3f})"
    )
    assert abs(ax_m - ax_d) < 3 * ax_se, (ax_m, ax_d, ax_se)
    assert ax_se < 0.05 * ax_d
    assert np.all(np.abs(m - d) < 3 * se), (m - d) / se


@pytest.mark.slow
def test_euler_maruyama_misses_the_drift(drift_samples):
    """Euler-Maruyama at the same configuration and fields: its mean displacement is zero
    (linear in the noise: the twelve-field average cancels to the CG tolerance, < 1 % of
    the drift), > 20 SE of the DC estimator away from dt kT ∇·M. With the plain draws
    (300, SE ~ ell/17) its mean is consistent with zero (4 SE), and the rms step is the
    ell that set dt (bound 12 %, SE 1.7 %; the rigid pair's mobility is ~4 % below the
    free one used for dt), so a wrong noise amplitude fails here as well."""
    d = drift_samples["drift"]
    em = drift_samples["EM"]
    x = drift_samples["DC"]
    ax_se = _axial(x).std(ddof=1) / math.sqrt(len(x))
    print(f"\nEM (12-field mean) along the pair axis: {_axial(em).mean():.2e}, drift {_axial(d):.4e}")
    assert np.abs(em.mean(0)).max() < 0.01 * np.abs(d).max()
    assert abs(_axial(em).mean() - _axial(d)) > 20 * ax_se
    em1 = drift_samples["EM1"]
    assert np.all(np.abs(em1.mean(0)) < 4 * em1.std(0, ddof=1) / math.sqrt(len(em1)))
    rms = math.sqrt(np.mean(em1**2))
    assert abs(rms / ELL - 1) < 0.12, rms


# ------------------------------------------------------------------------ 7. hard cases

OVERLAP_MSG = re.compile(r"step \d+: (\w+)\[(\d+)\] and (\w+)\[(\d+)\] overlap \(r = [0-9.]+ \(a_i\+a_j\)")


def test_large_steps_run_or_stop_cleanly(tmp_path):
    """kT so large that one step moves a tracer by 0.3 a rms per component: the run either
    finishes with finite positions or stops with RunError naming the pair - never NaN,
    never another exception. The step size is checked from the trajectory (it fails if
    the noise amplitude is wrong). With seed 3 the run goes through,
    although some barrier kicks reach several a in one step."""
    L, a, dt = 8.0, 1.0, 1e-3
    mu = lattice.periodic_self_mobility(a, L, ETA)
    kT = 0.3**2 / (2 * mu * dt)
    pos = [[1.0, 1.0, 1.0], [3.5, 1.4, 1.2], [1.5, 4.0, 5.0], [5.5, 5.0, 3.0], [6.0, 2.0, 6.0]]
    sc = scene(
        L,
        [dict(name="tracer", radius=a, count=5, positions=pos, rigid=True)],
        kT=kT,
        dt=dt,
        steps=40,
        grid=18,
        seed=3,
        steric={"enabled": True},
        path=str(tmp_path / "big.h5"),
    )
    try:
        runmod.run(sc)
        stopped = None
    except runmod.RunError as e:
        stopped = str(e)
        mt = OVERLAP_MSG.search(stopped)
        assert mt and mt.group(1) == mt.group(3) == "tracer" and mt.group(2) != mt.group(4), stopped
    with h5py.File(tmp_path / "big.h5", "r") as f:
        x = f["particles/tracer/position/value"][...] + L * f["particles/tracer/image/value"][...]
    assert len(x) >= 2 and np.all(np.isfinite(x))
    step = np.diff(x, axis=0)
    # Brownian step 0.3 a per component, from the median |Δx| (= 0.6745 sigma for a
    # Gaussian; 600 values, SE ~ 5 %): robust to the few barrier kicks of several a that
    # pairs entering the (kT-scaled, explicitly integrated) barrier receive at this dt
    ell = np.median(np.abs(step)) / 0.6745
    print(
        f"\n  step from median |dx|: {ell:.3f} a; largest |dx| {np.abs(step).max():.2f} a; "
        f"{'stopped: ' + stopped if stopped else 'ran through'}"
    )
    assert 0.24 < ell < 0.38, (ell, stopped)


def test_overlap_stop_names_the_pair(tmp_path):
    """Two tracers at 1.02 (a_i + a_j) with a barrier too weak for the Brownian kicks and
    overlap_stop = 0.99: the run stops with RunError naming tracer[0] and tracer[1], and
    the frames before the stop stay readable. (Kicks of 0.9 a rms per step, just under what
    `run` accepts (squirmsim.preflight: a Brownian rms step sqrt(6 D dt) below the radius),
    make the stop certain whatever the noise amplitude.)"""
    L, a, dt = 8.0, 1.0, 1e-3
    kT = 0.9**2 * a**2 / (6 * dt) * 6 * math.pi * ETA * a  # sqrt(6 D dt) = 0.9 a, D = kT / (6 pi eta a)
    sc = scene(
        L,
        [dict(name="tracer", radius=a, count=2, positions=[[2.0, 2.0, 2.0], [4.04, 2.0, 2.0]])],
        kT=kT,
        dt=dt,
        steps=200,
        grid=18,
        seed=4,
        steric={"enabled": True, "strength": 1e-6, "overlap_stop": 0.99},
        path=str(tmp_path / "ov.h5"),
    )
    with pytest.raises(runmod.RunError) as ei:
        runmod.run(sc)
    msg = str(ei.value)
    print("\n  " + msg)
    mt = OVERLAP_MSG.search(msg)
    assert mt, msg
    assert {(mt.group(1), mt.group(2)), (mt.group(3), mt.group(4))} == {("tracer", "0"), ("tracer", "1")}
    stop = int(re.search(r"step (\d+)", msg).group(1))
    with h5py.File(tmp_path / "ov.h5", "r") as f:
        steps = f["particles/tracer/position/step"][...]
        x = f["particles/tracer/position/value"][...]
    assert np.all(np.isfinite(x)) and (len(steps) == 0 or steps.max() < stop)


def test_tracer_at_barrier_edge_of_a_squirmer(tmp_path):
    """A squirmer (a_s = 1.5, U = 1, puller beta = 0.5, rigid, full squirming flow; default
    barrier strength 4 x 6 pi eta a_s U) swims straight at a Brownian tracer (a_t = 1, rms
    step 0.045 a_t per component and step) placed at the barrier edge R_ref = 1.1 (a_s + a_t),
    all with Brownian motion: 150 steps (U t = 1.5) go through without NaN or an overlap
    stop, the pair stays beyond 0.85 (a_s + a_t) (measured 0.99), and the tracer is pushed
    ahead by > 0.5 (measured 1.25; its Brownian spread over the run is 0.55 per component)."""
    L, a_s, a_t = 10.0, 1.5, 1.0
    U, dt = 1.0, 0.01
    mu_t = lattice.periodic_self_mobility(a_t, L, ETA)
    kT = 0.002 / (mu_t * dt) / 2  # tracer rms step 0.045 a per component
    ys = [3.0, 5.0, 5.0]
    yt = [3.0 + 1.1 * (a_s + a_t), 5.0, 5.0]
    sc = scene(
        L,
        [
            dict(
                name="squirmer",
                radius=a_s,
                count=1,
                positions=[ys],
                swim_speed=U,
                beta=0.5,
                orientations=[[1.0, 0.0, 0.0]],
            ),
            dict(name="tracer", radius=a_t, count=1, positions=[yt], rigid=False),
        ],
        kT=kT,
        dt=dt,
        steps=150,
        seed=5,
        steric={"enabled": True},
        tolerance=1e-3,
        every=5,
        path=str(tmp_path / "edge.h5"),
    )
    runmod.run(sc)
    with h5py.File(tmp_path / "edge.h5", "r") as f:
        xs = f["particles/squirmer/position/value"][...] + L * f["particles/squirmer/image/value"][...]
        xt = f["particles/tracer/position/value"][...] + L * f["particles/tracer/image/value"][...]
    assert np.all(np.isfinite(xs)) and np.all(np.isfinite(xt))
    r = np.linalg.norm(xt[:, 0] - xs[:, 0], axis=1)
    print(
        f"\n  min r = {r.min() / (a_s + a_t):.3f} (a_s + a_t); squirmer dx = {xs[-1, 0, 0] - xs[0, 0, 0]:.2f}, "
        f"tracer dx = {xt[-1, 0, 0] - xt[0, 0, 0]:.2f}"
    )
    assert r.min() > 0.85 * (a_s + a_t), r.min()
    assert xs[-1, 0, 0] - xs[0, 0, 0] > 0.5 * U * 150 * dt  # the squirmer advanced
    assert xt[-1, 0, 0] - xt[0, 0, 0] > 0.5  # ... and pushed the tracer ahead


# ----------------------------------------------------------------------- 8. reproducibility


def test_brownian_run_bit_identical_for_1_and_2_threads(tmp_path):
    """A short Brownian run with squirmers and tracers (drifter-corrector, barrier, rigid
    squirmers with flow): solver.threads = 1 and 2 give bit-identical datasets."""
    L = 10.0
    pos_s = [[2.0, 2.0, 2.0], [6.5, 6.0, 5.5]]
    pos_t = [[4.6, 2.2, 2.1], [2.0, 5.0, 7.0], [8.0, 8.0, 1.0], [7.0, 3.0, 8.0]]
    files = []
    for threads in (1, 2):
        path = tmp_path / f"t{threads}.h5"
        sc = scene(
            L,
            [
                dict(
                    name="squirmer",
                    radius=1.5,
                    count=2,
                    positions=pos_s,
                    swim_speed=2.0,
                    beta=-0.5,
                    orientations=[[1.0, 0.2, 0.0], [0.0, -1.0, 0.3]],
                ),
                dict(name="tracer", radius=1.0, count=4, positions=pos_t, rigid=False),
            ],
            kT=0.05,
            dt=0.02,
            steps=20,
            seed=8,
            steric={"enabled": True},
            tolerance=1e-3,
            threads=threads,
            every=2,
            path=str(path),
        )
        runmod.run(sc)
        files.append(path)
    seen = []
    with h5py.File(files[0], "r") as f1, h5py.File(files[1], "r") as f2:

        def visit(name, obj):
            if isinstance(obj, h5py.Dataset):
                seen.append(name)
                assert np.array_equal(obj[...], f2[name][...]), name

        f1["particles"].visititems(lambda n, o: visit("particles/" + n, o))
    assert any(s.endswith("tracer/position/value") for s in seen)
    assert any(s.endswith("squirmer/orientation/value") for s in seen)
    with h5py.File(files[0], "r") as f:
        x = f["particles/tracer/position/value"][...]
    assert not np.array_equal(x[0], x[-1])  # it moved
