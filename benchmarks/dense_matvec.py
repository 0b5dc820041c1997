"""The dense rigidity map's product: dense_rigidity._matvec against numpy's `@`, one process.

    PYTHONPATH=. python benchmarks/dense_matvec.py [configs/paper/phi_5.toml] [--rounds 10] [--steps 5]
    PYTHONPATH=. python benchmarks/dense_matvec.py configs/paper/phi_5.toml --scan 0.0449,0.05 [--blas]

1. The map of the scene's configuration (fast method, after a step): the product's time
   with the kernel and with `@`, each in a block of its own (a BLAS team left spinning
   would slow the other), and their largest difference.
2. The scene's fast step (2 threads) with DenseRigidity.apply as shipped, and with `@`
   put back, in alternated blocks of --steps steps of one Simulation (the two differ at
   rounding, so its trajectory is not either one's; what is compared is the time). With
   threadpoolctl importable, a third variant: `@` with BLAS held to one thread.

--scan F1,F2,...: instead, for each squirmer volume fraction, the fast step with the dense
map against the split map (FastFCM's dense_max_rigid above and below the count), two
Simulations in alternated blocks of --steps steps; --blas puts `@` back in the dense map
(how the cliff at n >= 136 was found).
"""

from __future__ import annotations

import argparse
import contextlib
import time

import numpy as np

from squirmsim.fcm import dense_rigidity, fast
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


def scan(path, fractions, rounds, steps, blas):
    """The dense map's step against the split map's at each volume fraction."""
    shipped_init = fast.FastFCM.__init__
    limit = [0]

    def init(self, *args, **kw):
        kw.setdefault("dense_max_rigid", limit[0])
        shipped_init(self, *args, **kw)

    shipped_apply = dense_rigidity.DenseRigidity.apply
    fast.FastFCM.__init__ = init
    if blas:
        dense_rigidity.DenseRigidity.apply = blas_apply
    try:
        product = "@" if blas else "_matvec"
        print(f"# {path}: dense map against split map, fast, 2 threads; the dense map's product by {product}")
        for f in fractions:
            sims = {}
            for name, lim in (("dense", 10**6), ("split", 0)):
                limit[0] = lim
                over = [
                    f"output.path=/tmp/dense_matvec_{name}.h5",
                    'solver.method="fast"',
                    'solver.fft_planning="measure"',
                    f"species.squirmer.volume_fraction={f}",
                ]
                sims[name] = Simulation(load_scene(path, over), threads=2)
                sims[name].step(3)
            ts = {k: [] for k in sims}
            for _ in range(rounds):
                for k, sim in sims.items():
                    t0 = time.perf_counter()
                    sim.step(steps)
                    ts[k].append((time.perf_counter() - t0) / steps)
            n = int(sims["dense"].model.engine.coarse.rigid.sum())
            ratio = np.median([x / y for x, y in zip(ts["split"], ts["dense"])])
            print(
                f"volume fraction {f}: {n} squirmers, step dense {np.median(ts['dense']):.4f} s,"
                f" split {np.median(ts['split']):.4f} s, split / dense {ratio:.3f} (median of {rounds} rounds)"
            )
    finally:
        fast.FastFCM.__init__ = shipped_init
        dense_rigidity.DenseRigidity.apply = shipped_apply


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("scene", nargs="?", default="configs/paper/phi_5.toml")
    ap.add_argument("--rounds", type=int, default=10)
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--scan", default=None, help="volume fractions, comma-separated")
    ap.add_argument("--blas", action="store_true", help="with --scan: numpy's @ in the dense map")
    a = ap.parse_args()
    if a.scan:
        scan(a.scene, [float(f) for f in a.scan.split(",")], a.rounds, a.steps, a.blas)
        return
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
