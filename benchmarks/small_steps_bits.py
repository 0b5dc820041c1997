"""The fourteenth stop's small-step changes move no bit: the same positions either way.

    PYTHONPATH=. python benchmarks/small_steps_bits.py [STEPS] > benchmarks/results/small_steps_bits.txt

In one process (so measured plans come from the same wisdom), each scene is stepped
twice: with this tree's `kernels.wrap_into_box` and one-thread estimate plans up to 32³
(`stokes.ESTIMATE_SERIAL_POINTS`), then with `np.mod` and threaded plans swapped back
in. The spin setting (GOMP_SPINCOUNT) changes when threads sleep, not what they compute.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from omp_wait import SPHERE

from squirmsim.fcm import kernels, stokes
from squirmsim.scene import load_scene
from squirmsim.simulation import Simulation


def scenes():
    out = ["output.path=small_steps_bits.h5"]
    return {
        "sphere 12^3, 2 threads": SPHERE,
        "quickstart, fast, 2 threads": load_scene("configs/quickstart.toml", out),
        "quickstart, fcm, 1 thread": load_scene(
            "configs/quickstart.toml", [*out, 'solver.method="fcm"', "species.tracer.count=20"]
        ),
        "phi_15, fast, 2 threads": load_scene("configs/paper/phi_15.toml", [*out, 'solver.method="fast"']),
        "12 550 tracers, fast, 2 threads": load_scene(
            "configs/paper/phi_2.2.toml", [*out, 'solver.method="fast"', "species.tracer.count=12550"]
        ),
    }


def main():
    steps = int(sys.argv[1]) if len(sys.argv) > 1 else 20
    print(f"# PYTHONPATH=. python benchmarks/small_steps_bits.py {steps}")
    wrap, serial = kernels.wrap_into_box, stokes.ESTIMATE_SERIAL_POINTS
    for name, sc in scenes().items():
        got = []
        for old in (False, True):
            if old:
                kernels.wrap_into_box = lambda Y, box: np.mod(Y, box)
                stokes.ESTIMATE_SERIAL_POINTS = 0
            try:
                sim = Simulation(sc, threads=1 if "1 thread" in name else 2)
                sim.step(steps)
                got.append(sim.positions().copy())
            finally:
                kernels.wrap_into_box, stokes.ESTIMATE_SERIAL_POINTS = wrap, serial
        same = np.array_equal(got[0].view(np.int64), got[1].view(np.int64))
        diff = "" if same else f": they differ by up to {np.abs(got[0] - got[1]).max():.3g}"
        print(f"{name:32s} {steps} steps: {'the same bits' if same else 'NOT the same bits'}{diff}", flush=True)


if __name__ == "__main__":
    main()
