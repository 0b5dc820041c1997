"""Seeded random initial configurations: non-overlapping positions, orientations, phases.

Random streams
--------------
Every draw comes from ``rng_for(seed, stream, sub)``: a Philox generator keyed by the
scene seed, whose 256-bit counter starts at ``[0, 0, sub, stream]``. Philox counts up
from the lowest word, so streams (and sub-streams) start 2**128 blocks apart and never
overlap in practice. Fixed purposes:

========  ===================  ======================================================
stream    purpose              sub
========  ===================  ======================================================
1         ``POSITIONS``        0 (all random species are placed together)
2         ``ORIENTATIONS``     species index in ``[[species]]`` order
3         ``PHASES``           species index in ``[[species]]`` order
>= 16     free for the engine  (Brownian noise etc.)
========  ===================  ======================================================

Per-species sub-streams mean that changing one species' count does not change the
orientations or phases drawn for another.

Placement
---------
Random sequential addition (RSA), largest particles first: each particle is dropped at
uniform random points until one is at least ``gap (a_i + a_j)`` from every particle
already there (periodic minimum image). Overlaps are checked against the few particles
in neighbouring cells of a cell grid, for a batch of candidate points at once, so a
placement costs O(N), not O(N^2). If some particle finds no place in ``max_attempts``
tries, placement continues from there with the contact distance ``a_i + a_j`` (the
particles already placed satisfy it too); if that jams as well, ``PackingError``.
Monodisperse RSA jams near phi = 0.38, so phi = 0.30 is reachable; anything above
``MAX_VOLUME_FRACTION`` is refused before trying.
"""

from __future__ import annotations

import numba
import numpy as np

from .fcm.neighbours import CellGrid, _min_image
from .fcm.periodic import min_image
from .scene_types import SceneError

POSITIONS, ORIENTATIONS, PHASES = 1, 2, 3
MAX_VOLUME_FRACTION = 0.55
PHASE_MODES = ("synchronous", "random", "half-shifted")


def rng_for(seed: int, stream: int, sub: int = 0) -> np.random.Generator:
    """The generator for one purpose (see the module docstring for the streams)."""
    return np.random.Generator(np.random.Philox(key=int(seed), counter=[0, 0, int(sub), int(stream)]))


class PackingError(SceneError):
    """Random placement failed. ``index`` is the particle (in the order given to
    `random_positions`) that found no place, or None when refused up front; the scene
    layer re-raises it under the responsible species key."""

    def __init__(self, index: int | None, problem: str):
        super().__init__("placement", problem)
        self.index = index


def _box3(box) -> np.ndarray:
    b = np.broadcast_to(np.asarray(box, dtype=float), (3,)).copy()
    if not np.all(b > 0):
        raise ValueError(f"box edges must be positive, got {b}")
    return b


def random_positions(
    box,
    radii_per_particle,
    rng: np.random.Generator,
    gap: float = 1.1,
    max_attempts: int = 20_000,
    fixed_positions=None,
    fixed_radii=None,
    walls: bool = False,
) -> np.ndarray:
    """Random non-overlapping centres in the periodic box [0, L)^3.

    walls: the planes z = 0 and z = Lz are walls (a film): each centre is drawn clear of
    both by gap times its own radius, and no pair is matched across them.

    box: edge or (Lx, Ly, Lz). radii_per_particle: (N,) radii to place.
    fixed_positions / fixed_radii: particles that are already there (kept, avoided).
    Returns (N, 3) positions in the order of ``radii_per_particle``.
    Raises PackingError when the total volume fraction exceeds MAX_VOLUME_FRACTION
    or when a particle finds no place in ``max_attempts`` tries at contact distance.
    """
    box = _box3(box)
    radii = np.asarray(radii_per_particle, dtype=float).reshape(-1)
    fixed = np.empty((0, 3)) if fixed_positions is None else np.asarray(fixed_positions, float).reshape(-1, 3)
    fixed_r = np.empty(0) if fixed_radii is None else np.asarray(fixed_radii, float).reshape(-1)
    if len(fixed) != len(fixed_r):
        raise ValueError("fixed_positions and fixed_radii differ in length")
    if gap < 1.0:
        raise ValueError(f"gap must be >= 1, got {gap}")
    n, nf = len(radii), len(fixed)

    phi = (4.0 / 3.0) * np.pi * (np.sum(radii**3) + np.sum(fixed_r**3)) / np.prod(box)
    if phi > MAX_VOLUME_FRACTION:
        raise PackingError(
            None,
            f"total volume fraction {phi:.3g} is above {MAX_VOLUME_FRACTION}: cannot be packed by random placement",
        )
    if n == 0:
        return np.empty((0, 3))

    # Rows 0..nf-1: fixed particles; then the placed ones in placement order.
    pos = np.zeros((nf + n, 3))
    rad = np.zeros(nf + n)
    film = box.copy()
    if walls:  # a search box twice the film's height: no minimum image across a wall
        thin = radii[2.0 * gap * radii >= box[2]]
        if thin.size:
            raise PackingError(
                None, f"a film of height {box[2]:g} is too thin for radius {thin.max():g} clear of both walls"
            )
        box = box * np.array([1.0, 1.0, 2.0])
    pos[:nf], rad[:nf] = np.mod(fixed, box), fixed_r
    a_max = max(radii.max(), fixed_r.max(initial=0.0))
    grid = CellGrid(box, gap * 2.0 * a_max, nf + n)
    if nf:
        grid.add(np.arange(nf), pos[:nf])

    out = np.empty((n, 3))
    factor = gap
    for placed, i in enumerate(np.argsort(-radii, kind="stable")):
        zlim = (gap * radii[i], film[2] - gap * radii[i]) if walls else None
        x = _drop(radii[i], factor, grid, pos, rad, box, rng, max_attempts, zlim)
        if x is None and factor > 1.0:
            factor = 1.0  # jammed with the gap: pack at contact distance from here on
            x = _drop(radii[i], factor, grid, pos, rad, box, rng, max_attempts, zlim)
        if x is None:
            phi_now = (4.0 / 3.0) * np.pi * (np.sum(rad[: nf + placed] ** 3)) / np.prod(film)
            raise PackingError(
                int(i),
                f"cannot be packed: random placement jammed after {placed} of {n} particles "
                f"(volume fraction {phi_now:.3g} of {phi:.3g} reached)",
            )
        slot = nf + placed
        pos[slot], rad[slot] = x, radii[i]
        grid.add(np.array([slot]), x[None, :])
        out[i] = x
    return np.where(out >= box, 0.0, out)  # a draw of 0.99999... * L can round to L


def _drop(a, factor, grid, pos, rad, box, rng, max_attempts, zlim=None):
    """First of up to max_attempts uniform points free of overlaps, or None; zlim: the
    range of z between walls."""
    tried, batch = 0, 8
    while tried < max_attempts:
        k = min(batch, max_attempts - tried)
        cand = rng.random((k, 3)) * box
        if zlim is not None:
            cand[:, 2] = zlim[0] + (cand[:, 2] / box[2]) * (zlim[1] - zlim[0])
        hit = _first_free(cand, a, factor, grid.table, grid.fill, grid.n, grid.offsets, pos, rad, box)
        if hit >= 0:
            return cand[hit]
        tried += k
        batch = min(2 * batch, 4096)  # dense: amortise the per-batch overhead
    return None


@numba.njit(cache=True)
def _first_free(cand, a, factor, table, fill, ncell, offsets, pos, rad, box):
    """Index of the first candidate point with no particle closer than
    factor (a + a_j) in the cell table, or -1. Stops at the first overlap found, which
    is what makes dense packing cheap."""
    home = np.empty(3, np.int64)
    for k in range(cand.shape[0]):
        free = True
        for d in range(3):
            home[d] = min(int(cand[k, d] / box[d] * ncell[d]), ncell[d] - 1)
        for o in range(offsets.shape[0]):
            cx = (home[0] + offsets[o, 0] + ncell[0]) % ncell[0]
            cy = (home[1] + offsets[o, 1] + ncell[1]) % ncell[1]
            cz = (home[2] + offsets[o, 2] + ncell[2]) % ncell[2]
            cell = (cx * ncell[1] + cy) * ncell[2] + cz
            for s in range(fill[cell]):
                j = table[cell, s]
                r2 = 0.0
                for d in range(3):
                    x = _min_image(cand[k, d] - pos[j, d], box[d])
                    r2 += x * x
                contact = factor * (a + rad[j])
                if r2 < contact * contact:
                    free = False
                    break
            if not free:
                break
        if free:
            return k
    return -1


def find_overlap(positions, radii, box, factor: float = 1.0):
    """First pair (i, j, distance) with i < j closer than factor (a_i + a_j) under the
    periodic minimum image, or None. Cell-list search, O(N)."""
    x = np.asarray(positions, dtype=float).reshape(-1, 3)
    r = np.asarray(radii, dtype=float).reshape(-1)
    box = _box3(box)
    n = len(x)
    if n < 2:
        return None
    x = np.mod(x, box)
    grid = CellGrid(box, factor * 2.0 * r.max(), n)
    grid.add(np.arange(n), x)
    xs, rs = np.vstack([x, np.zeros((1, 3))]), np.append(r, 0.0)  # row -1 = padding
    for start in range(0, n, 2048):
        idx = np.arange(start, min(n, start + 2048))
        nb = grid.neighbours(x[idx])
        d = min_image(x[idx, None, :] - xs[nb], box)
        dist = np.sqrt(np.einsum("kmi,kmi->km", d, d))
        hit = (nb > idx[:, None]) & (dist < factor * (r[idx, None] + rs[nb]))
        if hit.any():
            rows, cols = np.nonzero(hit)
            pairs = sorted(zip(idx[rows], nb[rows, cols], dist[rows, cols]))
            i, j, dd = pairs[0]
            return int(i), int(j), float(dd)
    return None


def random_orientations(n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 3) unit vectors uniform on the sphere (normalised Gaussian vectors)."""
    v = rng.standard_normal((n, 3))
    norm = np.linalg.norm(v, axis=1)
    while np.any(norm < 1e-12):  # probability ~0; redraw rather than divide by 0
        bad = norm < 1e-12
        v[bad] = rng.standard_normal((int(bad.sum()), 3))
        norm = np.linalg.norm(v, axis=1)
    return v / norm[:, None]


def random_phases(n: int, rng: np.random.Generator, mode: str = "random") -> np.ndarray:
    """(n,) beat phases in radians: the beat of particle k is evaluated at w t + phase[k].

    "synchronous": all 0. "random": uniform in [0, 2 pi). "half-shifted": particles with
    odd index (1, 3, 5, ...) are shifted by pi, the even ones are at 0 (with random
    positions the index carries no spatial meaning). Only "random" draws from rng.
    """
    if mode == "synchronous":
        return np.zeros(n)
    if mode == "random":
        return rng.uniform(0.0, 2.0 * np.pi, n)
    if mode == "half-shifted":
        return np.where(np.arange(n) % 2 == 1, np.pi, 0.0)
    raise ValueError(f"unknown phase mode {mode!r}; expected one of {PHASE_MODES}")
