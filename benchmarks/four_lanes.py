"""The gathers and spreads in four lanes (fcm.lanes: kernels.gather_velocities for the
tracers, gather_moments_lanes for the large particles, spread_lanes, where
engine.LANE_POINTS and SPREAD_LANE_POINTS say they pay) against the revision's scalar
kernels on the planar fields, alternated in one process.

    PYTHONPATH=. python benchmarks/four_lanes.py configs/paper/phi_2.2.toml [--tracers 12550]
        [--threads 2] [--rev 3d56932] [--rounds 10] [--steps 5] [--bits N] [--set key=value ...]

1. The kernels, on captured calls, alternated --rounds x 5 times, and whether they agree
   bit for bit: (a, with --tracers) the step's last tracer gather, the revision's kernel
   on the planar flow against this tree's interleaving plus its kernel; (b) the last
   gather_moments call of each grid, with and without a background, against the
   interleaving plus gather_moments_lanes (whichever LANE_POINTS would pick); (c) the
   last spread of each grid and forced count, spread_idx against spread_lanes (zeroing and
   the pass back to planar components included in each).
2. The step: the same Simulation, "before" with engine.FCM.average_velocity swapped for the
   revision's and LANE_POINTS and SPREAD_LANE_POINTS infinite (gather_moments and
   spread_idx everywhere else), in
   alternated blocks of --steps steps; medians and the median of the rounds' ratios. The
   versions give the same bits (tests/test_speed.py::
   test_gathers_by_particle_match_the_plane_items), so the blocks integrate one trajectory.

--bits N: instead, N steps from the scene's start with each version in a Simulation of its
own, and whether their positions agree bit for bit (end to end: random flow, barrier, warm start).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from benchmarks.revisions import captured_call, module_at
from squirmsim.fcm import engine, kernels
from squirmsim.scene import load_scene
from squirmsim.simulation import Simulation

LANES_PAY = (engine.LANE_POINTS, engine.LANE_POINTS_BACKGROUND)
SPREAD_PAY = engine.SPREAD_LANE_POINTS


def scalar_average_velocity(old):
    """The revision's FCM.average_velocity: its kernel `old` (u, b, useb, sel, idx, m, tabD, dV, V)."""

    def average_velocity(self, u, background=None):
        self._check_active(np.ones(self.N, bool))
        if self._by_plane is None:
            keys = self._start[:, 0] * self.stokes.grid[1] + self._start[:, 1]
            low = int(keys.min(initial=0))
            self._by_plane = kernels.stable_order(keys - low, int(keys.max(initial=0)) - low + 1)
        V = np.zeros((self.N, 3))
        b = u if background is None else background
        old(u, b, background is not None, self._by_plane, self._idx, self.m, self._tabD, self.stokes.cell_volume, V)
        return V

    return average_velocity


def _alternate(before, after, rounds):
    before(), after()
    times = {"before": [], "after": []}
    for _ in range(rounds):
        for k, f in (("before", before), ("after", after)):
            t0 = time.perf_counter()
            f()
            times[k].append(time.perf_counter() - t0)
    b, f = np.array(times["before"]), np.array(times["after"])
    return 1e3 * np.median(b), 1e3 * np.median(f), float(np.median(f / b))


def tracer_kernel_ab(old, a, sets):
    """Part 1a: the tracers' captured call, old kernel against interleave + new kernel."""
    fcm, u = captured_call(engine.FCM, "average_velocity", a.scene, sets, 3, "/tmp/four_lanes.h5")[:2]
    sel, idx, m, tab, dV = fcm._by_plane, fcm._idx, fcm.m, fcm._tabD, fcm.stokes.cell_volume
    w = np.empty(u.shape[1:] + (4,), u.dtype)
    Vo, Vn = np.zeros((fcm.N, 3)), np.zeros((fcm.N, 3))

    def before():
        old(u, u, False, sel, idx, m, tab, dV, Vo)

    def after():
        kernels.interleave_components(u, u, False, w)
        kernels.gather_velocities(w, sel, idx, m, tab, dV, Vn)

    tb, ta, r = _alternate(before, after, 5 * a.rounds)
    print(f"1a. the tracers' gather: {fcm.N} particles, grid {u.shape[1:]} {u.dtype}, {5 * a.rounds} rounds")
    print(f"   before {tb:.2f} ms  after (interleave + gather) {ta:.2f} ms  after / before {r:.3f}")
    print(f"   the same V bit for bit: {np.array_equal(Vo, Vn)}")


def moment_kernel_ab(a, sets):
    """Part 1b: the last gather_moments call of each grid (with and without a background)
    of 3 steps run on the scalar path, against interleave + gather_moments_lanes."""
    calls = {}
    real = kernels.gather_moments

    def spy(*args):
        sel, nV, nM = args[3], args[10], args[11]
        if nM[sel].any():  # V alone is the tracers' (1a: they take gather_velocities)
            key = (args[0].shape[1:], bool(args[2]), sel.size, bool(nV[sel].any()))
            calls[key] = tuple(x.copy() if isinstance(x, np.ndarray) else x for x in args)
        return real(*args)

    kernels.gather_moments, engine.LANE_POINTS, engine.LANE_POINTS_BACKGROUND = spy, np.inf, np.inf
    try:
        Simulation(load_scene(a.scene, ["output.path=/tmp/four_lanes.h5", *sets]), threads=a.threads).step(3)
    finally:
        kernels.gather_moments, engine.LANE_POINTS, engine.LANE_POINTS_BACKGROUND = real, *LANES_PAY
    what = "scalar gather_moments with its prefetch against the lanes"
    print(f"1b. the large particles' gathers ({what}), {5 * a.rounds} rounds")
    for (grid, useb, _, _), c in calls.items():
        u, b, _, sel, idx, m, tabD, tabT, dist, sigT, nV, nM, dV, V, M, ahead = c
        w = np.empty(grid + (4,), np.float64 if useb else u.dtype)
        out = [np.zeros_like(x) for x in (V, M, V, M)]
        tables = (sel, idx, m, tabD, tabT, dist, sigT, nV, nM, dV)

        def before():
            real(u, b, useb, *tables, out[0], out[1], ahead)

        def after():
            kernels.interleave_components(u, b, useb, w)
            kernels.gather_moments_lanes(w, *tables, out[2], out[3])

        tb, ta, r = _alternate(before, after, 5 * a.rounds)
        points = int(np.prod(2 * m[sel] + 1, axis=1).sum()) / np.prod(grid)
        same = np.array_equal(out[0], out[2]) and np.array_equal(out[1], out[3])
        print(
            f"   grid {grid[0]}, background {useb}: {sel.size} particles"
            f" (V {int(nV[sel].sum())}, M {int(nM[sel].sum())}),"
            f" {points:.2f} support points a grid point: before {tb:.2f} ms  after {ta:.2f} ms  after / before {r:.3f};"
            f" the same V, M bit for bit: {same}"
        )


def spread_kernel_ab(a, sets):
    """Part 1c: the last spread_idx call of each grid and forced count of 3 steps run on the
    scalar path, against spread_lanes, each with its zeroing and spread_lanes with its pass back."""
    calls = {}
    real = kernels.spread_idx

    def spy(*args):
        used = args[15] | args[16] | args[17]
        calls[args[0].shape[1:], int(used.sum())] = tuple(x.copy() if isinstance(x, np.ndarray) else x for x in args)
        return real(*args)

    kernels.spread_idx, engine.SPREAD_LANE_POINTS = spy, np.inf
    try:
        Simulation(load_scene(a.scene, ["output.path=/tmp/four_lanes.h5", *sets]), threads=a.threads).step(3)
    finally:
        kernels.spread_idx, engine.SPREAD_LANE_POINTS = real, SPREAD_PAY
    print(f"1c. the spreads (spread_idx against spread_lanes), {5 * a.rounds} rounds")
    for (grid, used), c in sorted(calls.items()):
        out, rest = c[0], c[1:]
        w = np.empty(grid + (4,), out.dtype)
        planar, lanes = np.zeros_like(out), np.zeros_like(out)

        def before():
            kernels.zero(planar)
            real(planar, *rest)

        def after():
            kernels.zero(w)
            kernels.spread_lanes(w, *rest)
            kernels.deinterleave_components(w, lanes)

        tb, ta, r = _alternate(before, after, 5 * a.rounds)
        m, on = rest[4], rest[14] | rest[15] | rest[16]
        points = int(np.prod(2 * m[on] + 1, axis=1).sum()) / np.prod(grid)
        print(
            f"   grid {grid[0]}, {used} forced, {points:.2f} support points a grid point: before {tb:.2f} ms"
            f"  after {ta:.2f} ms  after / before {r:.3f}; the same bits: {np.array_equal(planar, lanes)}"
        )


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("scene")
    ap.add_argument("--tracers", type=int, default=None)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--rev", default="3d56932", help="the revision before the change")
    ap.add_argument("--rounds", type=int, default=10)
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--set", dest="sets", action="append", default=[])
    ap.add_argument("--bits", type=int, default=0, help="compare N steps' positions instead of timing")
    a = ap.parse_args()
    import numba

    numba.set_num_threads(a.threads)
    old = module_at(a.rev, "squirmsim/fcm/kernels.py").gather_velocities
    sets = ['solver.method="fast"', *a.sets]
    if a.tracers:
        sets.append(f"species.tracer.count={a.tracers}")
    versions = {
        "before": (scalar_average_velocity(old), np.inf, np.inf, np.inf),
        "after": (engine.FCM.average_velocity, *LANES_PAY, SPREAD_PAY),
    }

    def use(k):
        f, engine.LANE_POINTS, engine.LANE_POINTS_BACKGROUND, engine.SPREAD_LANE_POINTS = versions[k]
        engine.FCM.average_velocity = f

    out = ["output.path=/tmp/four_lanes.h5", *sets]
    if a.bits:
        end = []
        for k in versions:
            use(k)
            run = Simulation(load_scene(a.scene, out), threads=a.threads)
            run.step(a.bits)
            end.append(run.positions().copy())
        use("after")
        same = np.array_equal(*end)
        what = f"{a.scene} {' '.join(a.sets)} {a.bits} steps, {a.threads} thread(s)"
        print(f"{what}: the same positions bit for bit: {same}")
        return
    print(f"# {a.scene} {' '.join(sets[1:])}: {a.threads} thread(s), before = {a.rev}")
    if a.tracers:
        tracer_kernel_ab(old, a, sets)
    moment_kernel_ab(a, sets)
    spread_kernel_ab(a, sets)
    sim = Simulation(load_scene(a.scene, out), threads=a.threads)
    for k in versions:  # compile both, warm the predictor
        use(k)
        sim.step(2)
    times = {k: [] for k in versions}
    for _ in range(a.rounds):
        for k in versions:
            use(k)
            t0 = time.perf_counter()
            sim.step(a.steps)
            times[k].append((time.perf_counter() - t0) / a.steps)
    use("after")
    b, f = np.array(times["before"]), np.array(times["after"])
    print(f"2. the step: {a.rounds} rounds of {a.steps} steps")
    print(f"   before median {1e3 * np.median(b):.2f} ms a step  after median {1e3 * np.median(f):.2f} ms a step")
    print(f"   after / before: {np.median(f / b):.3f} (median of the rounds' ratios)")


if __name__ == "__main__":
    main()
