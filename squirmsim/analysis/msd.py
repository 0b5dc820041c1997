"""Mean-squared displacement by the FFT algorithm (Calandrini et al., nMoldyn).

For one series x_0 .. x_{T-1}, averaged over all T - m origins,

    MSD(m) = S1(m) - 2 S2(m),
    S1(m)  = [sum_{i<T-m} x_i² + sum_{i>=m} x_i²] / (T - m)     (cumulative sums)
    S2(m)  = sum_{i<T-m} x_i x_{i+m} / (T - m)                   (autocorrelation by FFT)

O(T log T) instead of O(T²). It needs each particle's whole series, so the file
is read in batches of particles (all frames of a few particles at a time).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .displacements import DEFAULT_BUDGET
from .pool import SeedPool, add_by_block
from .progress import Progress


def msd_fft(x: np.ndarray) -> np.ndarray:
    """Origin-averaged MSD of each series along axis 0: (T, ...) -> (T, ...)."""
    x = np.asarray(x, dtype=np.float64)
    T = x.shape[0]
    # MSD is shift invariant; centring avoids round-off from large unwrapped coordinates.
    x = x - x.mean(axis=0)
    n = 1 << int(2 * T - 1).bit_length()  # zero padding: linear, not circular, correlation
    spec = np.fft.rfft(x, n=n, axis=0)
    acf = np.fft.irfft(spec * spec.conj(), n=n, axis=0)[:T]
    norm = (T - np.arange(T)).reshape((T,) + (1,) * (x.ndim - 1))
    sq = x * x
    cs = np.concatenate([np.zeros((1,) + x.shape[1:]), np.cumsum(sq, axis=0)])
    m = np.arange(T)
    s1 = cs[T - m] + (cs[T] - cs[m])
    out = (s1 - 2.0 * acf) / norm
    out[0] = 0.0
    return np.maximum(out, 0.0)  # round-off can leave -1e-16 at tiny lags


@dataclass
class MSDResult:
    lags: np.ndarray  # (K,) time lags, K = max frame lag + 1 (lag 0 included)
    block_sums: np.ndarray  # (blocks, K, 3): sum over particles of each one's MSD
    block_counts: np.ndarray  # (blocks,) particles per block
    axes: tuple = (0, 1, 2)  # the directions pooled: x, y in a film (read.diffusion_axes)

    @property
    def per_direction(self) -> np.ndarray:
        """(K, 3) MSD along x, y, z, averaged over particles."""
        return self.block_sums.sum(axis=0) / self.block_counts.sum()

    @property
    def pooled(self) -> np.ndarray:
        """(K,) <Δx²> per direction, averaged over the pooled directions (`axes`)."""
        return self.per_direction[:, list(self.axes)].mean(axis=1)

    def truncated(self, max_frame_lag: int) -> MSDResult:
        k = max_frame_lag + 1
        return MSDResult(self.lags[:k], self.block_sums[:, :k], self.block_counts, self.axes)

    def block_pooled(self) -> np.ndarray:
        """(blocks, K+1): per-block additive data [sum of pooled MSD, count] for the jackknife."""
        return np.column_stack([self.block_sums[:, :, list(self.axes)].mean(axis=2), self.block_counts])


def scene_msd(
    scene: SeedPool, max_frame_lag: int | None = None, budget: int = DEFAULT_BUDGET, drifts=None
) -> MSDResult:
    """MSD of every particle of every file, summed per block; lags up to max_frame_lag.
    ``drifts``: one (3,) velocity per file, removed from its positions first (x - v t)."""
    kmax = scene.min_frames - 1 if max_frame_lag is None else min(int(max_frame_lag), scene.min_frames - 1)
    sums = np.zeros((scene.n_blocks, kmax + 1, 3))
    counts = np.zeros(scene.n_blocks)
    total = sum(scene.counts)
    with Progress(f"msd {scene.species}", total) as progress:
        for fi, traj in enumerate(scene.trajs):
            T, N = scene.n_frames[fi], scene.counts[fi]
            batch = max(1, budget // (3 * 4 * T))  # FFT work arrays are ~4x the series
            for p0 in range(0, N, batch):
                parts = slice(p0, min(p0 + batch, N))
                x = traj.unwrapped(scene.species, slice(None), parts)  # (T, b, 3)
                if drifts is not None:
                    x = x - (np.arange(T) * scene.frame_dt)[:, None, None] * np.asarray(drifts[fi], float)
                m = msd_fft(x)[: kmax + 1]  # (K, b, 3)
                add_by_block(sums, counts, m, scene.block_ids[fi][parts])
                progress.advance(parts.stop - parts.start)
    return MSDResult(lags=np.arange(kmax + 1) * scene.frame_dt, block_sums=sums, block_counts=counts, axes=scene.axes)


def local_slope(lags: np.ndarray, msd: np.ndarray) -> np.ndarray:
    """d log MSD / d log Δt (second-order differences on the log-log curve; nan at lag 0)."""
    out = np.full(len(lags), np.nan)
    ok = (lags > 0) & (msd > 0)
    if ok.sum() >= 2:
        out[ok] = np.gradient(np.log(msd[ok]), np.log(lags[ok]))
    return out


def mean_drift(scene: SeedPool) -> np.ndarray:
    """(3,) mean velocity of the species over the run (first to last frame), pooled over files."""
    total, n = np.zeros(3), 0
    for traj, frames in zip(scene.trajs, scene.n_frames):
        if frames < 2:
            continue
        first = traj.unwrapped(scene.species, slice(0, 1))[0]
        last = traj.unwrapped(scene.species, slice(frames - 1, frames))[0]
        total += (last - first).sum(axis=0) / ((frames - 1) * scene.frame_dt)
        n += len(first)
    return total / max(n, 1)


def msd_problems(scene: SeedPool, full, fit, drift_removed: bool = False) -> list[str]:
    """Why the fit's D_eff should not be trusted, in words (empty when it can be).
    ``drift_removed``: each file's mean drift was taken out of the MSD (no drift check)."""
    slope = local_slope(full.lags, full.pooled)
    k = int(round(fit.fit_max_lag / scene.frame_dt))
    out = fit.problems(float(slope[k]) if 0 < k < len(slope) else None)
    v = mean_drift(scene)
    T = fit.fit_max_lag
    along = v[list(full.axes)]  # the drift's share of the pooled MSD: (v T)² over the pooled directions
    drift_share = float(along @ along) * T**2 / len(along)
    if not drift_removed and 0 < k < len(full.pooled) and drift_share > 0.5 * full.pooled[k]:
        u = scene.units.of("velocity")
        out.append(
            f"a mean drift ({', '.join(f'{x:.3g}' for x in v)}){' ' + u if u else ''} makes most "
            f"of the MSD: D_eff is not a diffusivity here"
        )
    return out
