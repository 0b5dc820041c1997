"""The fast method's Brownian split without large particles, each half on its own.

    PYTHONPATH=. python benchmarks/split_variance.py [--draws 20000]

The unit test's scene (tests/test_fast.py: seven tracers of radius 0.5 in a box of 16,
solver.fast_width 1.2): over many draws of the random flow, the grid's part of each
tracer's increment (its Gaussian average of the filtered flow) against m_s, the share the
grid carries, and the independent remainder against μ_s − m_s. The unit test checks
their sum; this says whether either half alone is biased. SE of each mean: the 21
components are correlated through the grid, so it lies between sqrt(2/draws/21) and
sqrt(2/draws).
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from squirmsim.fcm.fast import FastFCM
from tests.test_fast import ETA, L_TR, R_TR, TOL, W_TR, Y_TR


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--draws", type=int, default=20000)
    n = ap.parse_args().draws
    e = FastFCM((L_TR,) * 3, ETA, R_TR, np.zeros(R_TR.size, bool), tolerance=TOL, width=W_TR)
    rf = e.random_flow(1.0, 1.0, 123)
    e.set_positions(Y_TR)
    G = np.empty((n, 3 * R_TR.size))
    S = np.empty_like(G)
    for s in range(n):
        V = e.average(rf.draw(s))[0]
        S[s] = rf.small.ravel()
        G[s] = V.ravel() - S[s]
    mu, m = e.small_mobility  # kT = 1, dt = 1: the variance of a component is 2 M
    grid = np.mean(G**2, axis=0) / (2 * m[0])
    rest = np.mean(S**2, axis=0) / (2 * (mu[0] - m[0]))
    print(f"{n} draws, grid share m_s/mu_s = {m[0] / mu[0]:.4f}")
    per = np.round(grid.reshape(-1, 3).mean(1), 4)
    print(f"grid part variance / m_s:              {grid.mean():.4f}  (per tracer {per})")
    print(f"independent remainder / (mu_s - m_s):  {rest.mean():.4f}")
    print(f"SE of each mean: {math.sqrt(2 / G.size):.4f} (independent) to {math.sqrt(2 / n):.4f} (fully correlated)")


if __name__ == "__main__":
    main()
