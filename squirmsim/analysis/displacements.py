"""Streaming over displacements x(t + k) - x(t): every particle, time origin and lag.

Frames are read in windows of `chunk + max lag` frames (h5py slicing), so a long
trajectory is never loaded at once. When a window of all particles would exceed
the memory budget, particles are processed in batches too. Accumulators below
reduce each tile into per-block sums, so memory stays bounded.
"""

from __future__ import annotations

import math

import numpy as np

from .pool import SeedPool
from .progress import Progress

DEFAULT_BUDGET = 2**22  # float64 values per window (32 MiB; peak use is ~3x: differences, powers)


def _tiles(n_frames: int, n_particles: int, kmin: int, kmax: int, budget: int):
    """(particle batch size, origins per window) under the memory budget."""
    batch = n_particles
    chunk = budget // (3 * batch) - kmax
    if chunk < max(kmax, 1):  # too many particles for a window of 2 kmax frames
        chunk = max(kmax, 1)
        batch = max(1, budget // (3 * 2 * chunk))
    chunk = max(1, min(chunk, n_frames - kmin))
    return batch, chunk


def iter_displacements(scene: SeedPool, frame_lags, budget: int = DEFAULT_BUDGET, label: str = "displacements"):
    """Yield (lag index, block ids (b,), dx (origins, b, d)) covering all data once; d runs
    over the pooled directions (`SeedPool.axes`: x, y, z, or x, y in a film)."""
    ks = [int(k) for k in frame_lags]
    axes = None if tuple(scene.axes) == (0, 1, 2) else list(scene.axes)
    kmin, kmax = min(ks), max(ks)
    plans = []
    for n_frames, count in zip(scene.n_frames, scene.counts):
        batch, chunk = _tiles(n_frames, count, kmin, kmax, budget)
        plans.append((batch, chunk))
    total = sum(
        math.ceil(c / b) * math.ceil((t - kmin) / ch) for (b, ch), t, c in zip(plans, scene.n_frames, scene.counts)
    )
    with Progress(label, total) as progress:
        for fi, traj in enumerate(scene.trajs):
            n_frames, count = scene.n_frames[fi], scene.counts[fi]
            batch, chunk = plans[fi]
            for p0 in range(0, count, batch):
                parts = slice(p0, min(p0 + batch, count))
                blocks = scene.block_ids[fi][parts]
                for s in range(0, n_frames - kmin, chunk):
                    window = traj.unwrapped(scene.species, slice(s, min(s + chunk + kmax, n_frames)), parts)
                    if axes is not None:
                        window = window[..., axes]
                    for j, k in enumerate(ks):
                        n = min(chunk, n_frames - k - s)  # origins s .. s+n-1
                        if n > 0:
                            yield j, blocks, window[k : k + n] - window[:n]
                    progress.advance()


class Moments:
    """Power sums of dx per (lag, block, direction): S_p = sum dx^p, p = 0..4, and max |dx|;
    `n_dirs` pooled directions (`SeedPool.axes`)."""

    def __init__(self, n_lags: int, n_blocks: int, n_dirs: int = 3):
        self.sums = np.zeros((n_lags, n_blocks, n_dirs, 5))
        self.absmax = np.zeros(n_lags)
        self.n_blocks = n_blocks

    def add(self, j: int, blocks: np.ndarray, dx: np.ndarray):
        power = np.ones_like(dx)
        for p in range(5):
            per_particle = power.sum(axis=0)  # (b, d)
            for d in range(per_particle.shape[1]):
                self.sums[j, :, d, p] += np.bincount(blocks, per_particle[:, d], minlength=self.n_blocks)
            power = power * dx
        self.absmax[j] = max(self.absmax[j], float(np.max(np.abs(dx))) if dx.size else 0.0)

    def pooled(self, sums=None) -> np.ndarray:
        """Sums over blocks: (n_lags, n_dirs, 5)."""
        return (self.sums if sums is None else sums).sum(axis=1)


def central_moments(s: np.ndarray):
    """Per direction mean, variance and 4th central moment from power sums (..., 5)."""
    n = s[..., 0]
    m1, r2, r3, r4 = (s[..., p] / n for p in range(1, 5))
    var = r2 - m1**2
    m4 = r4 - 4 * m1 * r3 + 6 * m1**2 * r2 - 3 * m1**4
    return m1, var, m4


class Bins:
    """Uniform bins in x (linear) or in log|x| (log, for tails); index -1 = outside."""

    def __init__(self, lo: float, hi: float, n: int, log: bool = False):
        self.log, self.n = log, int(n)
        self.edges = np.geomspace(lo, hi, n + 1) if log else np.linspace(lo, hi, n + 1)
        self._lo = math.log(lo) if log else lo
        self._w = ((math.log(hi) if log else hi) - self._lo) / n

    def index(self, x: np.ndarray) -> np.ndarray:
        if self.log:
            with np.errstate(divide="ignore"):
                u = np.log(np.abs(x))
        else:
            u = x
        f = (u - self._lo) / self._w
        idx = np.floor(f).astype(np.int64)
        # Values on the upper edge belong to the last bin; anything else outside is dropped.
        idx[(idx == self.n) & (f <= self.n + 1e-9)] = self.n - 1
        idx[(idx < 0) | (idx >= self.n)] = -1
        return idx

    @property
    def centers(self) -> np.ndarray:
        e = self.edges
        return np.sqrt(e[:-1] * e[1:]) if self.log else 0.5 * (e[:-1] + e[1:])

    @property
    def widths(self) -> np.ndarray:
        return np.diff(self.edges)


class Histograms:
    """Counts per (lag, block, bin), each lag with its own bins."""

    def __init__(self, bins: list[Bins], n_blocks: int):
        self.bins = bins
        self.n_blocks = n_blocks
        self.counts = [np.zeros((n_blocks, b.n), dtype=np.int64) for b in bins]

    def add(self, j: int, blocks: np.ndarray, dx: np.ndarray):
        b = self.bins[j]
        idx = b.index(dx)
        key = np.broadcast_to(blocks[None, :, None], dx.shape) * b.n + idx
        key = key[idx >= 0]
        self.counts[j] += np.bincount(key, minlength=self.n_blocks * b.n).reshape(self.n_blocks, b.n)
