"""Cell lists: all pairs closer than a cutoff in a periodic box, in O(N)."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def _min_image(d, L):
    return d - L * np.floor(d / L + 0.5)


@njit(cache=True)
def pairs_within(Y, box, cutoff):
    """(i, j) with i < j and minimum-image distance < cutoff, in a deterministic order.

    Cells of edge >= cutoff, so only the 27 neighbouring cells are searched; with fewer
    than three cells along an axis every pair is checked (small boxes only).
    """
    N = Y.shape[0]
    nc = np.empty(3, np.int64)
    for a in range(3):
        nc[a] = max(1, int(np.floor(box[a] / cutoff)))
    out_i = []
    out_j = []
    if nc[0] < 3 or nc[1] < 3 or nc[2] < 3:
        for i in range(N):
            for j in range(i + 1, N):
                r2 = 0.0
                for a in range(3):
                    d = _min_image(Y[i, a] - Y[j, a], box[a])
                    r2 += d * d
                if r2 < cutoff * cutoff:
                    out_i.append(i)
                    out_j.append(j)
        return np.array(out_i, np.int64), np.array(out_j, np.int64)
    cell = np.empty(N, np.int64)
    for i in range(N):
        c = 0
        for a in range(3):
            x = Y[i, a] - box[a] * np.floor(Y[i, a] / box[a])
            ca = min(int(x / box[a] * nc[a]), nc[a] - 1)
            c = c * nc[a] + ca
        cell[i] = c
    ncell = nc[0] * nc[1] * nc[2]
    head = np.full(ncell, -1, np.int64)
    nxt = np.full(N, -1, np.int64)
    for i in range(N - 1, -1, -1):
        nxt[i] = head[cell[i]]
        head[cell[i]] = i
    for i in range(N):
        c = cell[i]
        cz = c % nc[2]
        cy = (c // nc[2]) % nc[1]
        cx = c // (nc[1] * nc[2])
        for ox in range(-1, 2):
            for oy in range(-1, 2):
                for oz in range(-1, 2):
                    cc = (((cx + ox) % nc[0]) * nc[1] + (cy + oy) % nc[1]) * nc[2] + (cz + oz) % nc[2]
                    j = head[cc]
                    while j >= 0:
                        if j > i:
                            r2 = 0.0
                            for a in range(3):
                                d = _min_image(Y[i, a] - Y[j, a], box[a])
                                r2 += d * d
                            if r2 < cutoff * cutoff:
                                out_i.append(i)
                                out_j.append(j)
                        j = nxt[j]
    return np.array(out_i, np.int64), np.array(out_j, np.int64)
