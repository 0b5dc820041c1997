"""How long Brownian spheres stay in a film's wall-barrier zone (docs/film.md, "Noticed").

Six Brownian spheres (a = 1, D0 = 1) in a film 12 x 12 x 6, the drifter-corrector, 10 000
steps: the time per unit height at h in [1.0a, 1.1a) (the barrier acts below 1.1a) and in
bins above it, each over the mean above 1.2a (1 = the uniform Boltzmann density; the
barrier's 0.85 kT at contact would give less than 1 in its zone).

    PYTHONPATH=. python benchmarks/film_barrier_zone.py [--steps 10000] -> benchmarks/results/film_barrier_zone.txt

The scene is benchmarks/film_equilibrium.py's, with this benchmark's dt and barrier strength.
"""

from __future__ import annotations

import argparse
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

EDGES = np.array([1.0, 1.1, 1.5, 2.0, 2.5, 3.0])
CASES = [(0.005, '"auto"'), (0.02, '"auto"'), (0.02, "2000.0")]


def zone_density(case, steps):
    import tomli

    from benchmarks.film_equilibrium import SCENE, wall_distances
    from squirmsim.integrate.steppers import drifter_corrector
    from squirmsim.model import Model
    from squirmsim.simulation import load_scene

    dt, strength = case
    scene = load_scene(tomli.loads(SCENE.format(dt=dt, seed=3)), [f"time.dt={dt}", f"steric.strength={strength}"])
    m = Model(scene, threads=1)
    h = wall_distances(m, drifter_corrector, steps, dt)
    dens = np.histogram(h, bins=EDGES)[0] / np.diff(EDGES)
    above = (h >= 1.2).sum() / 1.8
    return dens / above, m.barrier.strength


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=10000)
    ap.add_argument("-o", default=str(Path(__file__).parent / "results" / "film_barrier_zone.txt"))
    a = ap.parse_args()
    with ProcessPoolExecutor(len(CASES)) as pool:
        out = list(pool.map(zone_density, CASES, [a.steps] * len(CASES)))
    bins = "  ".join(f"[{lo:g},{hi:g})" for lo, hi in zip(EDGES[:-1], EDGES[1:]))
    lines = [
        f"# PYTHONPATH=. python benchmarks/film_barrier_zone.py --steps {a.steps}",
        f"# dt  F_ref  density per unit height / mean above 1.2a, h/a bins {bins}",
    ]
    for (dt, _), (dens, fref) in zip(CASES, out):
        lines.append(f"{dt:g}  {fref:.4g}  " + "  ".join(f"{d:.3f}" for d in dens))
    Path(a.o).write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
