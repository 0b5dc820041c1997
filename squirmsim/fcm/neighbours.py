"""The cell list: particles binned in periodic cells, for pairs closer than a cutoff in O(N).

`CellGrid` bins particles (added all at once or one by one, as random placement does) in
cells of edge >= reach, so any pair closer than reach lies in the same or adjacent
cells; `pairs_within` lists those pairs from it (the steric barrier, the fast method's pair
corrections). Separations use the one minimum-image convention of `fcm.periodic`.
Geometry that fcm uses: physics (the barrier) and placement import it from here.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .periodic import min_image

# the minimum image compiled for the kernels (the same function, so the same numbers)
_min_image = njit(cache=True, inline="always")(min_image)


def cell_counts(box: np.ndarray, reach: float, n_particles: int) -> np.ndarray:
    """Cells per axis, each edge >= reach. Tiny particles in a huge box get fewer, larger
    cells (still >= reach), so that the table stays O(N) in memory."""
    n = np.maximum(1.0, np.floor(np.asarray(box, float) / reach))  # float: a tiny reach overflows int64
    max_cells = max(27, 8 * n_particles)
    if np.prod(n) > max_cells:
        n = np.maximum(1.0, np.floor(n * (max_cells / np.prod(n)) ** (1 / 3)))
    return n.astype(np.int64)


class CellGrid:
    """Particle indices binned in periodic cells of edge >= reach (``table[cell, slot]``,
    ``fill[cell]`` of them, in increasing index order within a cell)."""

    def __init__(self, box: np.ndarray, reach: float, n_particles: int, capacity: int = 4):
        self.box = np.asarray(box, float)
        self.n = cell_counts(self.box, reach, n_particles)
        self.table = np.full((int(np.prod(self.n)), capacity), -1, dtype=np.int64)
        self.fill = np.zeros(len(self.table), dtype=np.int64)
        # -1, 0, +1 per axis; with fewer than 3 cells on an axis, every cell once
        # (so no pair is seen twice).
        axes = [np.arange(-1, 2) if m >= 3 else np.arange(m) for m in self.n]
        self.offsets = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)

    def _cell(self, x: np.ndarray) -> np.ndarray:
        c = np.floor(x / self.box * self.n).astype(np.int64)
        return np.clip(c, 0, self.n - 1)  # x rounding up to L lands in the last cell

    def _flat(self, c: np.ndarray) -> np.ndarray:
        c = c % self.n
        return (c[..., 0] * self.n[1] + c[..., 1]) * self.n[2] + c[..., 2]

    def add(self, indices: np.ndarray, x: np.ndarray) -> None:
        """Bin particles ``indices`` at positions ``x`` (wrapped into the box)."""
        cells = self._flat(self._cell(x))
        order = np.argsort(cells, kind="stable")
        cells, indices = cells[order], np.asarray(indices)[order]
        # rank of each particle within its cell (cells is sorted)
        first = np.searchsorted(cells, cells, side="left")
        slot = self.fill[cells] + np.arange(len(cells)) - first
        need = int(slot.max(initial=-1)) + 1
        if need > self.table.shape[1]:
            grown = np.full((len(self.table), max(need, 2 * self.table.shape[1])), -1, np.int64)
            grown[:, : self.table.shape[1]] = self.table
            self.table = grown
        self.table[cells, slot] = indices
        np.add.at(self.fill, cells, 1)

    def neighbours(self, x: np.ndarray) -> np.ndarray:
        """(K, M) indices of particles near each of the K points; -1 pads."""
        cells = self._flat(self._cell(x)[:, None, :] + self.offsets)
        width = max(1, int(self.fill.max()))
        return self.table[cells, :width].reshape(len(x), -1)


def pairs_within(Y, box, cutoff):
    """(i, j) with i < j and minimum-image distance < cutoff, in a deterministic order
    (i ascending; for each i, the 27 neighbouring cells in turn, j ascending within a
    cell). With fewer than three cells along an axis every pair is checked (small boxes only)."""
    Y = np.ascontiguousarray(Y, float)
    box = np.asarray(box, float)
    N = Y.shape[0]
    n = cell_counts(box, cutoff, N)
    if np.any(n < 3):
        return _all_pairs_within(Y, box, cutoff)
    # the radii kernel with no radii: every pair closer than the margin, the cut-off
    return _grid_pairs(Y, box, cutoff, np.zeros(N), 0.0, cutoff)


@njit(cache=True, inline="always")
def _dist2(Y, box, i, j):
    """Squared minimum-image distance of particles i and j."""
    r2 = 0.0
    for a in range(3):
        d = _min_image(Y[i, a] - Y[j, a], box[a])
        r2 += d * d
    return r2


@njit(cache=True, inline="always")
def _adjacent(c, ox, oy, oz, nc):
    """The flat index of the cell (ox, oy, oz) away from flat cell c, periodic."""
    cz = c % nc[2]
    cy = (c // nc[2]) % nc[1]
    cx = c // (nc[1] * nc[2])
    return (((cx + ox) % nc[0]) * nc[1] + (cy + oy) % nc[1]) * nc[2] + (cz + oz) % nc[2]


def _grid_pairs(Y, box, reach, radii, factor, margin):
    """Bin Y in cells of edge >= reach and list the pairs closer than factor (a_i + a_j) + margin."""
    N = Y.shape[0]
    grid = CellGrid(box, reach, N)
    x = Y - box * np.floor(Y / box)
    grid.add(np.arange(N), x)
    home = grid._flat(grid._cell(x))
    return _grid_pairs_within_radii(Y, box, radii, float(factor), float(margin), home, grid.table, grid.fill, grid.n)


@njit(cache=True)
def _all_pairs_within(Y, box, cutoff):
    N = Y.shape[0]
    out_i = []
    out_j = []
    for i in range(N):
        for j in range(i + 1, N):
            r2 = _dist2(Y, box, i, j)
            if r2 < cutoff * cutoff:
                out_i.append(i)
                out_j.append(j)
    return np.array(out_i, np.int64), np.array(out_j, np.int64)


def neighbours_of(sources, Y, box, cutoff):
    """(start, J): for each source i = sources[q], the particles j != i closer than cutoff
    (minimum image) are J[start[q]:start[q + 1]], in a deterministic order (the 27 cells
    around i in turn, j ascending within a cell). O(N) to bin plus the sources'
    neighbourhoods: the search the fast method's pair corrections need, whose sources (the
    forced small particles) are few among many."""
    Y = np.ascontiguousarray(Y, float)
    box = np.asarray(box, float)
    sources = np.ascontiguousarray(sources, np.int64)
    N = Y.shape[0]
    n = cell_counts(box, cutoff, N)
    if np.any(n < 3):
        return _all_neighbours_of(sources, Y, box, cutoff)
    grid = CellGrid(box, cutoff, N)
    x = Y - box * np.floor(Y / box)
    grid.add(np.arange(N), x)
    home = grid._flat(grid._cell(x[sources])) if sources.size else np.zeros(0, np.int64)
    return _grid_neighbours_of(sources, Y, box, cutoff, np.asarray(home, np.int64), grid.table, grid.fill, grid.n)


@njit(cache=True)
def _all_neighbours_of(sources, Y, box, cutoff):
    start = np.zeros(sources.size + 1, np.int64)
    out = []
    for q in range(sources.size):
        i = sources[q]
        for j in range(Y.shape[0]):
            if j == i:
                continue
            r2 = _dist2(Y, box, i, j)
            if r2 < cutoff * cutoff:
                out.append(j)
        start[q + 1] = len(out)
    return start, np.array(out, np.int64)


@njit(cache=True)
def _grid_neighbours_of(sources, Y, box, cutoff, home, table, fill, nc):
    start = np.zeros(sources.size + 1, np.int64)
    out = []
    for q in range(sources.size):
        i = sources[q]
        for ox in range(-1, 2):
            for oy in range(-1, 2):
                for oz in range(-1, 2):
                    cc = _adjacent(home[q], ox, oy, oz, nc)
                    for s in range(fill[cc]):
                        j = table[cc, s]
                        if j == i:
                            continue
                        r2 = _dist2(Y, box, i, j)
                        if r2 < cutoff * cutoff:
                            out.append(j)
        start[q + 1] = len(out)
    return start, np.array(out, np.int64)


# Particles up to this many times the smallest radius share the fine cell list; larger ones
# (squirmers among tracers) search their own neighbourhoods. One class would size every
# cell by the largest pair's reach: with 12 550 tracers of 1 um and squirmers of 5 um
# every tracer checked ~470 candidates in cells of 12 um for ~1 partner.
LARGE_RADIUS_FACTOR = 2.0


def pairs_within_radii(Y, box, radii, factor, margin=0.0):
    """(i, j), i < j, with minimum-image distance < factor (a_i + a_j) + margin: the pairs in
    reach of a barrier that scales with the pair's radii, sorted by (i, j).

    The small particles (radius <= LARGE_RADIUS_FACTOR times the smallest) are binned in
    cells sized by their own largest reach; each large particle is then searched against
    every particle in cells sized by its reach. O(N) with a constant set by the small
    particles' density, not by the largest radius."""
    Y = np.ascontiguousarray(Y, float)
    box = np.asarray(box, float)
    radii = np.ascontiguousarray(radii, float)
    if radii.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    large = radii > LARGE_RADIUS_FACTOR * radii.min()
    if not large.any():
        return _sorted(*_one_class_pairs(Y, box, radii, factor, margin))
    small = np.flatnonzero(~large)
    Is, Js = _one_class_pairs(Y[small], box, radii[small], factor, margin)
    Il, Jl = _large_pairs(Y, box, radii, np.flatnonzero(large), factor, margin)
    I = np.concatenate([small[Is], Il])
    J = np.concatenate([small[Js], Jl])
    return _sorted(np.minimum(I, J), np.maximum(I, J))


def _sorted(I, J):
    order = np.lexsort((J, I))
    return np.ascontiguousarray(I[order]), np.ascontiguousarray(J[order])


def _one_class_pairs(Y, box, radii, factor, margin):
    """The pairs (unordered) of particles of one size class, by a cell list in compressed
    form: particles sorted by cell, each occupied cell against itself and its 13 forward
    neighbours (every adjacent pair of cells once), so that memory is read in order."""
    N = Y.shape[0]
    reach = float(factor) * 2.0 * float(radii.max(initial=0.0)) + float(margin)
    n = cell_counts(box, reach, N)
    if np.any(n < 3):
        I, J = _all_pairs_within(Y, box, reach)
        d = min_image(Y[I] - Y[J], box)
        keep = np.sqrt((d * d).sum(axis=1)) < factor * (radii[I] + radii[J]) + margin
        return I[keep], J[keep]
    # cells >= reach, and no more than about one per two particles: a cell visit costs
    # what a few distance checks do, and most fine cells would be empty
    n = np.maximum(3, np.minimum(n, int(max(3.0, (N / 2.0) ** (1.0 / 3.0)))))
    order, start = _counting_sort(Y, box, n)
    return _sorted_cell_pairs(Y, box, radii, float(factor), float(margin), order, start, n, _FORWARD)


# (0, 0, 0) and the 13 offsets lexicographically after it: each pair of adjacent cells once
_FORWARD = np.array(
    [(ox, oy, oz) for ox in (-1, 0, 1) for oy in (-1, 0, 1) for oz in (-1, 0, 1) if (ox, oy, oz) >= (0, 0, 0)],
    np.int64,
)


@njit(cache=True, inline="always")
def _flat_cell(Y, i, box, nc):
    """The flat index of particle i's cell among nc cells a side (wrapped into the box; a
    coordinate rounding up to the edge lands in the last cell, as CellGrid bins)."""
    flat = 0
    for a in range(3):
        x = Y[i, a] - box[a] * math.floor(Y[i, a] / box[a])
        flat = flat * nc[a] + min(max(int(math.floor(x / box[a] * nc[a])), 0), nc[a] - 1)
    return flat


@njit(cache=True)
def _counting_sort(Y, box, nc):
    """(order, start): particle indices by cell, ascending within a cell; cell c holds
    order[start[c]:start[c + 1]]."""
    N = Y.shape[0]
    ncell = nc[0] * nc[1] * nc[2]
    cell = np.empty(N, np.int64)
    start = np.zeros(ncell + 1, np.int64)
    for i in range(N):
        flat = _flat_cell(Y, i, box, nc)
        cell[i] = flat
        start[flat + 1] += 1
    for c in range(ncell):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    order = np.empty(N, np.int64)
    for i in range(N):
        order[fill[cell[i]]] = i
        fill[cell[i]] += 1
    return order, start


@njit(cache=True)
def _sorted_cell_pairs(Y, box, radii, factor, margin, order, start, nc, forward):
    out_i = []
    out_j = []
    for c in range(start.size - 1):
        if start[c + 1] == start[c]:
            continue
        for k in range(forward.shape[0]):
            cc = _adjacent(c, forward[k, 0], forward[k, 1], forward[k, 2], nc)
            for p in range(start[c], start[c + 1]):
                i = order[p]
                q0 = p + 1 if k == 0 else start[cc]
                for q in range(q0, start[cc + 1]):
                    j = order[q]
                    r2 = _dist2(Y, box, i, j)
                    rc = factor * (radii[i] + radii[j]) + margin
                    if r2 < rc * rc:
                        out_i.append(min(i, j))
                        out_j.append(max(i, j))
    return np.array(out_i, np.int64), np.array(out_j, np.int64)


def _large_pairs(Y, box, radii, large, factor, margin):
    """Pairs of each large particle with any other (a large pair once, from its lower index)."""
    N = Y.shape[0]
    reach = float(factor) * (float(radii[large].max()) + float(radii.max())) + float(margin)
    n = cell_counts(box, reach, N)
    if np.any(n < 3):
        start, J = _all_neighbours_of(large, Y, box, reach)
    else:
        grid = CellGrid(box, reach, N)
        x = Y - box * np.floor(Y / box)
        grid.add(np.arange(N), x)
        home = np.asarray(grid._flat(grid._cell(x[large])), np.int64)
        start, J = _grid_neighbours_of(large, Y, box, reach, home, grid.table, grid.fill, grid.n)
    I = np.repeat(large, np.diff(start))
    d = min_image(Y[I] - Y[J], box)
    rc = factor * (radii[I] + radii[J]) + margin
    keep = (d * d).sum(axis=1) < rc * rc  # as the cell kernels compare
    is_large = np.zeros(N, bool)
    is_large[large] = True
    keep &= ~is_large[J] | (J > I)
    return I[keep], J[keep]


@njit(cache=True)
def _grid_pairs_within_radii(Y, box, radii, factor, margin, home, table, fill, nc):
    N = Y.shape[0]
    out_i = []
    out_j = []
    for i in range(N):
        for ox in range(-1, 2):
            for oy in range(-1, 2):
                for oz in range(-1, 2):
                    cc = _adjacent(home[i], ox, oy, oz, nc)
                    for s in range(fill[cc]):
                        j = table[cc, s]
                        if j > i:
                            r2 = _dist2(Y, box, i, j)
                            rc = factor * (radii[i] + radii[j]) + margin
                            if r2 < rc * rc:
                                out_i.append(i)
                                out_j.append(j)
    return np.array(out_i, np.int64), np.array(out_j, np.int64)
