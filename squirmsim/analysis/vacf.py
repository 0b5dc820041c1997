"""Tracer velocity autocorrelation C(τ) = ⟨v(t)·v(t+τ)⟩ and its running integral.

Velocities are frame-to-frame: v_i = (x_{i+1} - x_i) / Δ, Δ the frame interval, so a
trajectory of T frames has T - 1 of them. For each particle C(m) is averaged over its
T - 1 - m origins (by FFT, as the MSD), then over particles: summed per tracer block,
so that errors come from the blocks (delete-one-block jackknife), as for the MSD.

Discrete Green–Kubo, exact for frame-sampled data: with Δx_i = v_i Δ,

    ⟨|x_n - x_0|²⟩ = Σ_{i,j<n} ⟨Δx_i·Δx_j⟩ = Δ² [n C(0) + 2 Σ_{m=1}^{n-1} (n - m) C(m)]

(`green_kubo_msd`; the second form needs stationarity), and its central difference is
the trapezoid integral of C:

    D(τ_n) = (1/3) ∫₀^{τ_n} C dτ (trapezoid) = [MSD3(n+1) - MSD3(n-1)] / (12 Δ),

MSD3 = ⟨|Δr|²⟩, i.e. D(τ) is the MSD's local d⟨|Δr|²⟩/(6 dτ) (`running_integral`).
With the origin-averaged estimators here the first identity holds to round-off at the
longest lag (one origin: n = T - 1), and within errors at the others. In a film the dot
product and the 1/3 run over the plane's two directions (`SeedPool.axes`: 1/2, and the
MSD's local D is d⟨|Δr∥|²⟩/(4 dτ)), as the MSD pools them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .blocks import jackknife
from .displacements import DEFAULT_BUDGET
from .pool import SeedPool, add_by_block
from .progress import Progress


def vacf_fft(v: np.ndarray) -> np.ndarray:
    """Origin-averaged autocorrelation of each series along axis 0: (T, ...) -> (T, ...),
    out[m] = Σ_{i<T-m} v_i v_{i+m} / (T - m), per component (not centred)."""
    v = np.asarray(v, dtype=np.float64)
    T = v.shape[0]
    n = 1 << int(2 * T - 1).bit_length()  # zero padding: linear, not circular, correlation
    spec = np.fft.rfft(v, n=n, axis=0)
    acf = np.fft.irfft(spec * spec.conj(), n=n, axis=0)[:T]
    norm = (T - np.arange(T)).reshape((T,) + (1,) * (v.ndim - 1))
    return acf / norm


def green_kubo_msd(c: np.ndarray, frame_dt: float) -> np.ndarray:
    """⟨|Δr|²⟩ at frame lags n = 0 .. len(c) from C(m) = ⟨v_0·v_m⟩ (m = 0 .. len(c) - 1):
    Δ² [n C(0) + 2 Σ_{m=1}^{n-1} (n - m) C(m)]."""
    c = np.asarray(c, dtype=float)
    n = np.arange(len(c) + 1)
    # Σ_{m=1}^{n-1} (n - m) C(m) = Σ_{k=1}^{n-1} Σ_{m=1}^{k} C(m)
    inner = np.concatenate([[0.0, 0.0], np.cumsum(np.cumsum(c[1:]))])[: len(n)]
    return frame_dt**2 * (n * c[0] + 2.0 * inner)


def running_integral(c: np.ndarray, frame_dt: float, dims: int = 3) -> np.ndarray:
    """D(τ_n) = (1/dims) ∫₀^{τ_n} C (trapezoid), n = 0 .. len(c) - 1; C summed over dims directions."""
    c = np.asarray(c, dtype=float)
    cs = np.concatenate([[0.0], np.cumsum(c)])  # cs[n] = Σ_{m<n} C(m)
    n = np.arange(len(c))
    return frame_dt / dims * (cs[n + 1] - 0.5 * c[0] - 0.5 * c[n])


@dataclass
class VACFResult:
    lags: np.ndarray  # (K,) time lags m Δ, m = 0 .. K - 1
    frame_dt: float
    block_sums: np.ndarray  # (blocks, K, 3): per block, sum over particles of <v_d(t) v_d(t+m)>
    block_counts: np.ndarray  # (blocks,)
    axes: tuple = (0, 1, 2)  # the directions of the dot product: x, y in a film (read.diffusion_axes)

    @property
    def per_direction(self) -> np.ndarray:
        """(K, 3) ⟨v_d(t) v_d(t+τ)⟩ for d = x, y, z."""
        return self.block_sums.sum(axis=0) / self.block_counts.sum()

    def _per_block(self) -> np.ndarray:
        return np.column_stack([self.block_sums[:, :, list(self.axes)].sum(axis=2), self.block_counts])

    def c(self):
        """(C(τ) = ⟨v(t)·v(t+τ)⟩ over the pooled directions, jackknife error)."""
        c, se = jackknife(lambda s: s[:-1] / s[-1], self._per_block())
        return np.asarray(c), np.asarray(se)

    def d_running(self):
        """(D(τ) = (1/d) ∫₀^τ C over the d pooled directions, jackknife error)."""
        dims = len(self.axes)
        d, se = jackknife(lambda s: running_integral(s[:-1] / s[-1], self.frame_dt, dims), self._per_block())
        return np.asarray(d), np.asarray(se)

    def normalised(self):
        """(C(τ)/C(0), jackknife error)."""
        r, se = jackknife(lambda s: s[:-1] / s[0], self._per_block())
        return np.asarray(r), np.asarray(se)


def scene_vacf(
    scene: SeedPool, max_frame_lag: int | None = None, budget: int = DEFAULT_BUDGET, drifts=None
) -> VACFResult:
    """C(m) for m = 0 .. max_frame_lag (default: all, T - 2) of every particle of every file,
    summed per block. ``drifts``: one (3,) velocity per file subtracted from its velocities."""
    n_vel = scene.min_frames - 1
    if n_vel < 1:
        from .read import AnalysisError

        raise AnalysisError(f"not enough data for a velocity autocorrelation: {scene.min_frames} frame(s)")
    kmax = n_vel - 1 if max_frame_lag is None else min(int(max_frame_lag), n_vel - 1)
    sums = np.zeros((scene.n_blocks, kmax + 1, 3))
    counts = np.zeros(scene.n_blocks)
    with Progress(f"vacf {scene.species}", sum(scene.counts)) as progress:
        for fi, traj in enumerate(scene.trajs):
            T, N = scene.n_frames[fi], scene.counts[fi]
            batch = max(1, budget // (3 * 4 * T))
            for p0 in range(0, N, batch):
                parts = slice(p0, min(p0 + batch, N))
                x = traj.unwrapped(scene.species, slice(None), parts)  # (T, b, 3)
                v = np.diff(x, axis=0) / scene.frame_dt
                if drifts is not None:
                    v = v - np.asarray(drifts[fi], float)
                c = vacf_fft(v)[: kmax + 1]
                add_by_block(sums, counts, c, scene.block_ids[fi][parts])
                progress.advance(parts.stop - parts.start)
    return VACFResult(
        lags=np.arange(kmax + 1) * scene.frame_dt,
        frame_dt=scene.frame_dt,
        block_sums=sums,
        block_counts=counts,
        axes=scene.axes,
    )
