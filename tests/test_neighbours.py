"""The one cell list and the one minimum image (squirmsim.fcm.neighbours, .periodic),
against brute force over all pairs and all 27 images."""

import itertools

import numpy as np
import pytest

from squirmsim import placement
from squirmsim.fcm.neighbours import CellGrid, cell_counts, pairs_within
from squirmsim.fcm.periodic import min_image


def brute_pairs(Y, box, cutoff):
    """All (i, j), i < j, with some periodic image closer than cutoff (27 images)."""
    out = set()
    shifts = np.array(list(itertools.product((-1, 0, 1), repeat=3))) * box
    Yw = np.mod(Y, box)
    for i in range(len(Y)):
        for j in range(i + 1, len(Y)):
            d = np.linalg.norm(Yw[i] - Yw[j] + shifts, axis=1).min()
            if d < cutoff:
                out.add((i, j))
    return out


def test_min_image_is_the_nearest_image():
    rng = np.random.default_rng(5)
    box = np.array([3.0, 5.0, 7.5])
    d = rng.uniform(-40, 40, (2000, 3))
    m = min_image(d, box)
    assert np.all(m >= -box / 2) and np.all(m < box / 2)
    k = (d - m) / box
    assert np.allclose(k, np.round(k), atol=1e-9)  # an image of d
    assert min_image(1.25, 1.0) == pytest.approx(0.25) and min_image(-0.75, 1.0) == pytest.approx(0.25)


@pytest.mark.parametrize(
    "N,L,cutoff", [(200, 20.0, 2.0), (60, 10.0, 3.3), (40, 9.0, 4.0), (5, 50.0, 2.0), (300, [12.0, 30.0, 18.0], 2.5)]
)
def test_pairs_within_matches_brute_force(N, L, cutoff):
    """Every cell layout: 3+ cells per axis, fewer than 3 (all pairs), and a dilute box
    whose cell count is capped at O(N); positions unwrapped far outside the box."""
    rng = np.random.default_rng(N)
    box = np.broadcast_to(np.asarray(L, float), (3,)).copy()
    Y = rng.uniform(-3, 4, (N, 3)) * box
    I, J = pairs_within(Y, box, cutoff)
    got = list(zip(I.tolist(), J.tolist()))
    assert len(got) == len(set(got)) and all(i < j for i, j in got)
    assert set(got) == brute_pairs(Y, box, cutoff)
    I2, J2 = pairs_within(Y, box, cutoff)  # deterministic order
    assert np.array_equal(I, I2) and np.array_equal(J, J2)


def test_cell_counts_stay_order_n():
    box = np.full(3, 1000.0)
    n = cell_counts(box, 0.01, 10)
    assert np.prod(n) <= max(27, 80) and np.all(box / n >= 0.01)
    g = CellGrid(box, 0.01, 10)
    g.add(np.arange(3), np.array([[1.0, 1.0, 1.0], [999.9, 999.9, 999.9], [500.0, 0.0, 1000.0 - 1e-13]]))
    assert g.fill.sum() == 3


def test_tiny_reach_does_not_overflow_the_cell_count():
    """A reach of 1e-9 in a box of 30 asks for 3e10 cells per axis (2.7e31 in all, past
    int64): the count is capped at O(N) and the pair list is the brute force's (empty)."""
    n = cell_counts(np.full(3, 30.0), 1e-9, 10)
    assert np.all(n >= 1) and np.prod(n) <= 80
    Y = np.random.default_rng(1).uniform(0, 30, (10, 3))
    I, J = pairs_within(Y, np.full(3, 30.0), 1e-9)
    assert I.size == 0 and J.size == 0


def test_placement_uses_the_same_cell_list():
    assert placement.CellGrid is CellGrid


@pytest.mark.parametrize("box, cutoff", [(30.0, 4.0), (10.0, 4.0)])  # cells, and the all-pairs path (< 3 cells)
def test_neighbours_of_sources_match_brute_force(box, cutoff):
    """Each source's neighbours within the cut-off, minimum image, itself excluded: the same
    sets as a brute-force search, in a fixed order (a second call gives the same arrays)."""
    from squirmsim.fcm.neighbours import neighbours_of

    rng = np.random.default_rng(7)
    Y = rng.uniform(-box, 2 * box, (400, 3))  # unwrapped: outside the box too
    L = np.full(3, box)
    src = np.array([3, 0, 250, 399, 17])
    start, J = neighbours_of(src, Y, L, cutoff)
    d = Y[src][:, None, :] - Y[None, :, :]
    d -= L * np.round(d / L)
    r = np.sqrt((d**2).sum(-1))
    for q, i in enumerate(src):
        want = set(np.flatnonzero(r[q] < cutoff)) - {i}
        got = J[start[q] : start[q + 1]]
        assert len(got) == len(set(got)) and set(got) == want
    s2, J2 = neighbours_of(src, Y, L, cutoff)
    assert np.array_equal(s2, start) and np.array_equal(J2, J)


@pytest.mark.parametrize("big", [1.5, 0.5])  # two classes (1.5 > 2 x 0.3), and one
@pytest.mark.parametrize("box", [40.0, 9.0])  # cells, and the all-pairs path
def test_pairs_within_radii_is_the_filtered_list(box, big):
    """The pairs closer than factor (a_i + a_j) + margin, sorted by (i, j): the same arrays
    as listing every pair within the largest reach and filtering."""
    from squirmsim.fcm.neighbours import pairs_within_radii
    from squirmsim.fcm.periodic import min_image

    rng = np.random.default_rng(8)
    n = 300 if box > 10 else 60
    Y = rng.uniform(0, box, (n, 3))
    radii = np.where(rng.random(n) < 0.1, big, 0.3)
    radii[:2] = big
    Y[1] = (Y[0] + [1.0, 0.0, 0.0]) % box  # a pair of the large class, across the edge or not
    L = np.full(3, box)
    margin = 0.2
    reach = 1.1 * 2 * radii.max() + margin
    I0, J0 = pairs_within(Y, L, reach)
    d = min_image(Y[I0] - Y[J0], L)
    keep = np.sqrt((d * d).sum(axis=1)) < 1.1 * (radii[I0] + radii[J0]) + margin
    order = np.lexsort((J0[keep], I0[keep]))
    I, J = pairs_within_radii(Y, L, radii, 1.1, margin)
    assert np.array_equal(I, I0[keep][order]) and np.array_equal(J, J0[keep][order])
    # and the set against a brute force over every pair (independent of the cell list)
    d = min_image(Y[:, None, :] - Y[None, :, :], L)
    close = np.sqrt((d * d).sum(-1)) < 1.1 * (radii[:, None] + radii[None, :]) + margin
    want = {(i, j) for i, j in zip(*np.nonzero(np.triu(close, 1)))}
    assert set(zip(I.tolist(), J.tolist())) == want
    assert (radii[I] != radii[J]).any() and ((radii[I] == big) & (radii[J] == big)).any()
    assert 0 < I.size < I0.size  # the filter keeps some and drops some: the test has teeth


@pytest.mark.parametrize(
    "L,n,big",
    [
        ([12.0, 30.0, 18.0], 400, 1.5),  # a box of unequal edges, two classes
        (6.9, 80, 0.5),  # exactly 3 cells an axis for the one class: the wrap in every direction
        (8.0, 60, 1.2),  # the large class's cells at 3 an axis
    ],
)
def test_pairs_within_radii_wraps_like_the_brute_force(L, n, big):
    """The cell searches read each neighbouring cell's particles at the image next to the
    cell (a shift, not a minimum image per pair): against all 27 images of every pair, for
    positions unwrapped far outside the box, on edges that hold exactly 3 cells."""
    from squirmsim.fcm.neighbours import LARGE_RADIUS_FACTOR, _one_class_pairs, pairs_within_radii

    rng = np.random.default_rng(n)
    box = np.broadcast_to(np.asarray(L, float), (3,)).copy()
    radii = np.where(rng.random(n) < 0.1, big, 0.3)
    Y = rng.uniform(-3, 4, (n, 3)) * box
    Y[0], Y[1] = 1e-13 * box, box * (1 - 1e-16)  # on the cell boundaries at the box's edge
    factor, margin = 1.1, 0.25
    shifts = np.array(list(itertools.product((-1, 0, 1), repeat=3))) * box
    Yw = np.mod(Y, box)
    d = np.linalg.norm(Yw[:, None, None, :] - Yw[None, :, None, :] + shifts[None, None], axis=-1).min(axis=2)
    close = d < factor * (radii[:, None] + radii[None, :]) + margin
    want = set(zip(*(x.tolist() for x in np.nonzero(np.triu(close, 1)))))
    I, J = pairs_within_radii(Y, box, radii, factor, margin)
    got = list(zip(I.tolist(), J.tolist()))
    assert len(got) == len(set(got)) and set(got) == want and len(want) > 20
    assert got == sorted(got)
    # the layouts the parameters claim (one class's cells, capped as the search caps them)
    small = radii <= LARGE_RADIUS_FACTOR * radii.min()
    reach = factor * 2 * radii[small].max() + margin
    cells = np.maximum(3, np.minimum(cell_counts(box, reach, small.sum()), int(max(3.0, (small.sum() / 2) ** (1 / 3)))))
    assert cells.min() >= 3 and (L != 6.9 or np.all(cells == 3))
    Is, Js = _one_class_pairs(Y[small], box, radii[small], factor, margin)
    assert Is.size == len({p for p in want if small[p[0]] and small[p[1]]})
