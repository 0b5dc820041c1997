"""Excess kurtosis of Δx against Δt, and the lag where it first falls below a threshold.

Each direction is centred on its own mean (a drift along one axis, e.g. from
polar order, must not read as non-Gaussianity); the directions are then
pooled: kappa = <m4> / <m2>^2 - 3 with <.> the mean over x, y, z (x, y in a film).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .blocks import jackknife
from .displacements import DEFAULT_BUDGET, Moments, central_moments, iter_displacements
from .pool import SeedPool


def default_frame_lags(n_frames: int, n_lags: int = 30, max_fraction: float = 0.5) -> np.ndarray:
    """About n_lags log-spaced frame lags from 1 to max_fraction of the run."""
    kmax = max(1, int(max_fraction * (n_frames - 1)))
    return np.unique(np.round(np.geomspace(1, kmax, n_lags)).astype(np.int64))


def excess_kurtosis(sums: np.ndarray) -> np.ndarray:
    """From power sums (..., 3, 5) per direction to pooled excess kurtosis (...)."""
    _, var, m4 = central_moments(sums)
    return m4.mean(axis=-1) / var.mean(axis=-1) ** 2 - 3.0


@dataclass
class KurtosisResult:
    lags: np.ndarray  # time lags
    frame_lags: np.ndarray
    kurtosis: np.ndarray
    kurtosis_se: np.ndarray
    msd: np.ndarray  # <Δx²> per direction, pooled over x, y, z (x, y in a film)
    n_samples: np.ndarray

    def gaussian_time(self, threshold: float):
        """The first lag after the kurtosis peak at which |kurtosis| < threshold, or None.

        It is defined only once kappa has risen above the threshold (by two standard
        errors at its peak, so that noise does not count) and fallen back: a lag before the
        peak (where kappa is still small because the displacements are still those of the
        short-time Gaussian) is not the approach to Gaussianity.
        """
        return self.gaussian_time_and_status(threshold)[0]

    def gaussian_time_and_status(self, threshold: float):
        """(time or None, status): "reached", "never non-Gaussian" (|kappa| below the
        threshold at every lag), "not reached" (still above at the longest lag) or
        "no data" (no finite kappa)."""
        k = np.asarray(self.kurtosis, dtype=float)
        ok = np.isfinite(k)
        if not ok.any():
            return None, "no data"
        peak = int(np.nanargmax(np.where(ok, k, -np.inf)))
        se = float(self.kurtosis_se[peak]) if np.isfinite(self.kurtosis_se[peak]) else 0.0
        if k[peak] - 2.0 * se < threshold:  # risen: above the threshold by 2 standard errors
            return None, "never non-Gaussian"
        after = np.nonzero(ok[peak:] & (np.abs(k[peak:]) < threshold))[0]
        if not after.size:
            return None, "not reached"
        return float(self.lags[peak + after[0]]), "reached"


def peak_text(res: KurtosisResult, threshold: float, time_unit: str = "") -> str:
    """Why there is no Gaussianity time when kappa never rose significantly, in words."""
    k = np.where(np.isfinite(res.kurtosis), res.kurtosis, -np.inf)
    i = int(np.argmax(k))
    se = res.kurtosis_se[i]
    pm = f" ± {se:.2g}" if np.isfinite(se) else " (no error estimate)"
    return (
        f"kappa's peak, {res.kurtosis[i]:.3g}{pm} at Δt = {res.lags[i]:.3g}"
        f"{' ' + time_unit if time_unit else ''}, is not 2 standard errors above {threshold:g}: "
        f"no Gaussianity time"
    )


def kurtosis_vs_lag(scene: SeedPool, frame_lags, budget: int = DEFAULT_BUDGET) -> KurtosisResult:
    ks = np.asarray(frame_lags, dtype=np.int64)
    moments = Moments(len(ks), scene.n_blocks, len(scene.axes))
    for j, blocks, dx in iter_displacements(scene, ks, budget, label="kurtosis"):
        moments.add(j, blocks, dx)
    kurt, se = jackknife(excess_kurtosis, moments.sums, axis=1)
    pooled = moments.pooled()
    return KurtosisResult(
        lags=ks * scene.frame_dt,
        frame_lags=ks,
        kurtosis=kurt,
        kurtosis_se=se,
        msd=pooled[:, :, 2].sum(axis=1) / pooled[:, :, 0].sum(axis=1),
        n_samples=pooled[:, :, 0].sum(axis=1),
    )
