"""Displacement PDFs P(Δx, Δt): x, y, z (x, y in a film) and all time origins pooled.

Each direction is centred on its mean displacement before pooling (a drift along one
axis, e.g. settling, would otherwise smear the pooled PDF into three peaks); the drift
removed is kept (`LagPDF.drift`) and shown beside the figures.

Two streaming passes: the first finds each lag's spread and range (power sums),
the second fills histograms whose bins are fixed from it: linear bins over the
full range (the PDF) and log-spaced bins of |Δx| (the tails). Counts are kept
per tracer block so that the tail fits get jackknife errors.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .displacements import DEFAULT_BUDGET, Bins, Histograms, Moments, central_moments, iter_displacements
from .pool import SeedPool


@dataclass
class LagPDF:
    lag: float  # time lag
    frame_lag: int
    n: int  # number of displacements (all pooled)
    mean: float
    std: float  # pooled over directions, each centred on its mean
    bins: Bins  # linear bins
    counts: np.ndarray  # (blocks, bins)
    tail_bins: Bins  # log-spaced bins of |Δx|
    tail_counts: np.ndarray  # (blocks, bins)
    block_n: np.ndarray  # displacements per block
    drift: np.ndarray = None  # (3,) mean displacement per direction, removed before binning

    @property
    def pooled_counts(self) -> np.ndarray:
        return self.counts.sum(axis=0)

    @property
    def density(self) -> np.ndarray:
        """Density-normalised by all displacements (none fall outside the range)."""
        return self.pooled_counts / (self.n * self.bins.widths)

    @property
    def density_err(self) -> np.ndarray:
        """Poisson error of each bin (correlations between origins not included)."""
        return np.sqrt(self.pooled_counts) / (self.n * self.bins.widths)

    def tail_density(self, counts=None, n=None):
        """P(Δx) at |Δx| in the log bins: both signs pooled, so divided by 2."""
        counts = self.tail_counts.sum(axis=0) if counts is None else counts
        n = self.n if n is None else n
        return counts / (2.0 * n * self.tail_bins.widths)

    def rescaled(self, d_eff: float):
        """(Δx / s, P * s) with s = (2 D_eff Δt)^(1/2): unit-variance Gaussian if diffusive."""
        s = math.sqrt(2.0 * d_eff * self.lag)
        return self.bins.centers / s, self.density * s, self.density_err * s

    def standardised(self):
        """(Δx / σ, P σ) with this lag's own standard deviation σ."""
        s = self.std if self.std > 0 else 1.0
        return self.bins.centers / s, self.density * s, self.density_err * s


def displacement_pdfs(
    scene: SeedPool,
    frame_lags,
    bins_per_std: float = 8.0,
    max_bins: int = 4001,
    tail_from: float = 0.3,
    tail_bins_per_decade: int = 10,
    budget: int = DEFAULT_BUDGET,
) -> list[LagPDF]:
    ks = np.asarray(frame_lags, dtype=np.int64)
    moments = Moments(len(ks), scene.n_blocks, len(scene.axes))
    for j, blocks, dx in iter_displacements(scene, ks, budget, label="pdf pass 1/2"):
        moments.add(j, blocks, dx)
    pooled = moments.pooled()
    mean, var, _ = central_moments(pooled)
    std = np.sqrt(var.mean(axis=1))

    lin, log = [], []
    for j in range(len(ks)):
        # Symmetric range just past the largest centred |Δx|, so that none is lost.
        hi = max(moments.absmax[j] + float(np.max(np.abs(mean[j]))), 1e-300) * (1 + 1e-9)
        s = std[j] if std[j] > 0 else hi
        n = int(min(max_bins, max(11, math.ceil(2 * hi * bins_per_std / s))))
        n += 1 - n % 2  # odd: a bin centred on 0
        lin.append(Bins(-hi, hi, n))
        lo = min(tail_from * s, 0.5 * hi)
        decades = math.log10(hi / lo)
        log.append(Bins(lo, hi, max(1, math.ceil(decades * tail_bins_per_decade)), log=True))
    hist, tails = Histograms(lin, scene.n_blocks), Histograms(log, scene.n_blocks)
    for j, blocks, dx in iter_displacements(scene, ks, budget, label="pdf pass 2/2"):
        dx = dx - mean[j]
        hist.add(j, blocks, dx)
        tails.add(j, blocks, dx)

    out = []
    for j, k in enumerate(ks):
        block_n = moments.sums[j, :, :, 0].sum(axis=1)
        out.append(
            LagPDF(
                lag=float(k * scene.frame_dt),
                frame_lag=int(k),
                n=int(round(block_n.sum())),
                mean=float(pooled[j, :, 1].sum() / pooled[j, :, 0].sum()),
                std=float(std[j]),
                bins=lin[j],
                counts=hist.counts[j],
                tail_bins=log[j],
                tail_counts=tails.counts[j],
                block_n=block_n,
                drift=np.asarray(mean[j], dtype=float),
            )
        )
    return out


def gaussian_density(x: np.ndarray, variance: float) -> np.ndarray:
    return np.exp(-0.5 * x**2 / variance) / math.sqrt(2 * math.pi * variance)
