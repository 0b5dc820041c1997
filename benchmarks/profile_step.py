"""Time per step of a scene, with the share of each stage (median of repeated steps).

python benchmarks/profile_step.py configs/paper/phi_2.2.toml [--steps 5] [--set key=value ...]
"""

import argparse
import statistics
import time

from squirmsim import Simulation
from squirmsim.scene import load_scene


def profile(scene, steps=5):
    sim = Simulation(scene)
    model, name = sim.model, sim.integrator
    sim.step()  # compile, plan, warm start
    model.engine.timers.clear()
    model.engine.counts.clear()
    times, its = [], []
    noise = 0.0
    for n in range(1, steps + 1):
        if model.noise is not None:
            # the random flow's own cost, outside the timed step (which draws it again: same values)
            tn = time.perf_counter()
            model.noise.draw(n)
            noise += time.perf_counter() - tn
        t0 = time.perf_counter()
        sim.step()
        times.append(time.perf_counter() - t0)
        its.append(model.cg_iterations)
    T = model.engine.timers
    total = sum(times)
    tm = statistics.median(times)
    shares = {k: v / total for k, v in T.items()}
    if model.noise is not None:
        shares["random flow"] = noise / total
    return dict(
        integrator=name,
        grid=model.grid,
        N=model.N,
        median_s=tm,
        min_s=min(times),
        max_s=max(times),
        cg=its,
        shares=shares,
        counts=dict(model.engine.counts),
        threads=model.threads,
    )


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("scene")
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--set", dest="sets", action="append", default=[])
    a = ap.parse_args()
    r = profile(load_scene(a.scene, a.sets), a.steps)
    print(f"{a.scene} {' '.join(a.sets)}: grid {r['grid']}, N = {r['N']}, {r['integrator']}, {r['threads']} threads")
    print(f"  step median {r['median_s']:.3f} s (min {r['min_s']:.3f}, max {r['max_s']:.3f}); CG iterations {r['cg']}")
    print(
        "  shares: " + ", ".join(f"{k} {100 * v:.0f} %" for k, v in sorted(r["shares"].items(), key=lambda kv: -kv[1]))
    )
    print(f"  calls over {a.steps} steps: {r['counts']}")


if __name__ == "__main__":
    main()
