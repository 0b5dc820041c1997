"""Cost of a checkpoint write against the run it protects.

    python benchmarks/checkpoint_cost.py configs/paper/phi_15.toml > benchmarks/results/checkpoint_cost.txt

Writes the checkpoint of the scene's state (positions, orientations, rigidity warm start,
resolved scene) 20 times (atomic: temporary file, fsync, rename) and reports the median,
beside the scene's measured step time from benchmarks/results/paper_steps.txt when given
(--step-s), at the scene's checkpoint interval.
"""

import argparse
import os
import statistics
import tempfile
import time

import numpy as np

from squirmsim.io import checkpoint
from squirmsim.scene import load_scene, scene_to_toml


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("scene")
    ap.add_argument("--step-s", type=float, default=None, help="measured time per step of the scene")
    a = ap.parse_args()
    sc = load_scene(a.scene)
    N = sum(s.count for s in sc.species)
    text = scene_to_toml(sc)
    rng = np.random.default_rng(0)
    Y, p, S = rng.random((N, 3)), rng.random((N, 3)), rng.random((N, 3, 3))
    with tempfile.TemporaryDirectory(dir=".") as d:
        path = os.path.join(d, "run.h5.ckpt")
        ts = []
        for k in range(20):
            t0 = time.perf_counter()
            checkpoint.write(path, step=k, Y=Y, p=p, S=S, scene=text, version="bench")
            ts.append(time.perf_counter() - t0)
        size = os.path.getsize(path)
    t = statistics.median(ts)
    every = sc.output.checkpoint_every
    print(f"# python benchmarks/checkpoint_cost.py {a.scene}" + (f" --step-s {a.step_s}" if a.step_s else ""))
    print(
        f"{N} particles: checkpoint {size / 1024:.0f} KiB, write median {1e3 * t:.1f} ms "
        f"(min {1e3 * min(ts):.1f}, max {1e3 * max(ts):.1f}) over 20 writes"
    )
    if a.step_s:
        print(f"every {every} steps at {a.step_s:g} s/step: {100 * t / (every * a.step_s):.5f} % of run time")


if __name__ == "__main__":
    main()
