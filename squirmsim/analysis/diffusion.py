"""Effective diffusivity from the MSD: <Δx²> = 2 D_eff Δt [1 - exp(-Δt/tau)] (Wu & Libchaber).

Ballistic 2 (D_eff/tau) Δt² at short lags, diffusive 2 D_eff Δt at long lags. For
a fixed tau the model is linear in D_eff, so D_eff is solved in closed form and
only log tau is searched (grid, then golden section). Residuals are relative
(weights 1/MSD²) on log-spaced lags, so that every decade of lags counts alike.
Standard errors: delete-one-block jackknife over independent tracer blocks.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from .blocks import jackknife
from .msd import MSDResult
from .optimize import golden_min


def langevin_msd(t, d_eff, tau):
    t = np.asarray(t, dtype=float)
    if tau <= 0:
        return 2.0 * d_eff * t
    return 2.0 * d_eff * t * -np.expm1(-t / tau)


def _profile(t, y, w, tau):
    g = 2.0 * t * -np.expm1(-t / tau)
    d = float(np.sum(w * y * g) / np.sum(w * g * g))
    return d, float(np.sum(w * (y - d * g) ** 2))


def fit_langevin(t: np.ndarray, y: np.ndarray):
    """(D_eff, tau, tau_at_bound) fitted to MSD values y at lags t > 0."""
    t, y = np.asarray(t, float), np.asarray(y, float)
    ok = (t > 0) & (y > 0)
    t, y = t[ok], y[ok]
    if len(t) < 2:
        return math.nan, math.nan, True
    w = 1.0 / y**2
    lo, hi = math.log(t[0]) - 8.0, math.log(t[-1]) + 8.0
    grid = np.linspace(lo, hi, 161)
    cost = np.array([_profile(t, y, w, math.exp(u))[1] for u in grid])
    i = int(np.argmin(cost))
    a, b = grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]
    u = golden_min(lambda u: _profile(t, y, w, math.exp(u))[1], a, b)
    tau = math.exp(u)
    d, _ = _profile(t, y, w, tau)
    # At the lower bound the data are diffusive at all lags (tau below the first lag);
    # at the upper bound they are ballistic (D_eff and tau not separately determined).
    return d, tau, bool(i == 0 or i == len(grid) - 1)


def fit_lag_indices(n_lags: int, max_index: int | None = None, n_points: int = 60) -> np.ndarray:
    """Log-spaced lag indices 1 .. max_index."""
    top = n_lags - 1 if max_index is None else min(max_index, n_lags - 1)
    return np.unique(np.round(np.geomspace(1, max(top, 1), n_points)).astype(np.int64))


@dataclass
class DiffusionFit:
    d_eff: float
    d_eff_se: float
    tau: float
    tau_se: float
    tau_at_bound: bool
    fit_max_lag: float
    n_blocks: int
    tau_bound: str | None = None  # "upper": ballistic over the fitted lags; "lower": diffusive at all

    def to_dict(self):
        return asdict(self)

    @property
    def finite(self) -> bool:
        return math.isfinite(self.d_eff) and math.isfinite(self.tau)

    def problems(self, slope_at_fit_end: float | None = None) -> list[str]:
        """Why D_eff should not be trusted (empty when it can be)."""
        out = []
        if self.tau_bound == "upper":
            out.append(
                "the MSD is ballistic over all fitted lags (tau at its search bound): "
                "D_eff and tau are not determined; a longer run is needed"
            )
        elif slope_at_fit_end is not None and math.isfinite(slope_at_fit_end) and slope_at_fit_end > 1.5:
            out.append(
                f"the MSD is not yet diffusive at the longest fitted lag (local slope "
                f"{slope_at_fit_end:.2f}; 1 is diffusive): D_eff is not determined"
            )
        if not math.isfinite(self.d_eff_se):
            out.append(
                f"no standard error for D_eff ({self.n_blocks} tracer block"
                f"{'s' if self.n_blocks != 1 else ''}; errors need 2 or more)"
            )
        elif self.d_eff > 0 and self.d_eff_se > 0.5 * self.d_eff:
            out.append(f"D_eff is uncertain: standard error {100 * self.d_eff_se / self.d_eff:.0f} % of it")
        return out


def fit_msd(msd: MSDResult, max_lag: float | None = None) -> DiffusionFit:
    """Fit the pooled MSD up to max_lag (default: a quarter of the lags available)."""
    n = len(msd.lags)
    dt = msd.lags[1] if n > 1 else math.nan
    top = max(1, (n - 1) // 4) if max_lag is None else int(round(max_lag / dt))
    idx = fit_lag_indices(n, top)
    t = msd.lags[idx]

    def estimate(s):
        d, tau, _ = fit_langevin(t, s[idx] / s[-1])
        return np.array([d, tau])

    per_block = msd.block_pooled()
    (d, tau), (d_se, tau_se) = jackknife(estimate, per_block)
    _, tau_full, at_bound = fit_langevin(t, msd.pooled[idx])
    bound = None
    if at_bound and len(t):
        bound = "upper" if tau_full > t[-1] else "lower"
    return DiffusionFit(
        d_eff=float(d),
        d_eff_se=float(d_se),
        tau=float(tau),
        tau_se=float(tau_se),
        tau_at_bound=at_bound,
        fit_max_lag=float(t[-1]) if len(t) else math.nan,
        n_blocks=len(per_block),
        tau_bound=bound,
    )
