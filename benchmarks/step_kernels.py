"""A fast-method step with this tree's kernels against a revision's, alternated in one process.

    PYTHONPATH=. python benchmarks/step_kernels.py configs/paper/phi_2.2.toml [--threads 1]
        [--rev a0b648b] [--rounds 10] [--steps 5] [--set key=value ...]

"Before": the supports' prefetch off (engine.prefetch_lines returning 0, which is the
revision's gather_moments) and the revision's kernels of KERNELS (loaded from git: the
dense map's build, the split map's near blocks). "After": this tree. Both run the same
Simulation in alternated blocks of --steps steps, so that a change of the machine's load
moves both; the versions give the same bits
(tests/test_speed.py::test_prefetched_gathers_are_the_same_bits,
tests/test_dense_rigidity.py::test_pair_blocks_sum_the_remainder_node_by_node, and the
near blocks' loop only regrouped), so the blocks integrate one trajectory. Printed: the
medians of the blocks' step times and the median of the rounds' ratios.

--bits N: instead, N steps from the scene's start with each version in a Simulation of
its own, and whether their positions agree bit for bit (end to end, with the random flow,
the barrier and the warm start).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from benchmarks.revisions import module_at
from squirmsim.fcm import dense_rigidity, engine, split_rigidity
from squirmsim.scene import load_scene
from squirmsim.simulation import Simulation

# (module, file, kernel) swapped for the revision's (since 2026-12-25 the split map's blocks
# come from `_tabulated_near_blocks`, so its `_near_blocks` swap changes nothing in the step
# against later revisions; the results kept were made before)
KERNELS = (
    (dense_rigidity, "squirmsim/fcm/dense_rigidity.py", "_fill"),
    (split_rigidity, "squirmsim/fcm/split_rigidity.py", "_near_blocks"),
)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("scene")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--rev", default="a0b648b", help="the revision before the change")
    ap.add_argument("--rounds", type=int, default=10)
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--set", dest="sets", action="append", default=[])
    ap.add_argument("--bits", type=int, default=0, help="compare N steps' positions instead of timing")
    a = ap.parse_args()
    old = [getattr(module_at(a.rev, path), name) for _, path, name in KERNELS]
    versions = {
        "before": (lambda u: 0, *old),
        "after": (engine.prefetch_lines, *(getattr(mod, name) for mod, _, name in KERNELS)),
    }
    sets = ["output.path=/tmp/step_kernels.h5", 'solver.method="fast"', *a.sets]

    def use(v):
        engine.prefetch_lines = v[0]
        for (mod, _, name), f in zip(KERNELS, v[1:]):
            setattr(mod, name, f)

    if a.bits:
        end = []
        for v in versions.values():
            use(v)
            run = Simulation(load_scene(a.scene, sets), threads=a.threads)
            run.step(a.bits)
            end.append(run.positions().copy())
        use(versions["after"])
        same = np.array_equal(*end)
        print(f"{a.scene} {a.bits} steps, {a.threads} thread(s): the same positions bit for bit: {same}")
        return
    sim = Simulation(load_scene(a.scene, sets), threads=a.threads)

    for v in versions.values():  # compile both, warm the predictor
        use(v)
        sim.step(2)
    times = {k: [] for k in versions}
    for _ in range(a.rounds):
        for k, v in versions.items():
            use(v)
            t0 = time.perf_counter()
            sim.step(a.steps)
            times[k].append((time.perf_counter() - t0) / a.steps)
    use(versions["after"])
    b, f = np.array(times["before"]), np.array(times["after"])
    what = f"{a.threads} thread(s), {a.rounds} rounds of {a.steps} steps, before = {a.rev}"
    print(f"# {a.scene} {' '.join(a.sets)}: {what}")
    print(f"before  median {1e3 * np.median(b):.2f} ms a step")
    print(f"after   median {1e3 * np.median(f):.2f} ms a step")
    print(f"after / before: {np.median(f / b):.3f} (median of the rounds' ratios)")


if __name__ == "__main__":
    main()
