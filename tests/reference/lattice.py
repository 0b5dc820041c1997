"""Independent continuum-FCM reference ("oracle") for the squirmsim tests.

Everything here is a dense lattice sum over the wavevectors of a triply periodic
box, written straight from docs/model.md sections 2 and 3.  It deliberately shares
no code with the engine (numpy and scipy only, nothing from ``squirmsim``): it has no
grid, no spreading and no FFT, so it cannot inherit a gridding bug.  The price is
speed, which is fine for the few-particle configurations tests need.

Conventions (model.md §2)
-------------------------
* Envelopes of a particle of radius a:  sigma_D = a/sqrt(pi), sigma_T = a/(6 sqrt(pi))^(1/3).
  Fourier factors  D^(k) = exp(-k^2 sigma_D^2/2),  T^(k) = exp(-k^2 sigma_T^2/2),
  times the phase exp(-i k.Y) for a particle at Y.
* Forcing f = sum_n F_n D_n + S_n.grad T_n + G_n.grad D_n + H_n lap T_n, whose transform
  (f^(k) = int f e^{-ik.x} dx) is  F D^ + i (S k) T^ + i (G k) D^ - k^2 H T^  (times the phase).
* Stokes:  u^ = (I - k^k^) f^ / (eta k^2),  u(x) = (1/V) sum_{k != 0} u^ e^{ik.x}.
* Averages:  V_n = int u D_n,  Omega_n = 1/2 int (curl u) T_n,  E_n = int sym(grad u) T_n.

Because f is real, u^(-k) = conj(u^(k)): we sum over one half of k-space and take
2 Re(...), which halves the work.
"""

from __future__ import annotations

import numpy as np
from scipy.special import erf

__all__ = [
    "sigma_delta",
    "sigma_theta",
    "fcm_lattice",
    "mobility_lattice",
    "rigid_lattice",
    "squirmer_modes",
    "squirmer_lattice",
    "periodic_self_mobility",
    "pair_mobility_unbounded",
    "blake_flow",
    "stresslet_basis",
]

SQRT_PI = np.sqrt(np.pi)

# Budget for the largest complex work array of one k-chunk (elements).  2e6 complex
# doubles = 32 MB; a chunk holds a handful of such arrays, so peak memory stays
# around a few hundred MB whatever the box size.
_CHUNK_ELEMENTS = 2_000_000


def sigma_delta(a):
    """Width of the translational (Delta) envelope, model.md §2."""
    return np.asarray(a, dtype=float) / SQRT_PI


def sigma_theta(a):
    """Width of the rotational/strain (Theta) envelope, model.md §2 (0.454735 a)."""
    return np.asarray(a, dtype=float) / (6.0 * SQRT_PI) ** (1.0 / 3.0)


def stresslet_basis():
    """Orthonormal (Frobenius) basis of the 5-dim space of symmetric traceless 3x3.

    Orthonormality makes the assembled rigidity map S -> E a symmetric matrix in
    these coordinates (the FCM S-E block is symmetric negative definite), and lets
    us read coordinates of E off by plain inner products.
    """
    e = np.zeros((5, 3, 3))
    e[0, 0, 0], e[0, 1, 1] = 1 / np.sqrt(2), -1 / np.sqrt(2)
    e[1, 0, 0] = e[1, 1, 1] = 1 / np.sqrt(6)
    e[1, 2, 2] = -2 / np.sqrt(6)
    e[2, 0, 1] = e[2, 1, 0] = 1 / np.sqrt(2)
    e[3, 0, 2] = e[3, 2, 0] = 1 / np.sqrt(2)
    e[4, 1, 2] = e[4, 2, 1] = 1 / np.sqrt(2)
    return e


# ----------------------------------------------------------------------------------
# wavevectors and the core lattice sum
# ----------------------------------------------------------------------------------


def _box_edges(box):
    L = np.broadcast_to(np.asarray(box, dtype=float), (3,)).copy()
    if np.any(L <= 0):
        raise ValueError(f"box edges must be positive, got {L}")
    return L


class _HalfSpace:
    """The half space of k = 2 pi m / L, 0 < |k| < kmax, with separable factors.

    Half space: m_z > 0, or m_z = 0 and m_y > 0, or m_z = m_y = 0 and m_x > 0; with
    its mirror image it is every k != 0 exactly once.  We walk it plane by plane
    (fixed m_z).  Phases and Gaussians factorise over the axes,
    exp(-ik.Y - k^2 s^2/2) = f_x(m_x) f_y(m_y) f_z(m_z), so each factor is tabulated
    once per axis and a k costs two gathers and two multiplies instead of a complex
    exponential per particle (the exponentials dominated the run time otherwise),
    with tables of size O(m_max) rather than O(m_max^2).
    """

    def __init__(self, L, kmax):
        self.dk = 2.0 * np.pi / L
        self.mmax = np.floor(kmax / self.dk).astype(int)
        mx = np.arange(-self.mmax[0], self.mmax[0] + 1)
        my = np.arange(-self.mmax[1], self.mmax[1] + 1)
        MX, MY = np.meshgrid(mx, my, indexing="ij")
        # flat (m_x, m_y) grid: axis-table rows and wavevector components
        self.ix = (MX + self.mmax[0]).ravel()
        self.iy = (MY + self.mmax[1]).ravel()
        self.kx_axis = mx * self.dk[0]
        self.ky_axis = my * self.dk[1]
        self.kx = self.kx_axis[self.ix]
        self.ky = self.ky_axis[self.iy]
        self.kperp2 = self.kx**2 + self.ky**2
        self.kmax2 = kmax * kmax
        self.upper0 = ((MY > 0) | ((MY == 0) & (MX > 0))).ravel()

    @staticmethod
    def axis_table(k, X, s2, sign):
        """(len(k), n) table exp(sign i k X - k^2 s2/2), X and s2 per column."""
        return np.exp(sign * 1j * np.outer(k, X) - 0.5 * np.outer(k * k, s2))

    def tables(self, X, s2, sign):
        """Per-axis x and y tables for points X (n,3) with variances s2 (n,)."""
        return (
            self.axis_table(self.kx_axis, X[:, 0], s2, sign),
            self.axis_table(self.ky_axis, X[:, 1], s2, sign),
            X[:, 2],
            s2,
            sign,
        )

    def factor(self, tab, kz, idx):
        """(len(idx), n) factor on the plane k_z = kz for the grid points idx."""
        tx, ty, z, s2, sign = tab
        fz = np.exp(sign * 1j * kz * z - 0.5 * kz * kz * s2)
        return tx[self.ix[idx]] * (ty[self.iy[idx]] * fz)

    def planes(self, max_rows):
        """Yield (kz, flat indices into the xy grid) in slices of <= max_rows."""
        for mz in range(0, self.mmax[2] + 1):
            kz = mz * self.dk[2]
            inside = self.kperp2 + kz * kz < self.kmax2
            if mz == 0:
                inside &= self.upper0
            idx = np.flatnonzero(inside)
            for start in range(0, len(idx), max_rows):
                yield kz, idx[start : start + max_rows]


def _lattice_core(L, Y, radii, F, S, G, H, eta, kmax_factor, points, kmax=None, es_index=None):
    """Batched lattice sum.

    F, H: (B, N, 3); S, G: (B, N, 3, 3) (any may be None).  The batch axis B lets
    one pass over k-space serve several right-hand sides (e.g. the 3N unit forces
    of a mobility matrix), sharing the cost of phases and Gaussians.
    kmax overrides kmax_factor / sigma_min.  es_index (particle indices) also
    assembles the stresslet -> strain map among those particles (see _es_block).
    Returns V (B,N,3), Omega (B,N,3), E (B,N,3,3), u (B,M,3) or None, and the
    (5 n_es, 5 n_es) map when es_index is given.
    """
    N = Y.shape[0]
    present = [x for x in (F, S, G, H) if x is not None]
    B = present[0].shape[0] if present else 1
    has = {name: x is not None and np.any(x) for name, x in zip("FSGH", (F, S, G, H))}

    sD2 = sigma_delta(radii) ** 2
    sT2 = sigma_theta(radii) ** 2
    # The k-space cut is set by the *source* envelopes that carry a forcing: every
    # gathered mode is weighted by (source Gaussian) x (gather Gaussian), and the
    # gather Gaussian only shrinks the tail.  At |k| sigma = 8 the product of two
    # Gaussians is e^-64, far below double precision; a bare source Gaussian (flow
    # at points) is e^-32 ~ 1e-14 there.
    widths = []
    if has["F"] or has["G"]:
        widths.append(np.sqrt(sD2.min()))
    if has["S"] or has["H"]:
        widths.append(np.sqrt(sT2.min()))
    es = None if es_index is None else np.asarray(es_index, dtype=int)
    nes = 0 if es is None else len(es)
    if nes:
        widths.append(np.sqrt(sT2[es].min()))
    M = 0 if points is None else len(points)
    if not widths:
        u0 = None if points is None else np.zeros((B, M, 3))
        out = (np.zeros((B, N, 3)), np.zeros((B, N, 3)), np.zeros((B, N, 3, 3)), u0)
        return out if es is None else out + (np.zeros((5 * nes, 5 * nes)),)
    if kmax is None:
        kmax = kmax_factor / min(widths)
    hs = _HalfSpace(L, kmax)
    basis = stresslet_basis()
    acc_es = np.zeros((nes * nes, 25)) if nes else None

    # Coefficient blocks of the spreading, (N, 3B) each, columns (b, i); the factor
    # i of the gradient terms is folded in here, where it is cheap.
    def cols(x):  # (B, N, 3) -> (N, 3B)
        return x.transpose(1, 0, 2).reshape(N, 3 * B).astype(complex)

    CF = cols(F) if has["F"] else None
    CH = -cols(H) if has["H"] else None  # times k^2 below
    CS = [1j * cols(S[..., j]) for j in range(3)] if has["S"] else None  # S_ij k_j
    CG = [1j * cols(G[..., j]) for j in range(3)] if has["G"] else None

    # axis tables of the source/gather factors a = Delta^ e^{-ikY}, c = Theta^ e^{-ikY}
    # and of the evaluation phases e^{+ik.x} at the points
    tabA = hs.tables(Y, sD2, -1.0)
    tabC = hs.tables(Y, sT2, -1.0)
    tabP = None if points is None else hs.tables(points, np.zeros(M), +1.0)

    width = max(3 * B, N, M, 1)
    max_rows = int(max(2_000, _CHUNK_ELEMENTS // width))

    acc_V = np.zeros((N, 3 * B), dtype=complex)  # sum conj(a_n) u^_(b,i)
    acc_M = np.zeros((3, N, 3 * B), dtype=complex)  # sum conj(c_n) k_j u^_(b,i)
    acc_u = None if points is None else np.zeros((M, 3 * B), dtype=complex)

    for kz, idx in hs.planes(max_rows):
        nk = len(idx)
        K = np.empty((nk, 3))
        K[:, 0] = hs.kx[idx]
        K[:, 1] = hs.ky[idx]
        K[:, 2] = kz
        k2 = hs.kperp2[idx] + kz * kz
        a = hs.factor(tabA, kz, idx)
        c = hs.factor(tabC, kz, idx)
        # f^(k) = F D^ - k^2 H T^ + i S k T^ + i G k D^   (all with e^{-ik.Y})
        fhat = np.zeros((nk, 3 * B), dtype=complex)
        if CF is not None:
            fhat += a @ CF
        if CH is not None:
            fhat += (c @ CH) * k2[:, None]
        for j in range(3):
            t = None
            if CS is not None:
                t = c @ CS[j]
            if CG is not None:
                t = a @ CG[j] if t is None else t + a @ CG[j]
            if t is not None:
                fhat += t * K[:, j : j + 1]
        # Stokes: remove the longitudinal part, divide by eta k^2.
        fhat = fhat.reshape(nk, B, 3)
        kf = np.einsum("kbi,ki->kb", fhat, K) / k2[:, None]
        uhat = (fhat - kf[:, :, None] * K[:, None, :]) / (eta * k2)[:, None, None]
        uhat = uhat.reshape(nk, 3 * B)
        # Gathers: conjugate phase e^{+ik.Y} times the gather envelope.
        ac, cc = a.conj().T, c.conj().T
        acc_V += ac @ uhat
        for j in range(3):
            acc_M[j] += cc @ (uhat * K[:, j : j + 1])
        if points is not None:
            acc_u += hs.factor(tabP, kz, idx).T @ uhat
        if nes:
            acc_es += _es_block(c[:, es], K, k2, basis)

    vol = float(np.prod(L))
    # Half-space sums: the full sum over k != 0 is 2 Re of them.
    V_out = (2.0 / vol) * acc_V.real.reshape(N, B, 3).transpose(1, 0, 2)
    # grad[b, n, i, j] = int d_j u_i Theta_n = sum_k i k_j u^_i Theta^ e^{ikY} / vol
    grad = (2.0 / vol) * (1j * acc_M).real.reshape(3, N, B, 3).transpose(2, 1, 3, 0)
    E_out = 0.5 * (grad + grad.transpose(0, 1, 3, 2))
    # Omega = 1/2 int curl(u) Theta:  Omega_x = 1/2 (d_y u_z - d_z u_y), etc.
    Om_out = 0.5 * np.stack(
        [
            grad[..., 2, 1] - grad[..., 1, 2],
            grad[..., 0, 2] - grad[..., 2, 0],
            grad[..., 1, 0] - grad[..., 0, 1],
        ],
        axis=-1,
    )
    u_out = None
    if points is not None:
        u_out = (2.0 / vol) * acc_u.real.reshape(M, B, 3).transpose(1, 0, 2)
    if es is None:
        return V_out, Om_out, E_out, u_out
    # A[(m, beta), (n, alpha)] = coordinate beta of E_m per unit basis stresslet
    # alpha on particle n; accumulated as [(m, n), (beta, alpha)].
    A = (-2.0 / (vol * eta)) * acc_es.reshape(nes, nes, 5, 5).transpose(0, 2, 1, 3)
    return V_out, Om_out, E_out, u_out, A.reshape(5 * nes, 5 * nes)


def _es_block(c, K, k2, basis):
    """One chunk of the stresslet -> strain map, assembled directly.

    With f^ = i (e_alpha k) c_n (unit basis stresslet alpha on particle n) and the
    strain gather  e_beta : E_m = sum_k i (e_beta k) . u^ conj(c_m) / V,  the map is
        A = -(1/(V eta)) sum_{k != 0} Re(conj(c_m) c_n) Q_beta,alpha(k),
        Q = [(e_beta k).(e_alpha k) - (k.e_beta k)(k.e_alpha k)/k^2] / k^2,
    symmetric under (m, beta) <-> (n, alpha).  Per k this costs O(n^2 + 25)
    instead of pushing 5n right-hand sides through the full solve.
    Returns the chunk's sum_k Re(conj(c_m) c_n) Q as [(m, n), (beta, alpha)]
    (half-space; the caller applies -2/(V eta)).
    """
    w = np.einsum("aij,kj->kai", basis, K)  # e_alpha k, (nk, 5, 3)
    kw = np.einsum("kai,ki->ka", w, K)  # k.e_alpha.k
    Q = np.einsum("kai,kbi->kab", w, w) - kw[:, :, None] * kw[:, None, :] / k2[:, None, None]
    Q = (Q / k2[:, None, None]).reshape(len(k2), 25)
    n = c.shape[1]
    R = (c.conj()[:, :, None] * c[:, None, :]).real.reshape(len(k2), n * n)
    return R.T @ Q


def _prep(box, positions, radii):
    L = _box_edges(box)
    Y = np.atleast_2d(np.asarray(positions, dtype=float))
    N = Y.shape[0]
    r = np.broadcast_to(np.asarray(radii, dtype=float), (N,)).copy()
    return L, Y, r, N


def _batch(x, N, shape):
    """Optional per-particle array -> (1, N, *shape) float array (or None)."""
    if x is None:
        return None
    x = np.asarray(x, dtype=float).reshape((N,) + shape)
    return x[None]


def fcm_lattice(
    box, positions, radii, *, forces=None, stresslets=None, G=None, H=None, eta=1.0, kmax_factor=8.0, points=None
):
    """Continuum FCM flow in a triply periodic box as a dense k-space sum.

    box: float or 3 edges.  positions (N,3), radii scalar or (N,).
    forces (N,3) on Delta; stresslets (N,3,3) symmetric on grad Theta; G (N,3,3)
    symmetric on grad Delta; H (N,3) on lap Theta.  Sum over k = 2 pi m / L, k != 0,
    |k| < kmax_factor / sigma_min.
    Returns {"V": (N,3), "Omega": (N,3), "E": (N,3,3)} and "u": (M,3) at points.
    """
    L, Y, r, N = _prep(box, positions, radii)
    pts = None if points is None else np.atleast_2d(np.asarray(points, dtype=float))
    V, Om, E, u = _lattice_core(
        L,
        Y,
        r,
        _batch(forces, N, (3,)),
        _batch(stresslets, N, (3, 3)),
        _batch(G, N, (3, 3)),
        _batch(H, N, (3,)),
        eta,
        kmax_factor,
        pts,
    )
    out = {"V": V[0], "Omega": Om[0], "E": E[0]}
    if pts is not None:
        out["u"] = u[0]
    return out


def mobility_lattice(box, positions, radii, *, eta=1.0, kmax_factor=8.0):
    """Dense FCM translational mobility (3N, 3N): V_n,i = sum_m,j M[3n+i, 3m+j] F_m,j.

    One batched lattice pass with the 3N unit forces as right-hand sides.
    """
    L, Y, r, N = _prep(box, positions, radii)
    F = np.zeros((3 * N, N, 3))
    for n in range(N):
        for i in range(3):
            F[3 * n + i, n, i] = 1.0
    V, _, _, _ = _lattice_core(L, Y, r, F, None, None, None, eta, kmax_factor, None)
    return V.reshape(3 * N, 3 * N).T


def rigid_lattice(
    box, positions, radii, rigid, *, forces=None, G=None, H=None, K=None, eta=1.0, kmax_factor=8.0, points=None
):
    """Solve the rigidity constraint E_n = K_n (E_n = int sym(grad u) Theta_n) exactly.

    Unknowns: the symmetric traceless stresslet S_n (5 components) of every particle
    with rigid[n] True.  Pass 1 computes the strains of the given forcing (F, G, H)
    and assembles the dense map S -> E among the rigid particles directly in
    k-space (_es_block); a dense solve gives S; pass 2 evaluates everything for the
    forcing plus S.  Both passes use the same k set.
    K: (N,3,3) target strains (default 0); only its traceless symmetric part can be
    met (the flow is incompressible, so tr E = 0), and that part is what we impose.
    Returns the fcm_lattice dict plus "S" (N,3,3), "M_ES" (the assembled map in the
    coordinates of stresslet_basis(), rigid particles in order) and "residual"
    (max |A s - b| of the solve, in those coordinates).
    """
    L, Y, r, N = _prep(box, positions, radii)
    rigid = np.broadcast_to(np.asarray(rigid, dtype=bool), (N,))
    idx = np.flatnonzero(rigid)
    nr = len(idx)
    basis = stresslet_basis()
    pts = None if points is None else np.atleast_2d(np.asarray(points, dtype=float))
    Fb, Gb, Hb = _batch(forces, N, (3,)), _batch(G, N, (3, 3)), _batch(H, N, (3,))

    # One k set for both passes: the widths of every envelope that may carry a
    # source (the rigid particles' Theta, through S).
    widths = []
    if (Fb is not None and np.any(Fb)) or (Gb is not None and np.any(Gb)):
        widths.append(sigma_delta(r).min())
    if (Hb is not None and np.any(Hb)) or nr:
        widths.append(sigma_theta(r).min())
    kmax = kmax_factor / min(widths) if widths else None

    S = np.zeros((N, 3, 3))
    A = np.zeros((0, 0))
    residual = 0.0
    if nr:
        _, _, E0, _, A = _lattice_core(L, Y, r, Fb, None, Gb, Hb, eta, kmax_factor, None, kmax=kmax, es_index=idx)
        target = np.zeros((N, 3, 3)) if K is None else np.asarray(K, float).reshape(N, 3, 3)
        # coordinates in the orthonormal traceless basis
        b = (np.einsum("nij,aij->na", target[idx], basis) - np.einsum("nij,aij->na", E0[0, idx], basis)).reshape(5 * nr)
        # A is symmetric negative definite; a dense LU solve is exact enough.
        s = np.linalg.solve(A, b)
        residual = float(np.max(np.abs(A @ s - b)))
        S[idx] = np.einsum("qa,aij->qij", s.reshape(nr, 5), basis)
    V, Om, E, u = _lattice_core(L, Y, r, Fb, S[None], Gb, Hb, eta, kmax_factor, pts, kmax=kmax)
    out = {"V": V[0], "Omega": Om[0], "E": E[0], "S": S, "M_ES": A, "residual": residual}
    if pts is not None:
        out["u"] = u[0]
    return out


# ----------------------------------------------------------------------------------
# squirmers (model.md §3)
# ----------------------------------------------------------------------------------


def squirmer_modes(a, U, B2, p, eta=1.0):
    """Squirming modes and their closed-form self-contamination, model.md §3.

    B1 = 3U/2;  H = -(4/3) pi eta a^3 B1 p;  G = (4/3) pi eta a^2 B2 (3 p p^T - I);
    C = [2 pi (sigma_D^2 + sigma_T^2)]^(-3/2);  W = -(2/(3 eta)) C H;  K = -(C/(5 eta)) G.
    Vectorised: a, U, B2 scalars or (N,), p (3,) or (N,3).
    """
    p = np.asarray(p, dtype=float)
    single = p.ndim == 1
    p = np.atleast_2d(p)
    n = p.shape[0]
    a = np.broadcast_to(np.asarray(a, float), (n,))
    U = np.broadcast_to(np.asarray(U, float), (n,))
    B2 = np.broadcast_to(np.asarray(B2, float), (n,))
    B1 = 1.5 * U
    H = -(4.0 / 3.0) * np.pi * eta * (a**3 * B1)[:, None] * p
    ppT = np.einsum("ni,nj->nij", p, p)
    G = (4.0 / 3.0) * np.pi * eta * (a**2 * B2)[:, None, None] * (3.0 * ppT - np.eye(3))
    C = (2.0 * np.pi * (sigma_delta(a) ** 2 + sigma_theta(a) ** 2)) ** -1.5
    W = -(2.0 / (3.0 * eta)) * C[:, None] * H
    K = -(C / (5.0 * eta))[:, None, None] * G
    out = {"H": H, "G": G, "W": W, "K": K, "B1": B1, "B2": B2, "C": C}
    if single:
        out = {k: v[0] for k, v in out.items()}
    return out


def squirmer_lattice(
    box, positions, radii, swim_speed, beta, orientations, rigid, *, forces=None, eta=1.0, kmax_factor=8.0, points=None
):
    """Full squirmer reference (model.md §3) in a periodic box.

    Modes (H, G) for every particle from its swim speed U and beta (B2 = beta B1);
    U = 0 gives zero modes, i.e. a passive particle.  Rigid particles get stresslets
    with int sym(grad u) Theta_n = K_n (the self-strain target).  Reported:
        V_n = U p_n - W_n + int u Delta_n,
        E_n = -K_n + int sym(grad u) Theta_n   (zero for rigid particles),
        Omega_n = 1/2 int curl(u) Theta_n      (H, G give no self-rotation).
    Returns dict V, Omega, E, S, residual, the modes H, G, W, K, and u at points
    (the lab-frame fluid velocity, no subtraction).
    """
    L, Y, r, N = _prep(box, positions, radii)
    U = np.broadcast_to(np.asarray(swim_speed, float), (N,))
    beta = np.broadcast_to(np.asarray(beta, float), (N,))
    p = np.asarray(orientations, float).reshape(N, 3)
    p = p / np.linalg.norm(p, axis=1, keepdims=True)
    modes = squirmer_modes(r, U, beta * 1.5 * U, p, eta=eta)
    res = rigid_lattice(
        L,
        Y,
        r,
        rigid,
        forces=forces,
        G=modes["G"],
        H=modes["H"],
        K=modes["K"],
        eta=eta,
        kmax_factor=kmax_factor,
        points=points,
    )
    res = dict(res)
    res["V"] = U[:, None] * p - modes["W"] + res["V"]
    res["E"] = res["E"] - modes["K"]
    for key in ("H", "G", "W", "K"):
        res[key] = modes[key]
    return res


# ----------------------------------------------------------------------------------
# closed forms
# ----------------------------------------------------------------------------------


def periodic_self_mobility(a, L, eta=1.0):
    """FCM self-mobility in a periodic cube, model.md §2 (Gaussian: 4, not 4 pi/3)."""
    x = a / L
    return (1.0 - 2.837297 * x + 4.0 * x**3) / (6.0 * np.pi * eta * a)


def _pair_AB(r, sigma, eta):
    """A(r), B(r) of model.md §2; Taylor series near r = 0 where the closed form
    cancels catastrophically (both terms ~ sigma^2/r^2)."""
    r = np.asarray(r, dtype=float)
    s = r / (2.0 * sigma)
    A = np.empty_like(s)
    B = np.empty_like(s)
    big = s >= 0.5
    if np.any(big):
        rb, sb = r[big], s[big]
        e, g = erf(sb), np.exp(-sb * sb) / SQRT_PI
        A[big] = ((1 + 2 * sigma**2 / rb**2) * e - (2 * sigma / rb) * g) / (8 * np.pi * eta * rb)
        B[big] = ((1 - 6 * sigma**2 / rb**2) * e + (6 * sigma / rb) * g) / (8 * np.pi * eta * rb**3)
    if np.any(~big):
        # From the erf and exp series (derived term by term, s = r/(2 sigma)):
        # A = 1/(8 pi eta sigma sqrt(pi)) sum_n (-1)^n s^2n/n! [1/(2n+1) + 1/(2n+3)]
        # B = 1/(64 pi eta sigma^3 sqrt(pi)) sum_n (-1)^n s^2n/(n+1)! [6/(2n+5) - 2/(2n+3)]
        ss = s[~big] ** 2
        sa = np.zeros_like(ss)
        sb_ = np.zeros_like(ss)
        term = np.ones_like(ss)  # (-1)^n s^2n / n!
        for n in range(20):
            sa += term * (1.0 / (2 * n + 1) + 1.0 / (2 * n + 3))
            sb_ += term / (n + 1) * (6.0 / (2 * n + 5) - 2.0 / (2 * n + 3))
            term = term * (-ss) / (n + 1)
        A[~big] = sa / (8 * np.pi * eta * sigma * SQRT_PI)
        B[~big] = sb_ / (64 * np.pi * eta * sigma**3 * SQRT_PI)
    return A, B


def pair_mobility_unbounded(x, a, eta=1.0):
    """Unbounded FCM pair mobility A(r) I + B(r) x x^T, equal radii (model.md §2).

    x = Y_n - Y_m (3,) -> (3,3); or (M,3) -> (M,3,3).  x = 0 gives I/(6 pi eta a).
    """
    x = np.asarray(x, dtype=float)
    single = x.ndim == 1
    x = np.atleast_2d(x)
    r = np.linalg.norm(x, axis=1)
    A, B = _pair_AB(r, float(sigma_delta(a)), eta)
    M = A[:, None, None] * np.eye(3) + B[:, None, None] * np.einsum("mi,mj->mij", x, x)
    return M[0] if single else M


def blake_flow(x, p, a, U, beta):
    """Unbounded steady-squirmer flow (Blake 1971), lab frame, model.md §3.

    x (M,3) relative to the centre, p unit orientation.  B1 = 3U/2, B2 = beta B1.
    u = -(B1/3)(a/r)^3 (I - 3 xh xh) p + B2 [(a/r)^4 - (a/r)^2] (3cos^2 - 1)/2 xh
        - B2 (a/r)^4 cos (I - xh xh) p
    """
    x = np.atleast_2d(np.asarray(x, dtype=float))
    p = np.asarray(p, dtype=float)
    p = p / np.linalg.norm(p)
    B1 = 1.5 * U
    B2 = beta * B1
    r = np.linalg.norm(x, axis=1)
    xh = x / r[:, None]
    c = xh @ p
    q = a / r
    dip = -(B1 / 3.0) * q[:, None] ** 3 * (p[None, :] - 3.0 * c[:, None] * xh)
    rad = (B2 * (q**4 - q**2) * 0.5 * (3 * c**2 - 1))[:, None] * xh
    tan = -(B2 * q**4 * c)[:, None] * (p[None, :] - c[:, None] * xh)
    return dip + rad + tan
