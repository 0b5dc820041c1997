"""Float32 grids against the lattice sum: the velocity error stays under the tolerance.

    PYTHONPATH=. python benchmarks/float32_error.py > benchmarks/results/float32_error.txt

The three problems of benchmarks/accuracy_vs_cost.py (rigid spheres, a squirmer alone,
a squirmer pair with a tracer; references from tests/reference/lattice.py), each at
tolerance 1e-2 ... 1e-6, solved with float64 grids (estimate plans) and float32 grids
(measured slab plans): max-norm relative error against the reference, and the
float32-float64 difference. float32 is fit for a tolerance when its error is below it.
"""

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from accuracy_vs_cost import ETA, problems

from squirmsim.fcm import accuracy
from squirmsim.fcm.engine import FCM


def velocities(name, L, radii, flags, src, Y, tol, precision, planning):
    env = [(accuracy.sigma_delta(radii.min()), name != "spheres")]
    if np.any(flags.get("rigid", False)):
        env.append((accuracy.sigma_theta(radii.min()), name != "spheres"))
    g = accuracy.auto_grid((L,) * 3, accuracy.max_spacing(env, tol))
    e = FCM((L,) * 3, g, ETA, radii, tolerance=tol, precision=precision, planning=planning, **flags)
    e.cg_tolerance = tol
    e.set_positions(Y)
    return e.solve(**src), g[0]


def main():
    print("# PYTHONPATH=. python benchmarks/float32_error.py")
    print(f"{'problem':>9} {'tol':>7} {'grid':>5} {'err_f64':>9} {'err_f32':>9} {'|f32-f64|':>9} {'f32<tol':>7}")
    for name, L, radii, flags, src, ref, W, Om_ref, Y in problems():
        scale = np.abs(ref).max() if name != "squirmer" else 1.0
        for tol in (1e-2, 1e-3, 1e-4, 1e-5, 1e-6):
            out = {}
            for prec, plan in (("double", "estimate"), ("single", "measure")):
                sol, g = velocities(name, L, radii, flags, src, Y, tol, prec, plan)
                V = sol.V if W is None else sol.V - W
                err = np.abs(V - ref).max() / scale
                if Om_ref is not None:
                    k = Om_ref.shape[0]
                    err = max(err, np.abs(sol.Omega[:k] - Om_ref).max() / scale)
                out[prec] = (err, V, sol.Omega)
            diff = (
                max(
                    np.abs(out["single"][1] - out["double"][1]).max(), np.abs(out["single"][2] - out["double"][2]).max()
                )
                / scale
            )
            ok = "yes" if out["single"][0] < tol else "NO"
            print(
                f"{name:>9} {tol:7.0e} {g:5d} {out['double'][0]:9.2e} {out['single'][0]:9.2e} {diff:9.2e} {ok:>7}",
                flush=True,
            )


if __name__ == "__main__":
    main()
