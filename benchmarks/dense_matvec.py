"""The dense rigidity map's product: dense_rigidity._matvec against numpy's `@`, one process.

    PYTHONPATH=. python benchmarks/dense_matvec.py [configs/paper/phi_5.toml] [--rounds 10] [--steps 5]

1. The map of the scene's configuration (fast method, after a step): the product's time
   with the kernel and with `@`, each in a block of its own (a BLAS team left spinning
   would slow the other), and their largest difference.
2. The scene's fast step (2 threads) with DenseRigidity.apply as shipped, and with `@`
   put back, in alternated blocks of --steps steps of one Simulation (the two differ at
   rounding, so its trajectory is not either one's; what is compared is the time). With
   threadpoolctl importable, a third variant: `@` with BLAS held to one thread.
"""

from __future__ import annotations

import argparse
import contextlib
import time

import numpy as np

from squirmsim.fcm import dense_rigidity
from squirmsim.scene import load_scene
from squirmsim.simulation import Simulation


def blas_apply(self, p):
    return (self.matrix @ np.asarray(p, float).ravel()).reshape(-1, 5)


def block_us(fn, n=300):
    fn()
    ts = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return 1e6 * float(np.median(ts))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("scene", nargs="?", default="configs/paper/phi_5.toml")
    ap.add_argument("--rounds", type=int, default=10)
    ap.add_argument("--steps", type=int, default=5)
    a = ap.parse_args()
    over = ["output.path=/tmp/dense_matvec.h5", 'solver.method="fast"', 'solver.fft_planning="measure"']
    sim = Simulation(load_scene(a.scene, over), threads=2)
    sim.step(3)
    D = sim.model.engine.coarse.dense_rigidity
    if not isinstance(D, dense_rigidity.DenseRigidity):
        raise SystemExit(f"{a.scene}: not the dense map")
    M = D.matrix
    p = np.random.default_rng(0).normal(size=M.shape[0])
    out = np.empty_like(p)
    t_kernel = block_us(lambda: dense_rigidity._matvec(M, p, out))
    t_blas = block_us(lambda: M @ p)
    diff = float(np.abs(out - M @ p).max() / np.abs(M @ p).max())
    print(f"# {a.scene}: the map of {M.shape[0] // 5} rigid particles ({M.shape[0]}² entries), 2 threads")
    print(f"product: _matvec {t_kernel:.1f} µs, numpy @ {t_blas:.1f} µs; largest difference {diff:.1e}")
    variants = {"_matvec": (dense_rigidity.DenseRigidity.apply, contextlib.nullcontext)}
    variants["numpy @"] = (blas_apply, contextlib.nullcontext)
    try:
        import threadpoolctl

        variants["numpy @, BLAS on one thread"] = (blas_apply, lambda: threadpoolctl.threadpool_limits(1, "blas"))
    except ImportError:
        pass
    shipped = dense_rigidity.DenseRigidity.apply
    ts = {k: [] for k in variants}
    try:
        for _ in range(a.rounds):
            for k, (apply, limits) in variants.items():
                dense_rigidity.DenseRigidity.apply = apply
                with limits():
                    t0 = time.perf_counter()
                    sim.step(a.steps)
                    ts[k].append((time.perf_counter() - t0) / a.steps)
    finally:
        dense_rigidity.DenseRigidity.apply = shipped
    base = ts["_matvec"]
    for k, v in ts.items():
        ratio = np.median([x / y for x, y in zip(v, base)])
        print(f"step, {k:28s} median {np.median(v):.4f} s  (/ _matvec: {ratio:.3f}, median of {a.rounds} rounds)")


if __name__ == "__main__":
    main()
