"""Squirmer–tracer pair distribution g(r, theta) in the swimmer frame.

r = |y - x| (minimum image), theta = angle between the swimmer's orientation p
and the separation y - x (theta = 0: in front of the swimmer). g is the count in
a bin over what uniformly spread tracers would give: N_p rho V_bin per frame,
rho = N_t / V_box and V_bin = (2 pi / 3)(r2³ - r1³)(cos theta1 - cos theta2).
r stops at half the smallest box edge, where the minimum image is unambiguous.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .progress import Progress
from .read import AnalysisError, TrajectoryFile


@dataclass
class PairDistribution:
    r_edges: np.ndarray
    theta_edges: np.ndarray  # radians, 0 .. pi
    counts: np.ndarray  # (n_r, n_theta)
    expected: np.ndarray  # uniform-density counts per bin
    n_frames: int
    swimmer_radius: float
    tracer_radius: float

    @property
    def exclusion_radius(self) -> float:
        """Contact distance a_sw + a_t: no tracer centre comes closer."""
        return self.swimmer_radius + self.tracer_radius

    @property
    def g(self) -> np.ndarray:
        return self.counts / self.expected

    @property
    def g_err(self) -> np.ndarray:
        """Poisson error (successive frames are correlated: a lower bound)."""
        return np.sqrt(self.counts) / self.expected


def bin_volumes(r_edges, theta_edges) -> np.ndarray:
    shell = (2 * math.pi / 3) * np.diff(r_edges**3)
    cone = -np.diff(np.cos(theta_edges))
    return np.outer(shell, cone)


def frame_selection(n_frames: int, max_frames: int) -> slice:
    """Evenly strided frames, at most max_frames of them (nearby frames add little)."""
    stride = max(1, math.ceil(n_frames / max_frames))
    return slice(0, n_frames, stride)


def pair_distribution(
    paths,
    swimmers: str,
    tracers: str,
    r_max: float | None = None,
    n_r: int = 40,
    n_theta: int = 36,
    max_frames: int = 200,
    chunk_frames: int = 16,
    skip: float = 0.0,
) -> PairDistribution:
    trajs = []
    try:
        for p in paths:
            trajs.append(TrajectoryFile(p, skip))
        sw, tr = trajs[0].info(swimmers), trajs[0].info(tracers)
        if not sw.has_orientation:
            raise AnalysisError(f"{trajs[0].path}: species {swimmers!r} has no orientations")
        box = sw.box
        r_max = 0.5 * float(box.min()) if r_max is None else float(r_max)
        if r_max > 0.5 * box.min() * (1 + 1e-12):
            raise AnalysisError(f"r_max {r_max:g} exceeds half the box edge {0.5 * box.min():g}")
        r_edges = np.linspace(0.0, r_max, n_r + 1)
        theta_edges = np.linspace(0.0, math.pi, n_theta + 1)
        counts = np.zeros((n_r, n_theta), dtype=np.int64)
        pairs_per_volume = 0.0  # sum over frames of N_p * rho
        n_used = 0
        plans = [(t, frame_selection(t.n_frames(swimmers), max_frames)) for t in trajs]
        total = sum(len(range(*sel.indices(t.n_frames(swimmers)))) for t, sel in plans)
        with Progress("g(r,theta)", total) as progress:
            for traj, sel in plans:
                frames = np.arange(traj.n_frames(swimmers))[sel]
                n_t = traj.info(tracers).count
                rho = n_t / traj.info(tracers).volume
                for c in range(0, len(frames), chunk_frames):
                    fs = frames[c : c + chunk_frames]
                    sl = slice(int(fs[0]), int(fs[-1]) + 1, sel.step)
                    xs = traj.wrapped(swimmers, sl)
                    ps = traj.orientation(swimmers, sl)
                    ys = traj.wrapped(tracers, sl)
                    for x, p, y in zip(xs, ps, ys):
                        _accumulate(counts, x, p, y, box, r_edges, theta_edges)
                        pairs_per_volume += len(x) * rho
                        n_used += 1
                    progress.advance(len(fs))
    finally:
        for t in trajs:
            t.close()
    return PairDistribution(
        r_edges=r_edges,
        theta_edges=theta_edges,
        counts=counts,
        expected=pairs_per_volume * bin_volumes(r_edges, theta_edges),
        n_frames=n_used,
        swimmer_radius=sw.radius,
        tracer_radius=tr.radius,
    )


def _accumulate(counts, x, p, y, box, r_edges, theta_edges):
    d = y[None, :, :] - x[:, None, :]  # (N_p, N_t, 3) separations
    d -= box * np.round(d / box)  # minimum image
    r = np.sqrt(np.einsum("ijk,ijk->ij", d, d))
    pn = p / np.linalg.norm(p, axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = np.einsum("ik,ijk->ij", pn, d) / r
    theta = np.arccos(np.clip(np.nan_to_num(cos, nan=1.0), -1.0, 1.0))
    n_r, n_t = counts.shape
    ir = np.floor(r / r_edges[-1] * n_r).astype(np.int64)
    it = np.minimum(np.floor(theta / math.pi * n_t).astype(np.int64), n_t - 1)
    ok = ir < n_r
    counts += np.bincount(ir[ok] * n_t + it[ok], minlength=n_r * n_t).reshape(n_r, n_t)
