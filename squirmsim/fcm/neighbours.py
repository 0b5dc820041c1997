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
from numba import njit, prange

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
    """(i, j) with i < j and minimum-image distance < cutoff, sorted by (i, j). With fewer
    than three cells along an axis every pair is checked (small boxes only)."""
    Y = np.ascontiguousarray(Y, float)
    box = np.asarray(box, float)
    N = Y.shape[0]
    n = cell_counts(box, cutoff, N)
    if np.any(n < 3):
        return _all_pairs_within(Y, box, cutoff)
    # the radii search with no radii: every pair closer than the margin, the cut-off
    return _sorted(*_cell_pairs(Y, box, np.zeros(N), 0.0, cutoff, n))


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
    return _cell_pairs(Y, box, radii, factor, margin, n)


def _cell_pairs(Y, box, radii, factor, margin, n):
    """The pairs (lower, higher index; in cell order) closer than factor (a_i + a_j) +
    margin, on n cells an axis (>= 3, each edge >= the largest reach)."""
    order, start = _counting_sort(Y, box, n)
    X, r = _in_cell_order(Y, box, radii, order)
    args = (X, r, order, start, n, box, float(factor), float(margin), _FORWARD)
    return _two_passes(_forward_cell_pairs, args, start.size - 1)


def _two_passes(kernel, args, items):
    """(I, J) of a search kernel run twice: counting each of its `items` pairs, then
    writing them from each item's first slot into arrays of the counted size."""
    counts = np.zeros(items + 1, np.int64)
    none = np.zeros(0, np.int64)
    kernel(*args, counts, none, none, False)
    _first_slots(counts)
    I = np.empty(int(counts[-1]), np.int64)
    J = np.empty(int(counts[-1]), np.int64)
    kernel(*args, counts, I, J, True)
    return I, J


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


def _first_slots(counts):
    """counts (one per search item, then a spare) -> each item's first slot, the total last."""
    counts[1:] = np.cumsum(counts[:-1])
    counts[0] = 0


@njit(cache=True)
def _in_cell_order(Y, box, radii, order):
    """Positions wrapped into the box and radii, in the cell order of a counting sort: a
    cell's particles are then read from consecutive rows."""
    X = np.empty((order.size, 3))
    r = np.empty(order.size)
    for p in range(order.size):
        i = order[p]
        for a in range(3):
            X[p, a] = Y[i, a] - box[a] * math.floor(Y[i, a] / box[a])
        r[p] = radii[i]
    return X, r


@njit(cache=True, inline="always")
def _wrapped(x, n, L):
    """A cell coordinate x (one cell outside at most) wrapped into [0, n), and what the wrap
    adds to the positions of that cell's particles (their image next to the cell)."""
    if x >= n:
        return x - n, L
    if x < 0:
        return x + n, -L
    return x, 0.0


@njit(cache=True, inline="always")
def _cell_coords(c, nc):
    """(x, y, z) of flat cell c among nc cells a side (once a cell, not once a neighbour)."""
    return c // (nc[1] * nc[2]), (c // nc[2]) % nc[1], c % nc[2]


@njit(cache=True, inline="always")
def _shifted_cell(cx, cy, cz, nc, box, ox, oy, oz):
    """(flat index, shift x, y, z) of the cell (ox, oy, oz) away from cell (cx, cy, cz),
    periodic. No integer division: the cell visits, not the distance checks, were the
    search's cost (14 neighbours a cell, each an index split into three by division)."""
    x, s0 = _wrapped(cx + ox, nc[0], box[0])
    y, s1 = _wrapped(cy + oy, nc[1], box[1])
    z, s2 = _wrapped(cz + oz, nc[2], box[2])
    return (x * nc[1] + y) * nc[2] + z, s0, s1, s2


@njit(cache=True, parallel=True)
def _forward_cell_pairs(X, r, order, start, nc, box, factor, margin, forward, counts, I, J, fill):
    """The pairs closer than factor (r_p + r_q) + margin among particles in cell order (X, r):
    every occupied cell against itself and its 13 forward neighbours, parallel over cells.
    Without `fill`, counts[c] = the pairs cell c finds; with it, they are written from slot
    counts[c] on as (lower, higher) original index. With >= 3 cells an axis and edges >=
    the reach, each pair within reach is met once and at its minimum image (the shifted
    cell's image), so no rounding of a minimum image is needed."""
    for c in prange(start.size - 1):
        if start[c + 1] == start[c]:
            continue
        cx, cy, cz = _cell_coords(c, nc)
        w = counts[c] if fill else 0
        n = 0
        for k in range(forward.shape[0]):
            cc, s0, s1, s2 = _shifted_cell(cx, cy, cz, nc, box, forward[k, 0], forward[k, 1], forward[k, 2])
            for p in range(start[c], start[c + 1]):
                q0 = p + 1 if k == 0 else start[cc]
                for q in range(q0, start[cc + 1]):
                    d0 = X[q, 0] + s0 - X[p, 0]
                    d1 = X[q, 1] + s1 - X[p, 1]
                    d2 = X[q, 2] + s2 - X[p, 2]
                    rc = factor * (r[p] + r[q]) + margin
                    if d0 * d0 + d1 * d1 + d2 * d2 < rc * rc:
                        if fill:
                            i, j = order[p], order[q]
                            I[w + n] = min(i, j)
                            J[w + n] = max(i, j)
                        n += 1
        if not fill:
            counts[c] = n


# the 27 cells around a cell (distinct with >= 3 cells an axis)
_AROUND = np.array([(ox, oy, oz) for ox in (-1, 0, 1) for oy in (-1, 0, 1) for oz in (-1, 0, 1)], np.int64)


def _large_pairs(Y, box, radii, large, factor, margin):
    """Pairs of each large particle with any other (a large pair once, from its lower index)."""
    N = Y.shape[0]
    reach = float(factor) * (float(radii[large].max()) + float(radii.max())) + float(margin)
    n = cell_counts(box, reach, N)
    if np.any(n < 3):
        start, J = _all_neighbours_of(large, Y, box, reach)
        I = np.repeat(large, np.diff(start))
        d = min_image(Y[I] - Y[J], box)
        rc = factor * (radii[I] + radii[J]) + margin
        keep = (d * d).sum(axis=1) < rc * rc  # as the cell kernels compare
        is_large = np.zeros(N, bool)
        is_large[large] = True
        keep &= ~is_large[J] | (J > I)
        return I[keep], J[keep]
    order, start = _counting_sort(Y, box, n)
    X, r = _in_cell_order(Y, box, radii, order)
    is_large = np.zeros(N, bool)
    is_large[large] = True
    args = (Y, X, r, order, start, n, box, radii, np.ascontiguousarray(large, np.int64), is_large)
    return _two_passes(_large_neighbours, args + (float(factor), float(margin)), large.size)


@njit(cache=True, parallel=True)
def _large_neighbours(Y, X, r, order, start, nc, box, radii, large, is_large, factor, margin, counts, I, J, fill):
    """`_large_pairs` on a cell list in cell order (X, r): each large particle's 27 cells,
    parallel over the large particles; two passes as `_forward_cell_pairs`."""
    for e in prange(large.size):
        i = large[e]
        x0 = Y[i, 0] - box[0] * math.floor(Y[i, 0] / box[0])
        x1 = Y[i, 1] - box[1] * math.floor(Y[i, 1] / box[1])
        x2 = Y[i, 2] - box[2] * math.floor(Y[i, 2] / box[2])
        cx, cy, cz = _cell_coords(_flat_cell(Y, i, box, nc), nc)
        w = counts[e] if fill else 0
        n = 0
        for k in range(_AROUND.shape[0]):
            cc, s0, s1, s2 = _shifted_cell(cx, cy, cz, nc, box, _AROUND[k, 0], _AROUND[k, 1], _AROUND[k, 2])
            for q in range(start[cc], start[cc + 1]):
                j = order[q]
                if j == i or (is_large[j] and j < i):
                    continue
                d0 = X[q, 0] + s0 - x0
                d1 = X[q, 1] + s1 - x1
                d2 = X[q, 2] + s2 - x2
                rc = factor * (radii[i] + r[q]) + margin
                if d0 * d0 + d1 * d1 + d2 * d2 < rc * rc:
                    if fill:
                        I[w + n] = i
                        J[w + n] = j
                    n += 1
        if not fill:
            counts[e] = n
