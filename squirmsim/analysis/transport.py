"""Mean drift per run, D(τ) = ⟨Δx²⟩/(2τ) per direction against lag, and the MSD's slope
between two lags: the tools that tell a diffusive MSD from one that is not.

- `file_drifts`: each file's mean tracer velocity over its frames, (x(T) - x(0)) / T
  averaged over tracers (the maximum-likelihood drift of Brownian motion with drift),
  with a standard error from contiguous groups of that file's tracers.
- `d_of_lag`: ⟨Δx²⟩/(2τ) per direction, x, y, z pooled (= ⟨|Δr|²⟩/(6τ); x, y in a film), with a block
  jackknife error at every lag. Constant where transport is diffusive.
- `msd_slope`: least-squares line ⟨Δx²⟩ = a + 2 D τ over every frame lag in
  [min_lag, max_lag]: the long-time D whatever happened before min_lag (a ballistic start
  only shifts the intercept). Block jackknife error.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .blocks import jackknife
from .msd import MSDResult
from .pool import SeedPool
from .read import AnalysisError


@dataclass
class FileDrift:
    path: str
    velocity: np.ndarray  # (3,) mean tracer velocity over the file's frames
    velocity_se: np.ndarray  # (3,) from groups of the file's tracers (nan with one group)
    n_tracers: int
    duration: float  # time from the first frame to the last used

    def to_dict(self):
        return {
            "file": self.path,
            "velocity": self.velocity.tolist(),
            "velocity_se": self.velocity_se.tolist(),
            "n_tracers": self.n_tracers,
            "duration": self.duration,
        }


def file_drifts(scene: SeedPool, groups: int = 8) -> list[FileDrift]:
    """Each file's mean drift velocity of the species, with its standard error.

    The error is the jackknife over ``groups`` contiguous groups of the file's tracers
    (whatever --errors says: one run's drift has no seed-to-seed spread)."""
    out = []
    for path, traj, frames in zip(scene.paths, scene.trajs, scene.n_frames):
        if frames < 2:
            raise AnalysisError(f"{path}: not enough data for a drift: {frames} frame(s)")
        first = traj.unwrapped(scene.species, slice(0, 1))[0]
        last = traj.unwrapped(scene.species, slice(frames - 1, frames))[0]
        span = (frames - 1) * scene.frame_dt
        v = (last - first) / span  # (N, 3)
        n = len(v)
        g = max(1, min(groups, n))
        ids = (np.arange(n) * g) // n
        per_group = np.column_stack([np.stack([np.bincount(ids, v[:, d], g) for d in range(3)], 1), np.bincount(ids)])
        mean, se = jackknife(lambda s: s[:3] / s[3], per_group)
        out.append(FileDrift(path, np.asarray(mean), np.asarray(se), n, span))
    return out


def d_of_lag(msd: MSDResult):
    """(lags, D(τ) = ⟨Δx²⟩/(2τ), its block jackknife error); nan at lag 0."""
    lags = msd.lags
    scale = 1.0 / (2.0 * lags[1:])
    d, se = jackknife(lambda s: s[1:-1] / s[-1] * scale, msd.block_pooled())
    return lags, np.concatenate([[np.nan], d]), np.concatenate([[np.nan], se])


@dataclass
class SlopeFit:
    d: float  # slope / 2 of <Δx²> per direction against lag
    d_se: float
    intercept: float  # <Δx²> extrapolated to lag 0 (positive after a ballistic start)
    intercept_se: float
    min_lag: float
    max_lag: float
    n_lags: int
    n_blocks: int

    def to_dict(self):
        return dict(self.__dict__)


def _line(t, y):
    tm, ym = t.mean(), y.mean()
    slope = float(np.sum((t - tm) * (y - ym)) / np.sum((t - tm) ** 2))
    return slope, ym - slope * tm


def msd_slope(msd: MSDResult, min_lag: float, max_lag: float) -> SlopeFit:
    """D from the least-squares slope of the pooled MSD over the frame lags in [min_lag, max_lag]."""
    n = len(msd.lags)
    dt = float(msd.lags[1]) if n > 1 else math.nan
    if not (math.isfinite(min_lag) and math.isfinite(max_lag) and 0 <= min_lag < max_lag):
        raise AnalysisError(f"--fit-min-lag {min_lag:g} must be >= 0 and below --fit-max-lag {max_lag:g}")
    i0, i1 = int(math.ceil(min_lag / dt - 1e-6)), int(math.floor(max_lag / dt + 1e-6))
    if i1 > n - 1:
        raise AnalysisError(
            f"--fit-max-lag {max_lag:g} is beyond the longest lag {msd.lags[-1]:g} of the MSD; give a shorter one"
        )
    if i1 - i0 < 1:
        raise AnalysisError(f"the lags {min_lag:g} .. {max_lag:g} hold fewer than 2 frame lags (frame interval {dt:g})")
    idx = np.arange(i0, i1 + 1)
    t = msd.lags[idx]

    def estimate(s):
        slope, icpt = _line(t, s[:-1][idx] / s[-1])
        return np.array([slope / 2.0, icpt])

    per_block = msd.block_pooled()
    (d, icpt), (d_se, icpt_se) = jackknife(estimate, per_block)
    return SlopeFit(
        d=float(d),
        d_se=float(d_se),
        intercept=float(icpt),
        intercept_se=float(icpt_se),
        min_lag=float(t[0]),
        max_lag=float(t[-1]),
        n_lags=len(idx),
        n_blocks=len(per_block),
    )
