"""Measured plans' slabs on the caller's thread alone against a pool of two workers, by grid.

    PYTHONPATH=. python benchmarks/serial_slabs.py [--rounds 200]
    PYTHONPATH=. python benchmarks/serial_slabs.py --scene configs/paper/phi_15.toml [--rounds 10] [--steps 5]
    PYTHONPATH=. python benchmarks/serial_slabs.py --whole [--rounds 60]

For each grid edge, the same SlabTransforms (the same slabs, the same plans) built twice:
with its slabs dealt to two workers and with them all on the caller's thread
(stokes.SERIAL_SLAB_POINTS set around the build). A forward and a backward transform of 3
float32 components, the variants alternated round by round so that a change of the
machine's load moves both; medians. Sets stokes.SERIAL_SLAB_POINTS.

--scene: instead, the scene's fast step (2 threads, measured plans) with the slabs of its
grids up to SERIAL_SLAB_POINTS on the caller's thread against the same plans dealt to the
pool, in alternated blocks of --steps steps of one Simulation (one trajectory: the plans
and so the bits are the same, which a second pair of Simulations, one each way, checks
over the same number of steps).

--whole: instead, FFTW's own threaded plan of the whole (3, n, n, n) float32 transform
(FFTW_MEASURE, two threads) against the slab pool of two workers, alone, alternated, at
the two-slab sizes: the experiment of 55a731c (removed at 902b1fc), whose speed alone did
not carry into the step.
"""

from __future__ import annotations

import argparse
import gc
import time

import numpy as np
import pyfftw

import squirmsim  # noqa: F401  (the OpenMP waiting policy squirmsim sets on import)
from squirmsim.fcm import stokes

EDGES = (24, 32, 40, 48, 56, 72)


def build(n, serial):
    real = pyfftw.empty_aligned((3, n, n, n), "float32")
    spec = pyfftw.empty_aligned((3, n, n, n // 2 + 1), "complex64")
    before = stokes.SERIAL_SLAB_POINTS
    stokes.SERIAL_SLAB_POINTS = n**3 if serial else 0
    try:
        t = stokes.SlabTransforms(real, spec, 2)
    finally:
        stokes.SERIAL_SLAB_POINTS = before
    real[...] = np.random.default_rng(0).random(real.shape)
    return t


def _small_transforms():
    """Every SlabTransforms alive whose grid is within SERIAL_SLAB_POINTS."""
    out = []
    for o in gc.get_objects():
        if isinstance(o, stokes.SlabTransforms):
            shape = o._stages_fwd[0][0][0].input_shape  # (slab, ny, nz) of the first plan
            if shape[1] ** 3 <= stokes.SERIAL_SLAB_POINTS:
                out.append(o)
    return out


def _deal_to(transforms, pooled, keep):
    """Run the small grids' slabs on the pool (pooled) or on the caller's thread."""
    for t in transforms:
        if t not in keep:  # this tree's serial setting, and a pool of two to switch to
            keep[t] = (t._stages_fwd, t._stages_bwd, stokes._StaticPool(2))
        fwd, bwd, pool = keep[t]
        if pooled:
            t._stages_fwd = tuple(stokes._deal(tuple(p for g in st for p in g), 2) for st in fwd)
            t._stages_bwd = tuple(stokes._deal(tuple(p for g in st for p in g), 2) for st in bwd)
            t._pool = pool
        else:
            t._stages_fwd, t._stages_bwd, t._pool = fwd, bwd, None


def scene_steps(path, rounds, steps):
    from squirmsim.scene import load_scene
    from squirmsim.simulation import Simulation

    over = ["output.path=/tmp/serial_slabs.h5", 'solver.method="fast"', 'solver.fft_planning="measure"']
    keep = {}

    ends = []
    before = stokes.SERIAL_SLAB_POINTS
    for serial_points in (before, 0):  # 0: every grid's slabs dealt to the pool
        stokes.SERIAL_SLAB_POINTS = serial_points
        try:
            sim = Simulation(load_scene(path, over), threads=2)
            sim.step(steps)  # the split map's far grid is built at the first placement
        finally:
            stokes.SERIAL_SLAB_POINTS = before
        ends.append(sim.positions().copy())
        del sim
        gc.collect()
    sim = Simulation(load_scene(path, over), threads=2)
    sim.step(3)
    small = _small_transforms()
    ts = {False: [], True: []}
    for _ in range(rounds):
        for pooled in (False, True):
            _deal_to(small, pooled, keep)
            t0 = time.perf_counter()
            sim.step(steps)
            ts[pooled].append((time.perf_counter() - t0) / steps)
    ratios = [a / b for a, b in zip(ts[False], ts[True])]
    print(f"# {path}: {len(small)} slab transforms within {stokes.SERIAL_SLAB_POINTS} points, 2 threads")
    print(f"step, small grids' slabs on the caller's thread: median {np.median(ts[False]):.4f} s")
    print(f"step, the same slabs dealt to two workers:       median {np.median(ts[True]):.4f} s")
    print(f"serial / pooled: {np.median(ratios):.3f} (median of {rounds} alternated rounds of {steps} steps)")
    print(f"the same positions after {steps} steps either way: {np.array_equal(ends[0], ends[1])}")


def whole_plans(rounds):
    print(f"# forward + backward, 3 float32 components, two threads, medians of {rounds} alternated rounds")
    for n in (56, 72):
        slabs = build(n, serial=False)
        real = pyfftw.empty_aligned((3, n, n, n), "float32")
        spec = pyfftw.empty_aligned((3, n, n, n // 2 + 1), "complex64")
        flags = ("FFTW_MEASURE", "FFTW_DESTROY_INPUT")
        fwd = pyfftw.FFTW(real, spec, axes=(1, 2, 3), threads=2, flags=flags)
        bwd = pyfftw.FFTW(spec, real, axes=(1, 2, 3), threads=2, direction="FFTW_BACKWARD", flags=flags)
        real[...] = np.random.default_rng(0).random(real.shape)
        ts = {"whole": [], "slabs": []}
        for _ in range(rounds):
            t0 = time.perf_counter()
            fwd.execute()
            bwd.execute()
            ts["whole"].append(1e3 * (time.perf_counter() - t0))
            t0 = time.perf_counter()
            slabs.forward()
            slabs.backward()
            ts["slabs"].append(1e3 * (time.perf_counter() - t0))
        w, p = np.median(ts["whole"]), np.median(ts["slabs"])
        print(f"{n}³: FFTW's whole plan {w:.3f} ms, the slab pool {p:.3f} ms (whole / slabs {w / p:.2f})")
        slabs.close()


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=200)
    ap.add_argument("--scene", default=None)
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--whole", action="store_true")
    a = ap.parse_args()
    if a.whole:
        whole_plans(a.rounds)
        return
    if a.scene:
        scene_steps(a.scene, a.rounds, a.steps)
        return
    tr = {(n, s): build(n, s) for n in EDGES for s in (True, False)}
    ts = {k: [] for k in tr}
    for _ in range(a.rounds):
        for k, t in tr.items():
            t0 = time.perf_counter()
            t.forward()
            t.backward()
            ts[k].append(1e3 * (time.perf_counter() - t0))
    print(f"# forward + backward, 3 float32 components, medians of {a.rounds} alternated rounds")
    for n in EDGES:
        one, two = np.median(ts[n, True]), np.median(ts[n, False])
        print(f"{n}³: caller's thread {one:.3f} ms, two workers {two:.3f} ms (serial / pooled {one / two:.2f})")
    for t in tr.values():
        t.close()


if __name__ == "__main__":
    main()
