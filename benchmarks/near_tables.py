"""The split map's near blocks from radial tables against the closed form, one process.

    PYTHONPATH=. python benchmarks/near_tables.py [configs/paper/phi_15.toml] [--repeat 30]

1. A step's near pairs (after two steps of the scene, fast method, 2 threads): both
   kernels' time on them (medians) and their largest difference, of the self strain d.
2. Accuracy: both against a 40-digit evaluation of the same formula (mpmath; the w-
   derivative by the same central difference, the r-derivatives exact) at 12 random
   distances in each of four ranges, the largest error of the three radial functions
   C0, C1 r², C2 r⁴ in units of d. Skipped without mpmath.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from squirmsim.fcm import split_rigidity as sr
from squirmsim.fcm.fast_pairs import _lagrange
from squirmsim.scene import load_scene
from squirmsim.simulation import Simulation


def median_ms(fn, repeat):
    fn()
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(ts))


def closed_coefficients(m, r):
    """C0, C1 r², C2 r⁴ at r in closed form: the values the tables are filled with."""
    out = np.empty((3, 1))
    sr._fill_near_table(np.array([r]), m.w, m.wf, m.xi2, m.eta, out)
    return out[:, 0]


def table_coefficients(table, r0, inv_dr, r):
    """The same read from the tables as `_tabulated_near_blocks` reads them."""
    u = (r - r0) * inv_dr + 1.0
    n = int(u)
    return np.array([_lagrange(table[k], n, u - n) for k in range(3)])


def digits40(m, r):
    import mpmath as mp

    mp.mp.dps = 40
    eta = mp.mpf(m.eta)

    def AB(x, w):
        e = mp.erf(x / (mp.sqrt(2) * w))
        g = mp.exp(-x * x / (2 * w * w))
        w2r2 = w * w / (x * x)
        A = ((1 + w2r2) * e - (mp.sqrt(2) * w / (x * mp.sqrt(mp.pi))) * g) / (8 * mp.pi * eta * x)
        B = ((1 - 3 * w2r2) * e + (3 * mp.sqrt(2) * w / (x * mp.sqrt(mp.pi))) * g) / (8 * mp.pi * eta * x**3)
        return A, B

    def coefficients(x, w):
        A1, A2 = mp.diff(lambda y: AB(y, w)[0], x), mp.diff(lambda y: AB(y, w)[0], x, 2)
        B0, B1, B2 = AB(x, w)[1], mp.diff(lambda y: AB(y, w)[1], x), mp.diff(lambda y: AB(y, w)[1], x, 2)
        P, dP = A1 / x + B0, A2 / x - A1 / x**2 + B1
        Q, dQ = B1 / x, B2 / x - B1 / x**2
        return [P, dP / (2 * x) + Q, dQ / x]

    x = mp.mpf(r)
    w, wf, xi2 = mp.mpf(m.w), mp.mpf(m.wf), mp.mpf(m.xi2)
    h = mp.mpf(1e-3) * wf
    c = xi2 / (4 * wf * h)
    a, b, p, q = (coefficients(x, ww) for ww in (w, wf, wf + h, wf - h))
    v = [a[i] - b[i] + c * p[i] - c * q[i] for i in range(3)]
    return np.array([float(v[0]), float(v[1] * x**2), float(v[2] * x**4)])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("scene", nargs="?", default="configs/paper/phi_15.toml")
    ap.add_argument("--repeat", type=int, default=30)
    a = ap.parse_args()
    over = ["output.path=/tmp/near_tables.h5", 'solver.method="fast"', 'solver.fft_planning="measure"']
    sim = Simulation(load_scene(a.scene, over), threads=2)
    sim.step(2)
    c = sim.model.engine.coarse
    m = c.dense_rigidity
    if not isinstance(m, sr.SplitRigidity):
        raise SystemExit(f"{a.scene}: the dense map, not the split one (at most {len(c.positions)} rigid)")
    Y = np.ascontiguousarray(c.positions[c.rigid])
    table, r0, inv_dr = m._near_table()
    A, B = np.empty((m.I.size, 5, 5)), np.empty((m.I.size, 5, 5))
    args = (m.w, m.wf, m.xi2, m.eta, m.basis)
    t_closed = median_ms(lambda: sr._near_blocks(Y, m.box, m.I, m.J, *args, A), a.repeat)
    t_table = median_ms(lambda: sr._tabulated_near_blocks(Y, m.box, m.I, m.J, table, r0, inv_dr, *args, B), a.repeat)
    print(f"# {a.scene}: {m.I.size} near pairs within {m.rc:.2f} µm, w = {m.w:.3f} µm, d = {m.d:.4g}, 2 threads")
    print(f"closed form {t_closed:.2f} ms, tables {t_table:.2f} ms a placement (ratio {t_table / t_closed:.3f})")
    print(
        f"largest difference {np.abs(A - B).max() / m.d:.2e} of d (largest block entry {np.abs(A).max() / m.d:.3f} d)"
    )
    try:
        import mpmath  # noqa: F401
    except ImportError:
        print("(no mpmath: the 40-digit comparison skipped)")
        return
    rng = np.random.default_rng(1)
    for lo, hi in ((1, 2), (2, 3), (3, 5), (5, m.rc / m.w)):
        ec = et = 0.0
        for r in rng.uniform(lo * m.w, hi * m.w, 12):
            ref = digits40(m, r)
            ec = max(ec, float(np.abs(closed_coefficients(m, r) - ref).max()) / m.d)
            et = max(et, float(np.abs(table_coefficients(table, r0, inv_dr, r) - ref).max()) / m.d)
        print(f"r in [{lo:g}, {hi:.3g}) w: closed form {ec:.1e} d, tables {et:.1e} d off the 40-digit values")


if __name__ == "__main__":
    main()
