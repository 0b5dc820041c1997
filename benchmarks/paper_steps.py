"""Step time of the paper's scenes against their FFT floor, timed in the same process.

    python benchmarks/paper_steps.py [--steps 10] [--threads 2] [--scenes phi_2.2,phi_15] \
        [--set key=value ...] > benchmarks/results/paper_steps_after.txt

Per scene (as shipped, Brownian drifter-corrector, full model with rigidity): the median
step time; the fine-grid transforms per step (3 for the random flow + 6 per fine solve,
counted, not assumed); the floor = 9 float64 FFTW_MEASURE r2c/c2r transforms of the
scene's grid (the random flow's 3 inverse + one solve's 3 forward and 3 inverse) with the
same thread count; step / floor; the process's peak resident memory; simulated seconds
per wall-clock hour at the scene's dt. Steps and floors are timed alternately, so both
see the same machine load (2 shared cores: single timings are noisy, medians are not).
"""

import argparse
import resource
import statistics
import time
from pathlib import Path

import numpy as np
import pyfftw

from squirmsim.scene import load_scene
from squirmsim.simulation import Simulation

ROOT = Path(__file__).resolve().parents[1]


class Floor:
    """9 float64 FFTW_MEASURE transforms of a grid: 3 inverse, 3 forward, 3 inverse."""

    def __init__(self, grid, threads):
        nx, ny, nz = grid
        self.real = pyfftw.empty_aligned((nx, ny, nz), dtype="float64")
        self.spec = pyfftw.empty_aligned((nx, ny, nz // 2 + 1), dtype="complex128")
        fl = ("FFTW_MEASURE", "FFTW_DESTROY_INPUT")
        self.fwd = pyfftw.FFTW(self.real, self.spec, axes=(0, 1, 2), threads=threads, flags=fl)
        self.bwd = pyfftw.FFTW(
            self.spec, self.real, axes=(0, 1, 2), direction="FFTW_BACKWARD", threads=threads, flags=fl
        )
        self.real[...] = np.random.default_rng(0).standard_normal(self.real.shape)
        self.fwd.execute()

    def __call__(self):
        t0 = time.perf_counter()
        for _ in range(3):
            self.bwd.execute()
        for _ in range(3):
            self.fwd.execute()
        for _ in range(3):
            self.bwd.execute()
        return time.perf_counter() - t0


def peak_rss_bytes():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def measure(scene, steps, floor=None):
    t_build = time.perf_counter()
    sim = Simulation(scene)  # the one step loop of the CLI and the API
    model = sim.model
    t_build = time.perf_counter() - t_build
    name = sim.integrator
    dt = sim.dt
    sim.step(2)  # compile, plan, fill the predictor's history
    floor = floor or Floor(model.grid, model.threads)
    floor()
    e = model.engine
    times, floors, fine, corr = [], [], [], []
    for _ in range(steps):
        c0 = e.counts["fft"]
        k0 = model.fine_corrections
        t0 = time.perf_counter()
        sim.step(1)
        times.append(time.perf_counter() - t0)
        floors.append(floor())
        fine.append(e.counts["fft"] - c0)
        corr.append(model.fine_corrections - k0)
    per_step = 6 * statistics.mean(fine) + (3 if model.noise is not None else 0)
    tm, tf = statistics.median(times), statistics.median(floors)
    return dict(
        integrator=name,
        grid=model.grid,
        N=model.N,
        threads=model.threads,
        step_s=tm,
        floor_s=tf,
        ratio=tm / tf,
        ratios=[a / b for a, b in zip(times, floors)],
        transforms=per_step,
        corrections=corr,
        dt=dt,
        sim_s_per_hour=3600.0 / tm * dt,
        model_bytes=model.memory_bytes(),
        build_s=t_build,
        precision=scene.solver.precision,
        planning=scene.solver.fft_planning,
    ), floor


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--scenes", default="phi_2.2")
    ap.add_argument("--set", dest="sets", action="append", default=[])
    a = ap.parse_args()
    print(
        f"# python benchmarks/paper_steps.py --steps {a.steps} --threads {a.threads} --scenes {a.scenes}"
        + "".join(f" --set '{s}'" for s in a.sets)
    )
    print(
        "# step_s and floor_s: medians over the same steps, timed alternately; floor = 9 float64 "
        "FFTW_MEASURE transforms of the grid; ratio = step_s / floor_s (median of per-step ratios in [])"
    )
    print(
        f"{'scene':>14} {'prec':>6} {'plan':>8} {'dt':>7} {'step_s':>7} {'floor_s':>7} {'ratio':>6} "
        f"{'ratio_med':>9} {'FFTs/step':>9} {'fine_corr':>14} {'peak_MB':>8} {'model_MB':>8} {'sim_s/h':>8}"
    )
    floor = None
    for name in a.scenes.split(","):
        path = ROOT / "configs" / "paper" / f"{name}.toml"
        sc = load_scene(path, [f"solver.threads={a.threads}"] + a.sets)
        r, floor = measure(
            sc, a.steps, floor if floor is not None and floor.real.shape == tuple(resolve_grid_of(sc)) else None
        )
        print(
            f"{name:>14} {r['precision']:>6} {r['planning']:>8} {r['dt']:7.1e} {r['step_s']:7.3f} "
            f"{r['floor_s']:7.3f} {r['ratio']:6.2f} {statistics.median(r['ratios']):9.2f} "
            f"{r['transforms']:9.1f} {r['corrections']!s:>14} {peak_rss_bytes() / 2**20:8.0f} "
            f"{r['model_bytes'] / 2**20:8.0f} {r['sim_s_per_hour']:8.2f}",
            flush=True,
        )
        print(
            f"# {name} per-step ratio (fine corrections): "
            + ", ".join(f"{x:.2f} ({c})" for x, c in zip(r["ratios"], r["corrections"])),
            flush=True,
        )


def resolve_grid_of(scene):
    from squirmsim.model import resolve_grid

    return resolve_grid(scene)


if __name__ == "__main__":
    main()
