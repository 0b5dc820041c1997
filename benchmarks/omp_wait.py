"""How OpenMP's idle threads wait, against the step: passive alone, or a short spin first.

    PYTHONPATH=. python benchmarks/omp_wait.py [--rounds 3] [--paper] > benchmarks/results/omp_wait.txt

Numba's parallel kernels and FFTW's threaded estimate plans each run on their own
libgomp (pyFFTW's wheel bundles a copy), so on 2 cores the two teams compete for the
cores while either spins. `import squirmsim` sets OMP_WAIT_POLICY=PASSIVE and
GOMP_SPINCOUNT=3000 unless they are set. Each setting here runs in a fresh process
(libgomp reads them once, when it loads), the settings alternated round by round:

* `sphere`: one Brownian sphere, L = 6a on a 12^3 grid, the drifter-corrector (the size of
  many tests' steps), ms a step over 1000 steps;
* `quickstart`: configs/quickstart.toml (8 squirmers and 300 tracers, fast method, 36^3),
  ms a step over 100 steps;
* `alternate48`: a 3-element Numba prange kernel, then a 2-thread 48^3 estimate r2c, in
  turn (the contended case), us a pair;
* with --paper, configs/paper/phi_15.toml (fast, measured plans, 2 threads) over 20 steps.

The medians of the rounds, and each setting's ratio to PASSIVE alone.

    PYTHONPATH=. python benchmarks/omp_wait.py --transforms

times a forward and backward estimate pair of one component on 1 and 2 FFTW threads,
12^3 ... 72^3, under this process's settings (by default squirmsim's): the measurement
behind `stokes.ESTIMATE_SERIAL_POINTS`.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SETTINGS = {
    "passive, 0 spins": {"OMP_WAIT_POLICY": "PASSIVE", "GOMP_SPINCOUNT": "0"},
    "passive, 1000 spins": {"OMP_WAIT_POLICY": "PASSIVE", "GOMP_SPINCOUNT": "1000"},
    "passive, 3000 spins (default)": {"OMP_WAIT_POLICY": "PASSIVE", "GOMP_SPINCOUNT": "3000"},
    "passive, 10000 spins": {"OMP_WAIT_POLICY": "PASSIVE", "GOMP_SPINCOUNT": "10000"},
}
SPHERE = {
    "domain": {"box": 6.0, "grid": [12, 12, 12]},
    "fluid": {"viscosity": 1.0},
    "thermal": {"kT": 1.0},
    "species": [{"name": "tracer", "radius": 1.0, "count": 1, "positions": [[1.3, 2.1, 4.4]], "rigid": False}],
    "time": {"dt": 0.5, "steps": 2000, "seed": 7},
    "output": {"path": "omp_wait_sphere.h5"},
}


def _per_step(sim, warm, steps):
    sim.step(warm)
    t = time.perf_counter()
    sim.step(steps)
    return (time.perf_counter() - t) / steps * 1e3


def child(paper: bool) -> dict:
    import pyfftw
    from numba import njit, prange

    from squirmsim.scene import load_scene
    from squirmsim.simulation import Simulation

    out = {"sphere": _per_step(Simulation(SPHERE, threads=2), 50, 1000)}
    qs = load_scene(ROOT / "configs/quickstart.toml", ["output.path=omp_wait_qs.h5"])
    out["quickstart"] = _per_step(Simulation(qs, threads=2), 10, 100)

    @njit(parallel=True)
    def touch(a):
        for i in prange(a.shape[0]):
            a[i] += 1.0

    n = 48
    real = pyfftw.empty_aligned((n, n, n), dtype=np.float64)
    spec = pyfftw.empty_aligned((n, n, n // 2 + 1), dtype=np.complex128)
    real[...] = 1.0
    fft = pyfftw.FFTW(real, spec, axes=(0, 1, 2), threads=2, flags=("FFTW_ESTIMATE",))
    a = np.zeros(3)
    touch(a)
    t = time.perf_counter()
    for _ in range(500):
        touch(a)
        fft()
    out["alternate48"] = (time.perf_counter() - t) / 500 * 1e6
    if paper:
        ph = load_scene(ROOT / "configs/paper/phi_15.toml", ["output.path=omp_wait_phi15.h5", 'solver.method="fast"'])
        out["phi_15"] = _per_step(Simulation(ph, threads=2), 5, 20)
    return out


def transforms():
    import timeit

    import pyfftw

    import squirmsim  # noqa: F401  (its OpenMP settings, before libgomp loads)

    print(f"# OMP_WAIT_POLICY={os.environ['OMP_WAIT_POLICY']} GOMP_SPINCOUNT={os.environ['GOMP_SPINCOUNT']}")
    for n in (12, 16, 24, 32, 40, 48, 64, 72):
        us = []
        for threads in (1, 2):
            real = pyfftw.empty_aligned((n, n, n), dtype=np.float64)
            spec = pyfftw.empty_aligned((n, n, n // 2 + 1), dtype=np.complex128)
            real[...] = 1.0
            flags = ("FFTW_ESTIMATE", "FFTW_DESTROY_INPUT")
            f = pyfftw.FFTW(real, spec, axes=(0, 1, 2), threads=threads, flags=flags)
            b = pyfftw.FFTW(spec, real, axes=(0, 1, 2), direction="FFTW_BACKWARD", threads=threads, flags=flags)
            num = max(20, int(4e6 / n**3))
            us.append(min(timeit.repeat(lambda: (f(), b()), number=num, repeat=5)) / num * 1e6)
        print(f"{n}^3: 1 thread {us[0]:8.1f} us, 2 threads {us[1]:8.1f} us a forward and backward pair")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--paper", action="store_true", help="also phi_15's step (fast, 2 threads)")
    ap.add_argument("--transforms", action="store_true", help="1 against 2 FFTW threads, 12^3 ... 72^3")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.transforms:
        transforms()
        return
    if a.child:
        print(json.dumps(child(a.paper)))
        return
    print(f"# PYTHONPATH=. python benchmarks/omp_wait.py --rounds {a.rounds}{' --paper' if a.paper else ''}")
    print(f"# {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, {os.cpu_count()} cores")
    got = {k: [] for k in SETTINGS}
    cmd = [sys.executable, __file__, "--child", *(["--paper"] if a.paper else [])]
    for r in range(a.rounds):
        for name, env in SETTINGS.items():
            p = subprocess.run(cmd, env={**os.environ, **env}, capture_output=True, text=True)
            if p.returncode:
                sys.exit(p.stderr)
            got[name].append(json.loads(p.stdout.strip().splitlines()[-1]))
            line = "  ".join(f"{k} {v:8.3f}" for k, v in got[name][-1].items())
            print(f"round {r + 1} {name:30s} {line}", flush=True)
    keys = list(got[next(iter(SETTINGS))][0])
    base = {k: np.median([g[k] for g in got["passive, 0 spins"]]) for k in keys}
    print("\nmedians (sphere, quickstart, phi_15: ms a step; alternate48: us a pair), and / passive with 0 spins")
    for name in SETTINGS:
        med = {k: np.median([g[k] for g in got[name]]) for k in keys}
        print(f"{name:30s} " + "  ".join(f"{k} {med[k]:8.3f} ({med[k] / base[k]:.2f})" for k in keys))


if __name__ == "__main__":
    main()
