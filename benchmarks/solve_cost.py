"""Cost of the FCM engine: Stokes solves against grid size and particle count.

    python benchmarks/solve_cost.py [--repeats 5] [--quick] > benchmarks/results/solve_cost.txt

Part 1: one force solve (spread, FFT solve, gather) of 1255 tracers (a = 1) in grids of
32^3 ... 192^3 scaled boxes, with the share of each stage.
Part 2: the paper's mixtures (1255 tracers + 64 ... 451 rigid squirmers of a = 5 in a
115^3 box, 192^3 grid): one solve, the rigidity CG iteration count from a cold start,
spreading throughput in grid-point updates per second per core, and the FFT time of the
same grid measured in the same run. Medians of `repeats` runs; machines here are noisy.
"""

import argparse
import statistics
import time

import numpy as np

from squirmsim.fcm.engine import FCM
from squirmsim.model import set_threads
from squirmsim.physics.squirmers import squirming_modes

ETA = 1e-3


def median_time(fn, repeats):
    fn()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def random_config(L, n_big, n_small, rng):
    from squirmsim import placement

    radii = np.r_[np.full(n_big, 5.0), np.full(n_small, 1.0)]
    Y = placement.random_positions(L, radii, rng, gap=1.1)
    return radii, Y


def part1(repeats, threads, planning):
    print(f"# Part 1: 1255 tracers, one force solve, threads {threads}, FFTW {planning}")
    print(f"{'grid':>6} {'solve_s':>9} {'spread_s':>9} {'fft_s':>9} {'gather_s':>9}")
    rng = np.random.default_rng(0)
    for n in (32, 64, 96, 128, 160, 192):
        L = n * 0.599  # the paper's spacing
        e = FCM((L,) * 3, (n,) * 3, ETA, np.ones(1255), tolerance=2e-4, threads=threads, planning=planning)
        e.set_positions(rng.uniform(0, L, (1255, 3)))
        F = rng.standard_normal((1255, 3))
        t_solve = median_time(lambda: e.solve(F=F), repeats)
        t_spread = median_time(lambda: e.spread(F=F), repeats)
        t_fft = median_time(e.stokes.solve_in_place, repeats)
        t_gather = median_time(lambda: e.average(e.stokes.real), repeats)
        print(f"{n:>6} {t_solve:9.4f} {t_spread:9.4f} {t_fft:9.4f} {t_gather:9.4f}")


def part2(repeats, threads, planning, counts):
    print(f"\n# Part 2: paper mixtures in 115^3, grid 192^3, tolerance 2e-4, threads {threads}, FFTW {planning}")
    print(
        f"{'N_sq':>5} {'phi_v%':>7} {'solve_s':>8} {'spread_s':>9} {'gather_s':>9} {'fft_s':>7} "
        f"{'cg_it':>6} {'cg_solve_s':>10} {'Mupd/s/core':>11} {'(spread+gather)/fft':>19}"
    )
    rng = np.random.default_rng(1)
    L = 115.0
    for nb in counts:
        radii, Y = random_config(L, nb, 1255, rng)
        rigid = radii > 2
        e = FCM(
            (L,) * 3,
            (192,) * 3,
            ETA,
            radii,
            rigid=rigid,
            rotation=rigid,
            tolerance=2e-4,
            threads=threads,
            planning=planning,
        )
        e.set_positions(Y)
        p = rng.standard_normal((nb, 3))
        p /= np.linalg.norm(p, axis=1)[:, None]
        H, G, W, K = squirming_modes(radii[rigid], np.full(nb, 150.0), np.full(nb, 75.0), p, ETA)
        GG = np.zeros((len(radii), 3, 3))
        HH = np.zeros((len(radii), 3))
        KK = np.zeros((len(radii), 3, 3))
        GG[rigid], HH[rigid], KK[rigid] = G, H, K
        sol = e.solve(G=GG, H=HH, K=KK)
        it = sol.iterations
        t_cg = median_time(lambda: e.solve(G=GG, H=HH, K=KK), max(1, repeats // 2))
        # one solve without the rigidity iterations, staged
        t_spread = median_time(lambda: e.spread(G=GG, H=HH, S=sol.S), repeats)
        t_fft = median_time(e.stokes.solve_in_place, repeats)
        t_gather = median_time(lambda: e.average(e.stokes.real), repeats)
        t_solve = t_spread + t_fft + t_gather
        pts = float(np.sum(np.prod(2 * e.m + 1, axis=1)))
        mups = pts / t_spread / threads / 1e6
        phi = nb * 4 / 3 * np.pi * 125 / L**3 * 100
        print(
            f"{nb:>5} {phi:7.2f} {t_solve:8.3f} {t_spread:9.3f} {t_gather:9.3f} {t_fft:7.3f} {it:>6} "
            f"{t_cg:10.3f} {mups:11.1f} {(t_spread + t_gather) / t_fft:19.2f}"
        )


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--planning", default="estimate", choices=["estimate", "measure"])
    ap.add_argument("--quick", action="store_true", help="fewer mixtures")
    a = ap.parse_args()
    th = set_threads(a.threads)
    part1(a.repeats, th, a.planning)
    part2(a.repeats, th, a.planning, (64,) if a.quick else (64, 150, 301, 451))


if __name__ == "__main__":
    main()
