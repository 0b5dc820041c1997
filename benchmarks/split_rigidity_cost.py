"""The coarse rigidity map's CG product: the split map (fcm/split_rigidity.py) against the
Θ grid's solve it replaces, with their difference, in one process (median of 7).

    python benchmarks/split_rigidity_cost.py 115 290 > benchmarks/results/split_rigidity_cost.txt
    python benchmarks/split_rigidity_cost.py 230 512 >> benchmarks/results/split_rigidity_cost.txt

Random squirmers (a = 5 µm) in a box of edge L, float32 grids, measured plans, one thread.
"""

import statistics
import sys
import time

import numpy as np

from squirmsim.fcm import accuracy
from squirmsim.fcm.engine import FCM, STRESSLET_BASIS
from squirmsim.fcm.split_rigidity import SplitRigidity


def median_time(f, repeat=7):
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts)


def main():
    L, n, a = float(sys.argv[1]), int(sys.argv[2]), 5.0
    box = np.full(3, L)
    rng = np.random.default_rng(1)
    Y = rng.uniform(0, L, (n, 3))
    kw = dict(rigid=np.ones(n, bool), tolerance=2e-4, two_grid="on", precision="single", planning="measure")
    fine = FCM(box, accuracy.smooth_grid(box, 1.6), 1e-3, np.full(n, a), **kw)
    c = fine.coarse
    c.set_positions(Y)
    p = rng.normal(size=(n, 5))
    fine.dense_rigidity = None
    t_grid = median_time(lambda: fine._coarse_apply(p))
    ref = fine._coarse_apply(p)[0]
    print(f"# L = {L:g} um, {n} squirmers; Theta grid {c.stokes.grid}: product {1e3 * t_grid:.1f} ms")
    for tol in (2e-5, 2e-6):  # 2e-5: the engine's setting (SPLIT_TOLERANCE_FACTOR x the CG tolerance)

        def make_far(m, grid, sigma):
            return FCM(
                box,
                grid,
                1e-3,
                np.full(m, a),
                rigid=np.ones(m, bool),
                tolerance=tol,
                two_grid=False,
                precision="single",
                planning="measure",
                sigma_theta=np.full(m, sigma),
            )

        S = SplitRigidity(box, float(c.sigT[0]), float(c.self_strain[0]), 1e-3, STRESSLET_BASIS, tol, make_far)
        t_set = median_time(lambda: S.set_positions(Y + 1e-9 * rng.normal(size=Y.shape)), 3)
        S.set_positions(Y)
        t_apply = median_time(lambda: S.apply(p))
        diff = np.abs(S.apply(p) - ref).max() / np.abs(ref).max()
        print(
            f"split, tolerance {tol:g}: far grid {S.grid}, near cut-off {S.rc:.1f} um, {S.I.size} near pairs; "
            f"set_positions {1e3 * t_set:.1f} ms, product {1e3 * t_apply:.1f} ms; max rel. difference "
            f"from the Theta grid's product {diff:.2e}"
        )


if __name__ == "__main__":
    main()
