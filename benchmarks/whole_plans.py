"""FFTW's own plans of the whole transform against the slab pool, in a scene's step, one process.

    PYTHONPATH=. python benchmarks/whole_plans.py configs/paper/phi_15.toml [--rounds 10] [--steps 5]
        [--threads 2] [--method fast] [--set key=value ...]

stokes.SlabTransforms keeps FFTW's plan of a whole (3, nx, ny, nz) transform, per
direction, where it gives the slabs' bits on a random field (`_adopt_whole_plans`). Here:
which grids kept which direction; then the scene's step with those plans and with the
slabs alone (the whole plans set aside), in alternated blocks of --steps steps of one
Simulation: one trajectory, since both give the same bits, which two further Simulations
(stokes.WHOLE_PLANS on and off) check over --steps steps from the start. Medians, and the
median of the rounds' ratios.
"""

from __future__ import annotations

import argparse
import gc
import time

import numpy as np

from squirmsim.fcm import stokes
from squirmsim.scene import load_scene
from squirmsim.simulation import Simulation


def transforms():
    return [o for o in gc.get_objects() if isinstance(o, stokes.SlabTransforms)]


def edge(t):
    shape = t._stages_fwd[0][0][0].input_shape  # (slab, ny, nz) of the first plan
    return f"{shape[1]}³ {t._stages_fwd[0][0][0].input_dtype}"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("scene")
    ap.add_argument("--rounds", type=int, default=10)
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--method", default="fast")
    ap.add_argument("--set", dest="sets", action="append", default=[])
    a = ap.parse_args()
    over = ["output.path=/tmp/whole_plans.h5", f'solver.method="{a.method}"', 'solver.fft_planning="measure"', *a.sets]
    ends = []
    for whole in (True, False):
        stokes.WHOLE_PLANS = whole
        sim = Simulation(load_scene(a.scene, over), threads=a.threads)
        sim.step(a.steps)
        ends.append(sim.positions().copy())
        del sim
        gc.collect()
    stokes.WHOLE_PLANS = True
    sim = Simulation(load_scene(a.scene, over), threads=a.threads)
    sim.step(3)  # every engine built (the split map's far grid at its first placement)
    ts = transforms()
    kept = {t: (t.whole_forward, t.whole_backward) for t in ts}
    print(f"# {a.scene}, {a.method}, {a.threads} threads: {len(ts)} slab transforms")
    for t in ts:
        f, b = kept[t]
        print(f"  {edge(t)}: whole forward {'kept' if f else 'not kept'}, whole backward {'kept' if b else 'not kept'}")
    times = {True: [], False: []}
    for _ in range(a.rounds):
        for whole in (True, False):
            for t in ts:
                t.whole_forward, t.whole_backward = kept[t] if whole else (None, None)
            t0 = time.perf_counter()
            sim.step(a.steps)
            times[whole].append((time.perf_counter() - t0) / a.steps)
    ratios = [x / y for x, y in zip(times[True], times[False])]
    print(f"step with the whole plans kept: median {np.median(times[True]):.4f} s")
    print(f"step with the slabs alone:      median {np.median(times[False]):.4f} s")
    print(f"whole / slabs: {np.median(ratios):.3f} (median of {a.rounds} alternated rounds of {a.steps} steps)")
    print(f"the same positions after {a.steps} steps with and without: {np.array_equal(ends[0], ends[1])}")


if __name__ == "__main__":
    main()
