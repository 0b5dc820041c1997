"""Where the fast step goes, and the kernel choices behind it, in one process.

    PYTHONPATH=. python benchmarks/fast_kernels.py [scene] [--steps 40] [--tracers N] [--parts 1234]

1. The step, every FFT and Numba kernel call timed by wrapping it (ms a step, by kernel
   and grid), after a few warm steps: the breakdown in docs/fast_method.md.
2. The gathers: gather_planes (plane items) against gather_moments (by particle) for the
   tracers (V) and the large particles (V and M), the scalar kernels, and for the tracers
   gather_velocities (V alone in four lanes, their supports' plane order: the path they
   take with enough of them), caches flushed before each.
3. r2c float32 transforms of one component, 1 thread, FFTW_MEASURE: ns a point by size
   (why the fast grid takes sizes of factors 2 and 3).
4. Slab transforms of 3 components on 2 workers, forward + backward, 1 or 2 slabs a
   component (why small grids get two).
Medians of repeated calls; a shared machine moves them by ~20 %.
"""

from __future__ import annotations

import argparse
import collections
import time

import numpy as np
import pyfftw

from squirmsim import rng
from squirmsim.fcm import dense_rigidity, engine, fast, fast_pairs, kernels, neighbours, noise, split_rigidity, stokes
from squirmsim.physics import steric
from squirmsim.scene import load_scene
from squirmsim.simulation import Simulation

_FLUSH = np.ones(40_000_000)


def median_ms(fn, n=20, flush=False):
    fn()
    ts = []
    for _ in range(n):
        if flush:
            _FLUSH.sum()
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(ts))


def wrap(T, C, mod, name, key):
    f = getattr(mod, name, None)
    if f is None:  # a kernel of another revision than this script's
        return

    def g(*a, **k):
        t0 = time.perf_counter()
        r = f(*a, **k)
        kk = (name,) + key(*a)
        T[kk] += time.perf_counter() - t0
        C[kk] += 1
        return r

    setattr(mod, name, g)


def install_timers():
    """Wrap every kernel and slab transform (before the engines are built: they bind the
    transforms' methods). Returns the (time, count) tallies, keyed by kernel and grid."""
    T, C = collections.defaultdict(float), collections.Counter()
    for mod, name, key in (
        (kernels, "gather_planes", lambda *a: (a[0].shape[1],)),
        (kernels, "gather_moments", lambda *a: (a[0].shape[1], a[3].size)),
        (kernels, "spread_idx", lambda *a: (a[0].shape[1],)),
        (kernels, "project_stokes", lambda *a: (a[0].shape[1],)),
        (kernels, "gaussian_tables", lambda *a: ()),
        (kernels, "index_tables", lambda *a: ()),
        (kernels, "plane_lists", lambda *a: ()),
        (dense_rigidity, "_fill", lambda *a: (a[0].shape[0],)),
        (split_rigidity, "_near_blocks", lambda *a: ()),
        (split_rigidity, "_tabulated_near_blocks", lambda *a: ()),
        (split_rigidity, "_near_apply", lambda *a: ()),
        (split_rigidity, "pairs_within", lambda *a: ()),
        (noise, "draw_colour", lambda *a: (a[0].shape[1],)),
        (fast, "_filter_into", lambda *a: (a[0].shape[1],)),
        (fast, "_filter", lambda *a: (a[0].shape[1],)),
        (neighbours, "_forward_cell_pairs", lambda *a: ()),
        (neighbours, "_grid_neighbours_of", lambda *a: ()),
        (kernels, "gather_velocities", lambda *a: (a[0].shape[0], a[1].size)),
        (kernels, "interleave_components", lambda *a: (a[0].shape[1],)),
        (kernels, "gather_moments_lanes", lambda *a: (a[0].shape[0], a[1].size)),
        (kernels, "spread_lanes", lambda *a: (a[0].shape[0],)),
        (kernels, "deinterleave_components", lambda *a: (a[0].shape[0],)),
        (neighbours, "_large_neighbours", lambda *a: ()),
        (neighbours, "_large_pairs", lambda *a: ()),
        (neighbours, "_counting_sort", lambda *a: ()),
        (fast_pairs, "_listed_corrections", lambda *a: ()),
        (fast_pairs, "_source_corrections", lambda *a: ()),
        (fast_pairs, "_gathered_corrections", lambda *a: ()),
        (fast_pairs, "_tables", lambda *a: ()),
        (steric, "_advance", lambda *a: ()),
        (steric, "_barrier", lambda *a: ()),
        (rng, "fill_normal", lambda *a: (a[0].size,)),
    ):
        wrap(T, C, mod, name, key)

    def timed(f, name):
        def g(self):
            t0 = time.perf_counter()
            f(self)
            kk = (name, self._stages_fwd[0][0][0].input_shape[1])  # the grid's edge
            T[kk] += time.perf_counter() - t0
            C[kk] += 1

        return g

    stokes.SlabTransforms.forward = timed(stokes.SlabTransforms.forward, "forward")
    stokes.SlabTransforms.backward = timed(stokes.SlabTransforms.backward, "backward")
    return T, C


def step_profile(sim, steps, T, C):
    sim.step(3)
    T.clear()
    C.clear()
    t0 = time.perf_counter()
    sim.step(steps)
    total = (time.perf_counter() - t0) / steps
    print(f"step {1e3 * total:.1f} ms ({steps} steps, every call below wrapped)")
    acc = 0.0
    for k in sorted(T, key=lambda k: -T[k]):
        acc += T[k]
        print(f"  {str(k):34s} {C[k] / steps:5.1f} a step  {1e3 * T[k] / steps:6.2f} ms a step")
    print(f"  accounted {1e3 * acc / steps:.1f} ms a step; the rest is Python and small NumPy work")


def gathers(sim):
    e = sim.model.engine
    c, g = e.coarse, e.groups[0].fcm
    u = np.random.default_rng(0).random(c.stokes.real.shape).astype(c.stokes.real_dtype)
    noM = np.zeros(g.N, bool)
    c_V = np.zeros(c.N, bool)
    c_V[: e.il.size] = True
    pay = engine.LANE_POINTS
    for name, fcm, needV, needM in (("tracers, V", g, np.ones(g.N, bool), noM), ("large, V+M", c, c_V, c_V)):
        engine.LANE_POINTS = np.inf  # the scalar kernels (gather_moments, not its lanes)
        plane = fcm.gather_by_particle
        fcm.gather_by_particle = False
        t_planes = median_ms(lambda: fcm.average(u, needV=needV, needM=needM), flush=True)
        fcm.gather_by_particle = True
        t_part = median_ms(lambda: fcm.average(u, needV=needV, needM=needM), flush=True)
        fcm.gather_by_particle = plane
        line = f"  {name:12s} gather_planes {t_planes:.2f} ms   gather_moments {t_part:.2f} ms"
        if fcm is g:  # the tracers' path: V alone, in their supports' plane order
            order = g._by_plane
            t_old = median_ms(lambda: g._gather_by_particle(u, None, order, noM), flush=True)
            engine.LANE_POINTS = 0.0
            t_vel = median_ms(lambda: g.average_velocity(u), flush=True)
            line += (
                f"   in plane order: gather_moments {t_old:.2f} ms, gather_velocities in four lanes"
                f" (interleaving included) {t_vel:.2f} ms (ratio {t_old / t_vel:.2f})"
            )
        engine.LANE_POINTS = pay
        print(line + "  (caches flushed)")


def transform_sizes():
    for n in (54, 56, 60, 64, 70, 72, 75, 80):
        a = pyfftw.empty_aligned((n, n, n), "float32")
        b = pyfftw.empty_aligned((n, n, n // 2 + 1), "complex64")
        plan = pyfftw.FFTW(a, b, axes=(0, 1, 2), threads=1, flags=("FFTW_MEASURE",))
        a[...] = np.random.default_rng(1).random(a.shape)
        t = median_ms(plan, n=40)
        print(f"  {n}³: {t:.2f} ms, {1e6 * t / n**3:.2f} ns a point")


def slabs(rounds=300):
    """Both slab counts of both grids, interleaved round by round (a load change moves all)."""
    tr = {}
    before = stokes.slab_count
    for n in (54, 72):
        for count in (1, 2):
            stokes.slab_count = lambda shape, k=count: k
            try:
                real = pyfftw.empty_aligned((3, n, n, n), "float32")
                spec = pyfftw.empty_aligned((3, n, n, n // 2 + 1), "complex64")
                tr[n, count] = stokes.SlabTransforms(real, spec, 2)
            finally:
                stokes.slab_count = before
            real[...] = np.random.default_rng(2).random(real.shape)
    ts = {k: [] for k in tr}
    for _ in range(rounds):
        for k, t in tr.items():
            t0 = time.perf_counter()
            t.forward()
            t.backward()
            ts[k].append(1e3 * (time.perf_counter() - t0))
    for n in (54, 72):
        a, b = (np.array(ts[n, c]) for c in (1, 2))
        print(
            f"  {n}³: 1 slab {np.median(a):.2f} ms (min {a.min():.2f}), 2 slabs {np.median(b):.2f} ms "
            f"(min {b.min():.2f}) (forward + backward, 3 components, {rounds} rounds interleaved)"
        )
    for t in tr.values():
        t.close()


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("scene", nargs="?", default="configs/paper/phi_2.2.toml")
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--tracers", type=int, default=None, help="override the tracer count")
    ap.add_argument("--parts", default="1234", help="which of the parts to run, e.g. 2")
    a = ap.parse_args()
    over = ["output.path=/tmp/fast_kernels.h5", 'solver.method="fast"', 'solver.fft_planning="measure"']
    if a.tracers:
        over.append(f"species.tracer.count={a.tracers}")
    T, C = install_timers()
    sim = Simulation(load_scene(a.scene, over), threads=2)
    print(f"# {a.scene}, fast grid {sim.model.engine.grid}, {sim.model.N} particles, 2 threads")
    if "1" in a.parts:
        print("1. the step")
        step_profile(sim, a.steps, T, C)
    if "2" in a.parts:
        print("2. gathers")
        sim.step(1)
        gathers(sim)
    if "3" in a.parts:
        print("3. r2c float32, one component, 1 thread")
        transform_sizes()
    if "4" in a.parts:
        print("4. slab transforms, 2 workers")
        slabs()


if __name__ == "__main__":
    main()
