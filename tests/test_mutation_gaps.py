"""Tests for the blind spots that hand-planted bugs showed (issue 22, item 4;
benchmarks/mutants.py runs the mutants, benchmarks/results/mutants.md has the table).

* A pressed pair across the periodic boundary is sub-stepped exactly like the same pair
  in the middle of the box (ContactSubsteps' pair filter needs the minimum image).
* The barrier's range R = range (a_i + a_j) in the force law: zero just beyond R, the
  closed form just inside it, and the pressed pair's balance distance moves with it,
  for ranges other than the default (through both the explicit barrier and the
  sub-stepped one).

All deterministic and fast: no solve, only the barrier and its sub-steps.
"""

import math

import numpy as np
import pytest

from squirmsim.physics.steric import Barrier, ContactSubsteps, contact_relaxation_rate

ETA = 1.0e-3
MU1 = 1.0 / (6.0 * math.pi * ETA)  # Stokes mobility of a unit sphere
STRENGTH = 10.0
PUSH = 2.0  # the external force pressing each pair together


def _law(r, s, R, fref, scale):
    """|F| of the barrier (model.md §4) at distance r: F_ref scale q^4 r / s, q = (R² - r²)/(R² - s²)."""
    if r >= R:
        return 0.0
    q = (R * R - r * r) / (R * R - s * s)
    return fref * scale * q**4 * r / s


def _balance(s, R, fref, F):
    """The distance where the barrier balances the push F (|F_b| decreases on (s, R))."""
    lo, hi = 0.6 * s, R
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _law(mid, s, R, fref, 1.0) > F else (lo, mid)
    return 0.5 * (lo + hi)


def _press(Y0, box, steps, dt, range_factor=1.1, radii=(1.0, 1.0)):
    """A pair pushed together by opposite forces PUSH, sub-stepped: positions after
    each step, sub-steps of each step, and the smallest r / (a_i + a_j) met."""
    radii = np.asarray(radii, float)
    bar = Barrier(radii, box, strength=STRENGTH, range_factor=range_factor)
    cs = ContactSubsteps(bar, ETA)
    mob = 1.0 / (6.0 * math.pi * ETA * radii)
    Y = np.array(Y0, float)
    d = Y[1] - Y[0]
    d -= box * np.floor(d / box + 0.5)
    n = d / np.linalg.norm(d)
    V = np.array([PUSH * mob[0] * n, -PUSH * mob[1] * n])  # the external forces' velocities
    traj, subs, worst = [], [], np.inf
    for _ in range(steps):
        Fb = bar.forces(Y)
        Yn, moved = cs.advance(Y, V + mob[:, None] * Fb, dt, Fb)
        # the velocity it returns (the trajectory file's) is the one that moved the pair
        np.testing.assert_allclose(Yn - Y, dt * moved, rtol=0, atol=1e-12 * float(box.max()))
        Y = Yn
        traj.append(Y.copy())
        subs.append(cs.substeps)
        d = Y[1] - Y[0]
        d -= box * np.floor(d / box + 0.5)
        worst = min(worst, np.linalg.norm(d) / radii.sum())
    return np.array(traj), np.array(subs), worst, cs


L = 20.0
BOX = np.array([L, L, L])
MIDDLE = np.array([[10.0, 10.0, 10.0], [12.15, 10.0, 10.0]])  # 1.075 (a_i + a_j) apart, within range
DIAGONAL = np.array([[10.0, 10.0, 10.0], [11.24, 11.24, 11.24]])  # 1.074 (a_i + a_j) along (1, 1, 1)


@pytest.mark.parametrize(
    "pair,shift",
    [
        (MIDDLE, np.array([-11.075, 0.0, 0.0])),  # straddles x = 0: at x = L - 1.075 and x = 1.075
        (MIDDLE, np.array([-11.075, 3.3, -7.9])),
        (DIAGONAL, np.full(3, -10.62)),  # straddles the corner: every axis wraps
    ],
    ids=["x-boundary", "x-boundary-offset", "corner"],
)
def test_pressed_pair_across_the_boundary_is_substepped_as_in_the_middle(pair, shift):
    """Translation invariance of the sub-stepped barrier: the pair placed across the
    periodic boundary (wrapped positions, so only the minimum image finds it within
    range) follows, shifted back, the trajectory of the pair in the middle of the box to
    round-off, takes the same sub-steps (several per step: dt is 10x the explicit
    bound) and never comes closer than contact. Without the minimum image in the pair
    filter the boundary pair is not sub-stepped: it jumps by the explicit step and
    overlaps or oscillates."""
    rate = contact_relaxation_rate(1.0, 1.0, 1.0, STRENGTH, 1.1, ETA)
    dt = 10.0 / rate
    ref, ref_subs, ref_worst, _ = _press(pair, BOX, 15, dt)
    wrapped = pair + shift
    wrapped -= BOX * np.floor(wrapped / BOX)
    d = wrapped[1] - wrapped[0]
    assert np.any(np.abs(d) > 0.5 * L)  # the plain difference is the far image
    got, subs, worst, _ = _press(wrapped, BOX, 15, dt)
    back = got - shift
    delta = back - ref
    delta -= BOX * np.floor(delta / BOX + 0.5)  # the same point, whatever image it is in
    assert np.max(np.abs(delta)) < 1e-11 * L, np.max(np.abs(delta))
    assert np.array_equal(subs, ref_subs), (subs, ref_subs)
    assert ref_subs.min() > 1
    assert worst > 1.0 and ref_worst > 1.0, (worst, ref_worst)
    assert abs(worst - ref_worst) < 1e-11


@pytest.mark.parametrize("range_factor", [1.05, 1.1, 1.3, 1.6])
@pytest.mark.parametrize(
    "radii,big",
    [((1.0, 1.0), None), ((2.5, 2.5), None), ((1.0, 2.5), None), ((1.0, 1.0), 5.0), ((1.0, 2.5), 5.0)],
    ids=["equal", "equal-large", "unequal", "equal-with-larger", "unequal-with-larger"],
)
def test_barrier_force_starts_at_its_range(range_factor, radii, big):
    """F = 0 just beyond R = range (a_i + a_j) and the closed form just inside it (and
    deeper in), through the explicit barrier (Barrier.forces) and the sub-stepped one
    (ContactSubsteps' step-averaged force of a pair held still). A pair of the largest
    particles is the one whose range is the neighbour search's cut-off; a third, larger
    particle far away (`big`) sets a_ref, so s_ij = min(a_i, a_j) / a_ref < 1."""
    a = np.asarray(radii, float)
    s = a.sum()
    R = range_factor * s
    a_ref = a.max() if big is None else big
    box = np.full(3, 20.0 * R)
    radii_all = a if big is None else np.array([a[0], a[1], big])
    bar = Barrier(radii_all, box, strength=STRENGTH, range_factor=range_factor)
    scale = a.min() / a_ref
    direction = np.array([2.0, -1.0, 2.0]) / 3.0
    for r, inside in [(R * (1 + 1e-9), False), (R * (1 - 1e-3), True), (R * (1 - 0.05), True), (1.02 * s, True)]:
        Y = np.array([[1.0, 1.0, 1.0], [1.0, 1.0, 1.0] + r * direction, [0.5 * box[0]] * 3])[: len(radii_all)]
        F = bar.forces(Y)
        want = _law(r, s, R, STRENGTH, scale)
        assert (want > 0) == inside
        np.testing.assert_allclose(F[1], want * direction, rtol=1e-10, atol=1e-300)
        np.testing.assert_allclose(F[0], -want * direction, rtol=1e-10, atol=1e-300)
        # the sub-stepped barrier: a pair at rest (V = 0, F0 = its own force) barely moves
        # in a tiny step, so the step's mean force is the force at r to O(dt²)
        cs = ContactSubsteps(bar, ETA)
        rate = contact_relaxation_rate(a[0], a[1], a_ref, STRENGTH, range_factor, ETA)
        cs.advance(Y, np.zeros_like(Y), 1e-6 / rate, F)
        np.testing.assert_allclose(cs.mean_force[1], want * direction, rtol=1e-8, atol=1e-300)


@pytest.mark.parametrize("range_factor", [1.05, 1.25, 1.5])
def test_pressed_pair_balance_distance_moves_with_the_range(range_factor):
    """A pair pressed by PUSH settles where F_ref q^4 r / s = PUSH: a distance that grows
    with the range as the closed form says (r* = 2.034, 2.070, 2.186, 2.410 for
    range 1.05, 1.1, 1.25, 1.5 at F_ref = 10, F = 2, a = 1), reached by sub-steps at a
    time step 10x beyond the explicit bound of that range."""
    s = 2.0
    R = range_factor * s
    start = 0.5 * (_balance(s, R, STRENGTH, PUSH) + R)  # between the balance and the edge
    Y0 = np.array([[10.0, 10.0, 10.0], [10.0 + start, 10.0, 10.0]])
    rate = contact_relaxation_rate(1.0, 1.0, 1.0, STRENGTH, range_factor, ETA)
    traj, subs, worst, cs = _press(Y0, BOX, 30, 10.0 / rate, range_factor=range_factor)
    r = traj[-1, 1, 0] - traj[-1, 0, 0]
    want = _balance(s, R, STRENGTH, PUSH)
    assert abs(r - want) < 1e-6 * s, (r, want)
    assert subs.max() > 1 and worst > 1.0
    # at the balance the step-averaged barrier force (what the next solve carries) is the push
    np.testing.assert_allclose(cs.mean_force[1], [PUSH, 0.0, 0.0], rtol=1e-5, atol=1e-5 * PUSH)
    np.testing.assert_allclose(cs.mean_force[0], [-PUSH, 0.0, 0.0], rtol=1e-5, atol=1e-5 * PUSH)
    # the default range's balance is elsewhere: the test sees the range
    assert abs(want - _balance(s, 1.1 * s, STRENGTH, PUSH)) > 0.02


def _approach(r0, relative_step, steps=10):
    """Two unit spheres pressed together from r0 by PUSH at a dt that closes relative_step
    of their gap a step (no barrier force at the start): distances after each step."""
    Y0 = np.array([[10.0, 10.0, 10.0], [10.0 + r0, 10.0, 10.0]])
    dt = relative_step / (2.0 * PUSH * MU1)
    traj, subs, worst, _ = _press(Y0, BOX, steps, dt)
    return traj[:, 1, 0] - traj[:, 0, 0], subs, worst


def test_pair_entering_the_range_during_a_step_is_substepped_from_its_start():
    """A pair 0.04 (a_i + a_j) beyond the barrier's range, closing 0.4 radii a step (the
    preflight allows 1; dt 37x the explicit bound): the pair filter's margin for the
    step's motion lists it, so it is sub-stepped from the start of the step, stops at
    the force balance from above (never deeper) and stays there. Without the margin it
    jumps 0.4 into the barrier, past the balance, in one explicit move."""
    s, R = 2.0, 2.2
    r, subs, worst = _approach(R + 0.04 * s, 0.4)
    want = _balance(s, R, STRENGTH, PUSH)
    assert subs[0] > 1
    assert r.min() > want - 1e-6 * s, (r.min(), want)
    assert abs(r[-1] - want) < 1e-6 * s, (r[-1], want)
    assert worst > 1.0


@pytest.mark.parametrize("gap, speed", [(0.055, 0.4), (0.065, 0.4), (0.075, 0.4), (0.075, 0.8), (0.3, 0.8)])
def test_pair_from_beyond_the_stiffness_band_is_resolved(gap, speed):
    """A pair 0.075 (a_i + a_j) beyond the range (outside the band range + 0.05 where the
    contact stiffness sets the sub-step), closing 0.8 radii a step (the preflight allows
    1): it stops at the force balance from above, as the pair above does. Before the
    sub-steps were cut at the time such a pair reaches the range (`_entry_time`), it got
    one sub-step of the whole dt and was thrown apart to r = 3.4, beyond its start."""
    s, R = 2.0, 2.2
    r, subs, worst = _approach(R + gap * s, speed)
    want = _balance(s, R, STRENGTH, PUSH)
    assert r.min() > want - 1e-6 * s, (r.min(), want)
    assert abs(r[-1] - want) < 1e-6 * s, (r[-1], want)
