"""The rigidity grids' strain gathers by plane item (kernels.gather_planes) against by
particle (kernels.gather_moments), on a paper scene's own engines, one process.

    PYTHONPATH=. python benchmarks/rigidity_gathers.py configs/paper/phi_15.toml configs/paper/phi_2.2.toml

For each scene (fast method, 2 threads, after 3 steps): the Θ grid of the two-grid CG and,
where the split rigidity map is in use (beyond 150 squirmers), its far grid. Each gathers
M (no V) of a random field at every rigid particle both ways: the largest difference
relative to the largest M (a summation order: ~1e-15), and medians of 20 calls in 3
alternated rounds.
"""

from __future__ import annotations

import argparse

import numpy as np

from benchmarks.fast_kernels import median_ms
from squirmsim.fcm.split_rigidity import SplitRigidity
from squirmsim.scene import load_scene
from squirmsim.simulation import Simulation


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scenes", nargs="+")
    a = ap.parse_args()
    rng = np.random.default_rng(0)
    for path in a.scenes:
        sim = Simulation(load_scene(path, ["output.path=/tmp/rigidity_gathers.h5", 'solver.method="fast"']), threads=2)
        sim.step(3)
        grid_engine = sim.model.engine.coarse
        engines = {"theta grid": grid_engine.coarse}
        if isinstance(grid_engine.dense_rigidity, SplitRigidity):
            engines["far grid"] = grid_engine.dense_rigidity.far
        print(f"# {path}: {int(grid_engine.rigid.sum())} rigid particles")
        for name, f in engines.items():
            u = rng.random(f.stokes.real.shape).astype(f.stokes.real_dtype)
            needV, needM = np.zeros(f.N, bool), f.rigid.copy()
            chosen = f.gather_by_particle
            out, times = {}, {False: [], True: []}
            for flag in (False, True):
                f.gather_by_particle = flag
                out[flag] = f.average(u, needV=needV, needM=needM)[1]
            for _ in range(3):
                for flag in (False, True):
                    f.gather_by_particle = flag
                    times[flag].append(median_ms(lambda: f.average(u, needV=needV, needM=needM)))
            f.gather_by_particle = chosen
            diff = np.abs(out[True] - out[False]).max() / np.abs(out[False]).max()
            planes, particle = np.median(times[False]), np.median(times[True])
            rounds = {k: [round(t, 2) for t in v] for k, v in times.items()}
            print(
                f"{name} {f.stokes.grid}, supports {2 * int(f.m.max()) + 1}³: by plane item {planes:.2f} ms, "
                f"by particle {particle:.2f} ms (ratio {particle / planes:.2f}; rounds {rounds}); "
                f"difference {diff:.1e}; the engine's choice: {'by particle' if chosen else 'by plane item'}"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
