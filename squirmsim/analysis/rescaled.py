"""Rescaled displacement PDFs and the paper's Gaussianity test, with a distance criterion.

Delmotte et al. judge Gaussianity from PDFs of u = Δx / (2 D_eff Δt)^{1/2}: where
transport is diffusive, Var(Δx) = 2 D_eff Δt per direction, so u has unit variance and
the PDFs of all lags collapse onto the unit Gaussian φ(u). Here x, y and z (a film: x, y) are pooled,
each direction centred on its own mean displacement (a drift is not non-Gaussianity,
as in `pdf`), and each lag gets numbers instead of a look at a figure:

- ``variance``: ⟨u²⟩ (1 where the scaling holds), block jackknife error;
- ``tail3``: P(|u| > 3) against the Gaussian's 0.0027, error and z = (tail3 - 0.0027)/se
  (se scaled up to the Gaussian's count where fewer are seen: `RescaledLag.tail3_z`);
- ``ks``: Kolmogorov distance sup |F(u) - Φ(u)| (on edges 0.05 apart), ``l1``: ∫ |P - φ| du
  (bins 0.25 wide, overflow included). Both are positive even for Gaussian data, so each
  comes with its null distribution: a Gaussian multiplier bootstrap over the tracer blocks
  (pooled estimate + Σ_b g_b w_b (F_b - F), g_b ~ N(0, 1)), i.e. the distance that the
  sampling noise of these very blocks gives when the truth is φ. ``ks_sigma`` is
  (ks - null mean) / null sd, ``ks_p`` the fraction of null draws at or above ks;
- the excess kurtosis and its error, beside them.

Verdict (``gaussian``): not Gaussian when ks_p < 0.01 or |z(tail3)| > 3. D_eff's own
error is not carried into the criteria (it is the same number at every lag).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .blocks import jackknife
from .displacements import DEFAULT_BUDGET, Moments, central_moments, iter_displacements
from .kurtosis import excess_kurtosis
from .pool import SeedPool

TAIL3_GAUSSIAN = math.erfc(3.0 / math.sqrt(2.0))  # P(|u| > 3) of the unit Gaussian, 0.0027
U_MAX = 8.0  # rescaled range of the fine bins (overflow beyond)
FINE = 0.05  # fine bin width (Kolmogorov distance, tail mass, figure)
COARSE = 5  # fine bins per L1 bin (0.25)
KS_P_MIN = 0.01
TAIL_Z_MAX = 3.0
N_BOOT = 2000


def _phi_cdf(u):
    return 0.5 * np.array([math.erfc(-x / math.sqrt(2.0)) for x in np.ravel(u)]).reshape(np.shape(u))


@dataclass
class RescaledLag:
    lag: float
    frame_lag: int
    n: int  # displacements pooled (x, y, z or a film's x, y, and origins)
    d_eff: float
    scale: float  # (2 D_eff Δt)^{1/2}
    drift: np.ndarray  # (3,) mean Δx per direction, removed
    edges: np.ndarray  # fine bin edges in u, -U_MAX .. U_MAX
    counts: np.ndarray  # (blocks, bins + 2): [below -U_MAX, fine bins..., above U_MAX]
    variance: float
    variance_se: float
    tail3: float
    tail3_se: float
    ks: float
    ks_se: float
    ks_null_mean: float
    ks_null_sd: float
    ks_null_q99: float
    ks_p: float
    l1: float
    l1_se: float
    l1_null_mean: float
    l1_null_sd: float
    l1_p: float
    kurtosis: float
    kurtosis_se: float

    @property
    def tail3_z(self) -> float:
        """(tail3 - 0.0027) / se, se scaled up to the Gaussian's tail mass where fewer are seen:
        rare counts' block errors shrink with the count, and a low count would read as a
        significant deficit (the variance of a count is ~ its mean)."""
        if not (self.tail3 > 0 and self.tail3_se > 0):
            return math.nan
        return (self.tail3 - TAIL3_GAUSSIAN) / (self.tail3_se * math.sqrt(max(1.0, TAIL3_GAUSSIAN / self.tail3)))

    @property
    def ks_sigma(self) -> float:
        return (self.ks - self.ks_null_mean) / self.ks_null_sd if self.ks_null_sd > 0 else math.nan

    @property
    def l1_sigma(self) -> float:
        return (self.l1 - self.l1_null_mean) / self.l1_null_sd if self.l1_null_sd > 0 else math.nan

    @property
    def gaussian(self) -> bool | None:
        """The verdict; None without errors (fewer than 2 tracer blocks)."""
        z = self.tail3_z
        if not (math.isfinite(self.ks_p) and math.isfinite(z)):
            return None
        return bool(self.ks_p >= KS_P_MIN and abs(z) <= TAIL_Z_MAX)

    def density(self):
        """(u at fine bin centres, P(u), Poisson error): the pooled rescaled PDF."""
        c = self.counts.sum(axis=0)[1:-1]
        centres = 0.5 * (self.edges[:-1] + self.edges[1:])
        return centres, c / (self.n * FINE), np.sqrt(c) / (self.n * FINE)

    def row(self) -> dict:
        keys = (
            "lag frame_lag n d_eff scale variance variance_se tail3 tail3_se tail3_z ks ks_se ks_null_mean "
            "ks_null_sd ks_null_q99 ks_sigma ks_p l1 l1_se l1_null_mean l1_null_sd l1_sigma l1_p kurtosis kurtosis_se"
        ).split()
        out = {k: getattr(self, k) for k in keys}
        out["gaussian"] = self.gaussian
        out["drift_removed"] = self.drift.tolist()
        return out


def _distances(counts, cdf_edges, coarse_mass):
    """(ks, l1) of pooled counts (bins + 2) against the Gaussian."""
    n = counts.sum()
    cdf = np.cumsum(counts)[:-1] / n  # at the fine edges -U .. U
    ks = float(np.max(np.abs(cdf - cdf_edges)))
    mass = _coarse(counts) / n
    return ks, float(np.sum(np.abs(mass - coarse_mass)))


def _coarse(counts):
    """(..., fine + 2) -> (..., fine / COARSE + 2): L1 bins, the overflow bins kept."""
    inner = counts[..., 1:-1]
    shape = inner.shape[:-1] + (inner.shape[-1] // COARSE, COARSE)
    return np.concatenate([counts[..., :1], inner.reshape(shape).sum(axis=-1), counts[..., -1:]], axis=-1)


def _null(block_counts, cdf_edges, coarse_mass, rng):
    """Multiplier-bootstrap draws of (ks, l1) when the truth is the pooled expectation."""
    n_b = block_counts.sum(axis=1)
    keep = n_b > 0
    block_counts, n_b = block_counts[keep], n_b[keep]
    nb = len(n_b)
    if nb < 2:
        return np.full(1, np.nan), np.full(1, np.nan)
    N = n_b.sum()
    w = (n_b / N)[:, None] * math.sqrt(nb / (nb - 1))
    cdf_b = np.cumsum(block_counts, axis=1)[:, :-1] / n_b[:, None]
    cdf = np.cumsum(block_counts.sum(0))[:-1] / N
    mass_b = _coarse(block_counts) / n_b[:, None]
    mass = _coarse(block_counts.sum(0)) / N
    g = rng.standard_normal((N_BOOT, nb))
    ks = np.max(np.abs(g @ (w * (cdf_b - cdf))), axis=1)
    l1 = np.sum(np.abs(g @ (w * (mass_b - mass))), axis=1)
    return ks, l1


def rescaled_pdfs(scene: SeedPool, frame_lags, d_eff: float, budget: int = DEFAULT_BUDGET, seed: int = 0):
    """One `RescaledLag` per frame lag; ``seed`` fixes the bootstrap (results are reproducible)."""
    ks_ = np.asarray(frame_lags, dtype=np.int64)
    moments = Moments(len(ks_), scene.n_blocks, len(scene.axes))
    for j, blocks, dx in iter_displacements(scene, ks_, budget, label="rescaled pass 1/2"):
        moments.add(j, blocks, dx)
    mean, _, _ = central_moments(moments.pooled())
    n_fine = int(round(2 * U_MAX / FINE))
    edges = np.linspace(-U_MAX, U_MAX, n_fine + 1)
    scales = np.sqrt(2.0 * d_eff * ks_ * scene.frame_dt)
    counts = np.zeros((len(ks_), scene.n_blocks, n_fine + 2), dtype=np.int64)
    beyond3 = np.zeros((len(ks_), scene.n_blocks))
    for j, blocks, dx in iter_displacements(scene, ks_, budget, label="rescaled pass 2/2"):
        u = (dx - mean[j]) / scales[j]
        idx = np.clip(np.floor((u + U_MAX) / FINE).astype(np.int64) + 1, 0, n_fine + 1)
        key = np.broadcast_to(blocks[None, :, None], u.shape) * (n_fine + 2) + idx
        counts[j] += np.bincount(key.ravel(), minlength=scene.n_blocks * (n_fine + 2)).reshape(scene.n_blocks, -1)
        far = (np.abs(u) > 3.0).sum(axis=(0, 2))
        beyond3[j] += np.bincount(blocks, far, minlength=scene.n_blocks)
    cdf_edges = _phi_cdf(edges)
    full_cdf = np.concatenate([[0.0], cdf_edges, [1.0]])
    coarse_mass = _coarse(np.diff(full_cdf))
    rng = np.random.default_rng(seed)
    out = []
    for j, k in enumerate(ks_):
        c = counts[j]
        n_b = c.sum(axis=1).astype(float)
        var, var_se = jackknife(lambda s, a=scales[j] ** 2: central_moments(s)[1].mean() / a, moments.sums[j])
        kurt, kurt_se = jackknife(excess_kurtosis, moments.sums[j], axis=0)
        tail, tail_se = jackknife(lambda s: s[0] / s[1], np.column_stack([beyond3[j], n_b]))
        (ks, l1), (ks_se, l1_se) = jackknife(lambda s: np.array(_distances(s, cdf_edges, coarse_mass)), c.astype(float))
        null_ks, null_l1 = _null(c.astype(float), cdf_edges, coarse_mass, rng)
        ok = bool(np.all(np.isfinite(null_ks)))
        out.append(
            RescaledLag(
                lag=float(k * scene.frame_dt),
                frame_lag=int(k),
                n=int(n_b.sum()),
                d_eff=float(d_eff),
                scale=float(scales[j]),
                drift=np.asarray(mean[j], float),
                edges=edges,
                counts=c,
                variance=float(var),
                variance_se=float(var_se),
                tail3=float(tail),
                tail3_se=float(tail_se),
                ks=float(ks),
                ks_se=float(ks_se),
                ks_null_mean=float(np.mean(null_ks)),
                ks_null_sd=float(np.std(null_ks, ddof=1)) if ok else math.nan,
                ks_null_q99=float(np.quantile(null_ks, 0.99)),
                ks_p=float((1 + np.sum(null_ks >= ks)) / (1 + len(null_ks))) if ok else math.nan,
                l1=float(l1),
                l1_se=float(l1_se),
                l1_null_mean=float(np.mean(null_l1)),
                l1_null_sd=float(np.std(null_l1, ddof=1)) if ok else math.nan,
                l1_p=float((1 + np.sum(null_l1 >= l1)) / (1 + len(null_l1))) if ok else math.nan,
                kurtosis=float(kurt),
                kurtosis_se=float(kurt_se),
            )
        )
    return out
