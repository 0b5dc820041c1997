"""Speed against error: velocity error against the lattice-sum reference versus time per solve.

    PYTHONPATH=. python benchmarks/accuracy_vs_cost.py > benchmarks/results/accuracy_vs_cost.txt

Three problems, each against tests/reference/lattice.py (continuum FCM, no grid):
  spheres   4 rigid spheres (radii 1, 1, 1.5, 2) under forces in a 12^3 box;
  squirmer  one squirmer (beta = -3) alone: error of V against U (1 - 4pi/3 (a/L)^3) p
            and of Omega against 0;
  pair      two squirmers (pusher + puller) and a tracer, rigidity included.
Knobs: solver.tolerance (which sets grid, support and CG tolerance together), then the
grid alone and the support alone at tolerance 1e-4, and the CG tolerance alone.
Errors are max-norm relative to the largest reference velocity (or U); times are medians
of 5 solves (cold CG start). A plot goes to benchmarks/results/accuracy_vs_cost.png.
"""

import math
import statistics
import sys
import time

import numpy as np

from squirmsim.fcm import accuracy
from squirmsim.fcm.engine import FCM
from squirmsim.physics.squirmers import squirming_modes
from tests.reference import lattice

ETA = 1.0


def timed(fn, k=5):
    fn()
    ts = []
    for _ in range(k):
        t0 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts), out


def problems():
    L = 12.0
    rng = np.random.default_rng(2)
    Y = np.array([[2.0, 3.0, 4.0], [4.4, 3.3, 4.1], [3.0, 6.3, 5.0], [7.9, 7.0, 8.0]])
    radii = np.array([1.0, 1.0, 1.5, 2.0])
    F = rng.standard_normal((4, 3))
    ref = lattice.rigid_lattice(L, Y, radii, [True] * 4, forces=F, eta=ETA)["V"]
    yield "spheres", L, radii, dict(rigid=np.ones(4, bool)), dict(F=F), ref, None, None, Y

    p = np.array([[0.48, -0.6, 0.64]])
    U = 1.0
    radii = np.array([1.0])
    H, G, W, K = squirming_modes(radii, np.array([1.5 * U]), np.array([-4.5 * U]), p, ETA)
    ref = -U * 4 * math.pi / 3 * (1 / L) ** 3 * p  # periodic speed minus the U p added outside the engine
    yield (
        "squirmer",
        L,
        radii,
        dict(rigid=[True], rotation=[True]),
        dict(G=G, H=H, K=K),
        ref,
        W,
        np.zeros((1, 3)),
        np.array([[5.3, 6.1, 4.7]]),
    )

    Y = np.array([[3.0, 3.0, 3.0], [5.6, 3.5, 3.2], [4.0, 5.2, 3.5]])
    p = np.array([[1.0, 0.0, 0.0], [-0.6, 0.0, 0.8], [0, 0, 1.0]])
    radii = np.array([1.0, 1.0, 0.5])
    Us, betas = np.array([1.0, 1.0, 0.0]), np.array([-2.0, 2.0, 0.0])
    refd = lattice.squirmer_lattice(L, Y, radii, Us, betas, p, [True, True, False])
    H, G, W, K = squirming_modes(radii[:2], 1.5 * Us[:2], 1.5 * Us[:2] * betas[:2], p[:2], ETA)
    GG, HH, KK = np.zeros((3, 3, 3)), np.zeros((3, 3)), np.zeros((3, 3, 3))
    GG[:2], HH[:2], KK[:2] = G, H, K
    WW = np.zeros((3, 3))
    WW[:2] = W
    yield (
        "pair",
        L,
        radii,
        dict(rigid=[True, True, False], rotation=[True, True, False]),
        dict(G=GG, H=HH, K=KK),
        refd["V"] - Us[:, None] * p,
        WW,
        refd["Omega"][:2],
        Y,
    )


def measure(name, L, radii, flags, src, ref, W, Om_ref, Y, tol, grid=None, support_tol=None, cg_tol=None):
    env = [(accuracy.sigma_delta(radii.min()), name != "spheres")]
    if np.any(flags.get("rigid", False)):
        env.append((accuracy.sigma_theta(radii.min()), name != "spheres"))
    g = grid or accuracy.auto_grid((L,) * 3, accuracy.max_spacing(env, tol))
    e = FCM((L,) * 3, g, ETA, radii, tolerance=support_tol or tol, **flags)
    e.cg_tolerance = tol if cg_tol is None else cg_tol
    e.set_positions(Y)
    t, sol = timed(lambda: e.solve(**src))
    V = sol.V if W is None else sol.V - W
    scale = np.abs(ref).max() if name != "squirmer" else 1.0
    err = np.abs(V - ref).max() / scale
    if Om_ref is not None:
        k = Om_ref.shape[0]
        err = max(err, np.abs(sol.Omega[:k] - Om_ref).max() / scale)
    return g[0], int(e.m.max()), t, err, sol.iterations


def main():
    rows = []
    print("# PYTHONPATH=. python benchmarks/accuracy_vs_cost.py   (threads: NUMBA_NUM_THREADS, FFTW 1)", flush=True)
    print("# accuracy_vs_cost: error (max-norm, relative) and median time per solve", flush=True)
    print(f"{'problem':>9} {'knob':>8} {'value':>9} {'grid':>5} {'m':>3} {'cg_it':>5} {'time_s':>9} {'error':>9}")
    for prob in problems():
        name = prob[0]
        for tol in (1e-2, 1e-3, 1e-4, 1e-5, 1e-6):
            g, m, t, err, it = measure(*prob, tol)
            rows.append((name, "tol", tol, g, m, it, t, err))
            print(f"{name:>9} {'tol':>8} {tol:9.0e} {g:5d} {m:3d} {it:5d} {t:9.4f} {err:9.2e}", flush=True)
        g0 = measure(*prob, 1e-4)[0]
        for g in sorted({max(8, g0 - 8), g0 - 4, g0 + 4, g0 + 8}):
            if g % 2:
                continue
            gg, m, t, err, it = measure(*prob, 1e-4, grid=(g,) * 3)
            rows.append((name, "grid", g, gg, m, it, t, err))
            print(f"{name:>9} {'grid':>8} {g:9d} {gg:5d} {m:3d} {it:5d} {t:9.4f} {err:9.2e}", flush=True)
        for st in (1e-2, 1e-3, 1e-6):
            gg, m, t, err, it = measure(*prob, 1e-4, support_tol=st)
            rows.append((name, "support", st, gg, m, it, t, err))
            print(f"{name:>9} {'support':>8} {st:9.0e} {gg:5d} {m:3d} {it:5d} {t:9.4f} {err:9.2e}", flush=True)
        for ct in (1e-1, 1e-2, 1e-3, 1e-5):
            gg, m, t, err, it = measure(*prob, 1e-4, cg_tol=ct)
            rows.append((name, "cg_tol", ct, gg, m, it, t, err))
            print(f"{name:>9} {'cg_tol':>8} {ct:9.0e} {gg:5d} {m:3d} {it:5d} {t:9.4f} {err:9.2e}", flush=True)
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 4.5))
        for name, mk in (("spheres", "o"), ("squirmer", "s"), ("pair", "^")):
            r = [x for x in rows if x[0] == name and x[1] == "tol"]
            ax.loglog([x[6] for x in r], [x[7] for x in r], mk + "-", label=f"{name}: tolerance 1e-2..1e-6")
            for x in r:
                ax.annotate(f"{x[2]:.0e}", (x[6], x[7]), fontsize=6)
        ax.set_xlabel("time per solve (s)")
        ax.set_ylabel("relative velocity error vs lattice sum")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig("benchmarks/results/accuracy_vs_cost.png", dpi=120)
    except Exception as exc:  # the table is the result; the plot is a convenience
        print(f"# plot skipped: {exc}", file=sys.stderr)


if __name__ == "__main__":
    main()
