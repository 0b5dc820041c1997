"""The rigidity CG's stop: velocity error against a converged solve, and its cost (15 %).

    PYTHONPATH=. python benchmarks/cg_stop.py [--factors 10 5] > benchmarks/results/cg_stop.txt

The paper's 15 % scene (436 squirmers, 1255 tracers) at its initial state with every tenth
tracer in barrier contact (fast_speed.contact_state): the full model solved to a strain
residual of 0.05x the velocity tolerance is the reference; each method at each stop
factor (fcm.engine.CG_TOLERANCE_FACTOR, in units of the tolerance) is compared with it
(max |dV| / max |V|, squirmers and tracers). Then the fast method's step at each factor,
alternated in one process over 20 steps, with its fine corrections a step.
"""

import argparse
import sys
import time

import numpy as np

sys.path.insert(0, "benchmarks")
from fast_speed import contact_state  # noqa: E402

import squirmsim.fcm.engine as eng  # noqa: E402
from squirmsim.model import Model  # noqa: E402
from squirmsim.run import initial_state  # noqa: E402
from squirmsim.scene import load_scene  # noqa: E402
from squirmsim.simulation import Simulation  # noqa: E402

SCENE = "configs/paper/phi_15.toml"


def scene(method):
    return load_scene(SCENE, ["output.path=/tmp/cg_stop.h5", f'solver.method="{method}"'])


def velocities(method, factor):
    eng.CG_TOLERANCE_FACTOR = factor  # read when an engine is built
    sc = scene(method)
    m = Model(sc, threads=2)
    Y, p = initial_state(sc, m)
    V, _ = m.velocities(contact_state(sc, m, Y), p, 0.0)
    return V, m.rigid | m.swims, m.cg_iterations, m.cg_residual


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--factors", type=float, nargs="+", default=[10.0, 5.0])
    ap.add_argument("--steps", type=int, default=20)
    a = ap.parse_args()
    print(
        f"# PYTHONPATH=. python benchmarks/cg_stop.py --factors {' '.join(map(str, a.factors))}"
        f"  ({time.strftime('%c')})"
    )
    ref, large, it, res = velocities("fcm", 0.05)
    print(f"reference: fcm, stop 0.05x: {it} fine iterations, residual {res:.2e}")
    scale = np.abs(ref).max()
    for f in a.factors:
        for method in ("fcm", "fast"):
            V, _, it, res = velocities(method, f)
            e = np.abs(V - ref).max(axis=1) / scale
            print(
                f"stop {f:g}x  {method:4s}: squirmers {e[large].max():.2e}  tracers {e[~large].max():.2e}  "
                f"({it} fine iterations, residual {res:.2e})",
                flush=True,
            )
    sims = {}
    for f in a.factors:
        eng.CG_TOLERANCE_FACTOR = f
        sims[f] = Simulation(scene("fast"), threads=2)
        sims[f].step(1)
    ts = {f: [] for f in sims}
    its = {f: [] for f in sims}
    for _ in range(a.steps):
        for f, s in sims.items():
            t0 = time.perf_counter()
            s.step(1)
            ts[f].append(time.perf_counter() - t0)
            its[f].append(s.model.cg_iterations)
    for f in sims:
        print(f"fast step, stop {f:g}x: median {np.median(ts[f]):.4f} s, fine corrections a step {np.mean(its[f]):.2f}")


if __name__ == "__main__":
    main()
