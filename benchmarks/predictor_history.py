"""The rigidity warm start on paper scenes: its line (two points against the least-squares
fit) and the coarse grid's accuracy under a beat, each against the choice the Model makes.

    PYTHONPATH=. python benchmarks/predictor_history.py configs/paper/phi_15.toml ... [--steps 40] [--rounds 6]
    PYTHONPATH=. python benchmarks/predictor_history.py --compare coarse configs/paper/chlamy_beta_0.12_2.2.toml

--compare history (default): one simulation with the predictor's line through the last
two points, one with the points the Model chooses (`fcm.predictor.NOISY_HISTORY` for a
Brownian scene with a steady gait). --compare coarse: one with the coarse grid at
`engine.COARSE_ACCURACY` of the CG tolerance, one with the Model's choice
(`engine.BEATING_COARSE_ACCURACY` where a species beats). Both start from the same state
and seed and run `--steps` steps; the report gives, over the steps after the first ten
(the history filled), the warm residual against the CG target (mean and max), the fine
corrections, the coarse CG iterations, and the largest difference of the positions (both
solves converge to the CG tolerance, so they agree to it). Then `--rounds` rounds of five
steps each are timed alternately, one simulation after the other, and the median of the
per-round ratios is reported with each median step time.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from squirmsim import Simulation
from squirmsim import model as model_module
from squirmsim.fcm import engine as fcm_engine
from squirmsim.scene import load_scene

_warm = []


def _recording_solve(orig):
    def solve(self, *a, **k):
        s = orig(self, *a, **k)
        _warm.append((s.warm_residual / self.cg_tolerance, s.iterations, s.coarse_iterations))
        return s

    return solve


def _baseline(compare, scene):
    """The simulation the Model's choice is compared with."""
    if compare == "history":
        sim = Simulation(scene)
        sim.model.predictor.history = 2
        return sim
    keep = model_module.BEATING_COARSE_ACCURACY
    model_module.BEATING_COARSE_ACCURACY = fcm_engine.COARSE_ACCURACY
    try:
        return Simulation(scene)
    finally:
        model_module.BEATING_COARSE_ACCURACY = keep


def _describe(sim):
    e = sim.model.engine
    grid_engine = getattr(e, "coarse", None)
    coarse = getattr(grid_engine, "coarse", None) if grid_engine is not None else None
    grid = None if coarse is None else coarse.stokes.grid[0]
    return f"n = {sim.model.predictor.history}, coarse grid {grid}^3"


def run_scene(path, sets, steps, rounds, threads, compare):
    sims = {}
    for name in ("baseline", "chosen"):
        sc = load_scene(path, sets + [f"solver.threads={threads}"])
        sims[name] = _baseline(compare, sc) if name == "baseline" else Simulation(sc)
    stats = {}
    for name, sim in sims.items():
        _warm.clear()
        for _ in range(steps):
            sim.step()
        w = np.array(_warm[10:])
        stats[name] = dict(
            what=_describe(sim),
            warm_mean=float(w[:, 0].mean()),
            warm_max=float(w[:, 0].max()),
            fine=int(w[:, 1].sum()),
            coarse=float(w[:, 2].mean()),
        )
    dY = float(np.abs(sims["baseline"].positions() - sims["chosen"].positions()).max())
    times = {k: [] for k in sims}
    ratios = []
    for _ in range(rounds):
        per = {}
        for name, sim in sims.items():
            t0 = time.perf_counter()
            for _ in range(5):
                sim.step()
            per[name] = (time.perf_counter() - t0) / 5
            times[name].append(per[name])
        ratios.append(per["chosen"] / per["baseline"])
    return stats, dY, {k: statistics.median(v) for k, v in times.items()}, statistics.median(ratios)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("scenes", nargs="+")
    ap.add_argument("--compare", choices=("history", "coarse"), default="history")
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--rounds", type=int, default=6)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--set", dest="sets", action="append", default=['solver.method="fast"'])
    a = ap.parse_args()
    fcm_engine.FCM.solve = _recording_solve(fcm_engine.FCM.solve)
    print(
        f"--compare {a.compare}: {a.steps} steps from the scene's start ({', '.join(a.sets)}), "
        f"{a.threads} thread(s); statistics after step 10"
    )
    for path in a.scenes:
        stats, dY, tmed, ratio = run_scene(path, a.sets, a.steps, a.rounds, a.threads, a.compare)
        print(path)
        for name, s in stats.items():
            print(
                f"  {name:8s} ({s['what']}): warm residual / target mean {s['warm_mean']:.2f}, max "
                f"{s['warm_max']:.2f}; fine corrections {s['fine']}; coarse iterations a solve {s['coarse']:.1f}; "
                f"step {tmed[name]:.3f} s (median of {a.rounds} rounds of 5)"
            )
        print(f"  positions differ by at most {dY:.2e} um; step time chosen / baseline {ratio:.3f} (median of rounds)")


if __name__ == "__main__":
    main()
