"""D0 in a film: kT times the in-plane self-mobility averaged over the film's height,
against the tracers-alone runs of configs/film/film.sh's `passive` stage.

A Brownian tracer of the film's FCM (a force monopole, no stresslet) has the short-time
in-plane self-diffusivity kT mu_par(z): the other tracers, unforced on average, leave
its self-mobility alone. Between the walls its density is uniform over the band
a <= z <= Lz - a (tests/test_walls.py's equilibrium test), so the film's D0 is
kT <mu_par>, the mean of mu_par over that band (symmetric about Lz/2: Gauss-Legendre
nodes on [a, Lz/2]). mu_par(z) is the full model's, one sphere in the
(Lx, Lx, Lz) film at the solver tolerance; kT is the passive scene's
(matched to D0 = 0.34 um^2/s unbounded). The runs' long-time D sits below it by the
tracers' collisions (the barrier: about 2 phi for hard spheres, phi = 1.4 % here) and
by the barrier zone's extra density (docs/film.md, "Noticed").

    PYTHONPATH=. python benchmarks/film_d0.py [--runs runs/film] [--nodes 8]

Results: benchmarks/results/film_d0.txt.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from squirmsim.analysis.diffusion import fit_msd
from squirmsim.analysis.msd import scene_msd
from squirmsim.analysis.pool import SeedPool
from tests.test_walls import film_fcm

D_UNBOUNDED = 0.34  # um^2/s: configs/film/passive.toml's match_diffusivity
ETA = 1.0  # the engine's viscosity (test_walls.ETA); mobilities are taken relative to 6 pi eta a
A = 1.0
FILMS = [(115.0, 15.0), (115.0, 20.0), (115.0, 30.0), (115.0, 60.0), (230.0, 15.0)]


def mu_parallel(lx: float, lz: float, heights) -> np.ndarray:
    """mu_xx(z) / mu0 of one sphere in the film, mu0 = 1/(6 pi eta a)."""
    box = np.array([lx, lx, lz])
    engine = film_fcm(box, [A])
    out = []
    for h in heights:
        engine.set_positions(np.array([[0.37 * lx, 0.61 * lx, h]]))
        out.append(engine.solve(F=np.array([[1.0, 0.0, 0.0]])).V[0, 0] * 6 * math.pi * ETA * A)
    return np.array(out)


def band_mean(lx: float, lz: float, nodes: int) -> float:
    x, w = np.polynomial.legendre.leggauss(nodes)
    lo, hi = A, lz / 2
    h = 0.5 * (hi - lo) * x + 0.5 * (hi + lo)
    return float(np.sum(w * mu_parallel(lx, lz, h)) / 2)


def measured(runs: Path, lx: float, lz: float):
    folder = runs / (f"passive_{lz:.1f}" + ("_wide" if lx > 115.0 else ""))
    try:
        sweep = json.loads((folder / "sweep.json").read_text())
    except (OSError, json.JSONDecodeError):
        return None
    files = [folder / r["path"] for r in sweep["runs"] if r["status"] == "done"]
    if not files:
        return None
    with SeedPool(files, "tracer", skip=0.5, seed_errors=len(files) >= 2) as p:
        fit = fit_msd(scene_msd(p))
    return fit.d_eff, fit.d_eff_se, len(files)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=Path, default=Path("runs/film"))
    ap.add_argument("--nodes", type=int, default=8)
    args = ap.parse_args(argv)
    print(f"D0 in the film: kT <mu_par> over a <= z <= Lz - a ({args.nodes} and {args.nodes + 4} Gauss nodes)")
    print("| Lx | Lz | <mu_par>/mu0 | kT <mu_par> | quadrature change | runs' D_eff (fit) | run / kT<mu> |")
    print("|---|---|---|---|---|---|---|")
    for lx, lz in FILMS:
        m = band_mean(lx, lz, args.nodes)
        m2 = band_mean(lx, lz, args.nodes + 4)
        d = D_UNBOUNDED * m2
        got = measured(args.runs, lx, lz)
        run = f"{got[0]:.4f} ± {got[1]:.4f} ({got[2]} seed(s))" if got else "not run"
        ratio = f"{got[0] / d:.3f} ± {got[1] / d:.3f}" if got else "–"
        print(f"| {lx:g} | {lz:g} | {m2:.4f} | {d:.4f} | {abs(m2 - m):.1e} | {run} | {ratio} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
