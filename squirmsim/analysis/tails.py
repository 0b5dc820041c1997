"""Tails of the displacement PDF: a power-law exponent, and Leptos et al.'s mixture.

* Power law: P(Δx) ~ |Δx|^-nu beyond `from_std` standard deviations, fitted by
  weighted least squares of log P against log |Δx| on log-spaced bins (weights =
  counts, the Poisson variance of log counts being 1/count). Log bins keep the
  slope unbiased for a pure power law.
* Mixture (Leptos et al. 2009): P = (1-f) N(0, sigma²) + f Laplace(lambda),
  i.e. (1-f)/sqrt(2 pi sigma²) exp(-x²/2sigma²) + f/(2 lambda) exp(-|x|/lambda),
  by maximum likelihood on the binned displacements: each bin's probability is
  the exact integral of the model over the bin, so binning loses a little
  information but adds no bias.

Both report two standard errors: from the fit (Poisson / Fisher information,
which assumes independent displacements) and the delete-one-block jackknife over
tracer blocks (which does not: overlapping time origins are correlated).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from .blocks import jackknife
from .optimize import hessian, nelder_mead, weighted_linear_fit
from .pdf import LagPDF


def _erfc(x: np.ndarray) -> np.ndarray:
    return np.fromiter(map(math.erfc, np.ravel(x).tolist()), float, np.size(x)).reshape(np.shape(x))


# --------------------------------------------------------------------------- power law
@dataclass
class PowerLawFit:
    exponent: float  # nu in P ~ |Δx|^-nu
    se_fit: float
    se_jackknife: float
    prefactor: float  # P = prefactor * |Δx|^-nu
    x_from: float
    x_to: float
    n_bins: int
    n_tail: int  # displacements in the fitted bins

    def to_dict(self):
        return asdict(self)


def _power_law_coef(density, centers, counts):
    with np.errstate(divide="ignore"):
        y = np.log(density)
    coef, cov = weighted_linear_fit(np.log(centers), y, counts.astype(float))
    return coef, cov


def tail_fit_problem(pdf: LagPDF, from_std: float = 3.0, min_count: int = 10) -> str:
    """Why `fit_power_law_tail` found no exponent, in words."""
    bins = pdf.tail_bins
    pooled = pdf.tail_counts.sum(axis=0)
    beyond = bins.edges[:-1] >= from_std * pdf.std * (1 - 1e-12)
    n = int((beyond & (pooled >= min_count)).sum())
    return (
        f"no power-law fit: {n} bin{'s' if n != 1 else ''} beyond {from_std:g} std hold "
        f">= {min_count} displacements ({int(pooled[beyond].sum())} in all); 3 bins needed"
    )


def fit_power_law_tail(pdf: LagPDF, from_std: float = 3.0, min_count: int = 10) -> PowerLawFit | None:
    """None when fewer than 3 bins beyond `from_std` std hold `min_count` displacements."""
    bins = pdf.tail_bins
    pooled = pdf.tail_counts.sum(axis=0)
    use = (bins.edges[:-1] >= from_std * pdf.std * (1 - 1e-12)) & (pooled >= min_count)
    if use.sum() < 3:
        return None
    centers = bins.centers[use]

    def estimate(sums):
        counts, n = sums[:-1], sums[-1]
        density = counts / (2.0 * n * bins.widths[use])
        if np.any(counts <= 0):
            return math.nan
        coef, _ = _power_law_coef(density, centers, counts)
        return -coef[1]

    per_block = np.column_stack([pdf.tail_counts[:, use], pdf.block_n])
    coef, cov = _power_law_coef(pdf.tail_density()[use], centers, pooled[use])
    _, se_jk = jackknife(estimate, per_block)
    return PowerLawFit(
        exponent=float(-coef[1]),
        se_fit=float(math.sqrt(cov[1, 1])),
        se_jackknife=float(se_jk),
        prefactor=float(math.exp(coef[0])),
        x_from=float(bins.edges[:-1][use][0]),
        x_to=float(bins.edges[1:][use][-1]),
        n_bins=int(use.sum()),
        n_tail=int(pooled[use].sum()),
    )


# --------------------------------------------------------------------------- mixture
@dataclass
class MixtureFit:
    f: float
    sigma: float
    lam: float
    se_fit: tuple  # (f, sigma, lambda)
    se_jackknife: tuple
    nll: float
    n: int

    def to_dict(self):
        d = asdict(self)
        d["se_fit"], d["se_jackknife"] = list(self.se_fit), list(self.se_jackknife)
        return d


def mixture_density(x, f, sigma, lam):
    x = np.asarray(x, dtype=float)
    return (1 - f) * np.exp(-0.5 * (x / sigma) ** 2) / math.sqrt(2 * math.pi * sigma**2) + f * np.exp(
        -np.abs(x) / lam
    ) / (2 * lam)


def _upper_tail(x, f, sigma, lam):
    """P(X > x) for x >= 0, without cancellation (erfc keeps relative precision)."""
    return (1 - f) * 0.5 * _erfc(x / (sigma * math.sqrt(2))) + f * 0.5 * np.exp(-x / lam)


def mixture_bin_probabilities(lo, hi, f, sigma, lam):
    """Exact probability of each bin [lo, hi) under the mixture."""
    q_lo = _upper_tail(np.abs(lo), f, sigma, lam)
    q_hi = _upper_tail(np.abs(hi), f, sigma, lam)
    return np.where(lo >= 0, q_lo - q_hi, np.where(hi <= 0, q_hi - q_lo, 1.0 - q_lo - q_hi))


def _unpack(theta):
    return 1.0 / (1.0 + math.exp(-theta[0])), math.exp(theta[1]), math.exp(theta[2])


def _nll_function(edges, counts):
    """Multinomial negative log-likelihood; empty bins contribute nothing, so drop them."""
    occupied = counts > 0
    lo, hi, n = edges[:-1][occupied], edges[1:][occupied], counts[occupied]

    def nll(theta):
        p = mixture_bin_probabilities(lo, hi, *_unpack(theta))
        return -float(np.sum(n * np.log(np.maximum(p, 1e-300))))

    return nll


def _fit_counts(edges, counts, starts):
    nll = _nll_function(edges, counts)
    best = None
    for theta0 in starts:
        theta, value = nelder_mead(nll, theta0, step=0.3)
        if best is None or value < best[1]:
            best = (theta, value)
    return best


def _start_points(edges, counts):
    """Core width from the interquartile range, tails a few widths wide."""
    centers = 0.5 * (edges[:-1] + edges[1:])
    cdf = np.cumsum(counts) / counts.sum()
    q1, q3 = np.interp([0.25, 0.75], cdf, centers)
    sigma0 = max((q3 - q1) / 1.349, 1e-12 * (edges[-1] - edges[0]))
    return [
        np.array([math.log(f0 / (1 - f0)), math.log(sigma0), math.log(m * sigma0)])
        for f0 in (0.02, 0.2)
        for m in (1.5, 4.0)
    ]


def fit_mixture(pdf: LagPDF) -> MixtureFit:
    edges, per_block = pdf.bins.edges, pdf.counts.astype(float)
    counts = per_block.sum(axis=0)
    theta, value = _fit_counts(edges, counts, _start_points(edges, counts))
    f, sigma, lam = _unpack(theta)

    # Fisher information in the unconstrained parameters, mapped back (delta method).
    se_fit = (math.nan,) * 3
    try:
        cov = np.linalg.inv(hessian(_nll_function(edges, counts), theta))
        jac = np.diag([f * (1 - f), sigma, lam])
        var = np.diag(jac @ cov @ jac.T)
        if np.all(var > 0):
            se_fit = tuple(float(v) for v in np.sqrt(var))
    except np.linalg.LinAlgError:
        pass

    def estimate(c):  # leave-one-block-out refit, started from the full fit
        t, _ = _fit_counts(edges, c, [theta])
        return np.array(_unpack(t))

    _, se_jk = jackknife(estimate, per_block)
    return MixtureFit(
        f=f,
        sigma=sigma,
        lam=lam,
        se_fit=se_fit,
        se_jackknife=tuple(float(s) for s in se_jk),
        nll=value,
        n=int(counts.sum()),
    )
