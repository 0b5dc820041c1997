"""Polar order of the swimmers, |sum_n p_n| / N_p, against time (frames read in chunks)."""

from __future__ import annotations

import numpy as np

from .read import TrajectoryFile


def polar_order(traj: TrajectoryFile, swimmers: str, chunk_frames: int = 1024) -> tuple[np.ndarray, np.ndarray]:
    """(times, order) of one file. Random orientations give about N_p^(-1/2)."""
    t = traj.times(swimmers)  # orientation frames are the position frames (same writer)
    T = traj.n_frames(swimmers)
    out = np.empty(T)
    for s in range(0, T, chunk_frames):
        p = traj.orientation(swimmers, slice(s, min(s + chunk_frames, T)))
        p = p / np.linalg.norm(p, axis=2, keepdims=True)
        out[s : s + len(p)] = np.linalg.norm(p.sum(axis=1), axis=1) / p.shape[1]
    return np.asarray(t[:T]), out


def pooled_polar_order(paths, swimmers: str, skip: float = 0.0):
    """(times, mean order over files, standard error over files or nan, per-file orders);
    frames before ``skip`` dropped."""
    series = []
    for p in paths:
        with TrajectoryFile(p, skip) as traj:
            series.append(polar_order(traj, swimmers))
    n = min(len(o) for _, o in series)
    orders = np.array([o[:n] for _, o in series])
    se = orders.std(axis=0, ddof=1) / np.sqrt(len(orders)) if len(orders) > 1 else np.full(n, np.nan)
    return series[0][0][:n], orders.mean(axis=0), se, orders
