"""Error report (a): fcm vs fast, kT = 0, half-box 2.2 % scene, one initial condition, 200 steps.

    PYTHONPATH=. python benchmarks/fast_error_deterministic.py [steps]

Half box as in configs/paper/sweep.sh (REDUCED=1): L = 57.5, fcm grid 96, 157 tracers.
Both runs step the same initial state with the stepper the scene chooses at kT = 0
(explicit midpoint), in one process; reported: the largest tracer and swimmer position
differences over the run (unwrapped), in µm and in tracer radii, and the step times.
"""

from __future__ import annotations

import sys
import time

import numpy as np

from squirmsim.scene import load_scene
from squirmsim.simulation import Simulation


def main():
    steps = int(sys.argv[1]) if len(sys.argv) > 1 else 200
    over = [
        "domain.box=57.5",
        "domain.grid=96",
        "species.tracer.count=157",
        "thermal.kT=0.0",
        "output.path='/tmp/fast_err.h5'",
    ]
    traj, times = {}, {}
    for m in ("fcm", "fast"):
        sc = load_scene("configs/paper/phi_2.2.toml", over + [f'solver.method="{m}"'])
        sim = Simulation(sc, threads=2)
        model = sim.model
        out = [sim.positions()]
        t0 = time.perf_counter()
        for _ in range(steps):
            sim.step(1)
            out.append(sim.positions())
        times[m] = (time.perf_counter() - t0) / steps
        traj[m] = np.array(out)
        print(f"{m}: grid {model.grid}, {times[m]:.4f} s/step", flush=True)
        large = model.rigid | model.swims
    d = np.linalg.norm(traj["fast"] - traj["fcm"], axis=2)
    disp = np.linalg.norm(traj["fcm"][-1] - traj["fcm"][0], axis=1)
    print(f"steps {steps}, dt {sc.time.dt:g} (t = {steps * sc.time.dt:g} s)")
    print(
        f"largest swimmer position difference {d[:, large].max():.3e} um "
        f"(swimmers moved {disp[large].mean():.3g} um on average)"
    )
    print(
        f"largest tracer position difference  {d[:, ~large].max():.3e} um = {d[:, ~large].max() / 1.0:.3e} a_t "
        f"(tracers moved up to {disp[~large].max():.3g} um)"
    )
    for k in (50, 100, 150, 200):
        if k <= steps:
            print(f"  after {k:3d} steps: swimmers {d[k, large].max():.3e}  tracers {d[k, ~large].max():.3e}")
    print(f"step time fcm / fast: {times['fcm'] / times['fast']:.1f}")


if __name__ == "__main__":
    main()
