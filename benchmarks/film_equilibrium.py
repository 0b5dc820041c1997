"""The film's Boltzmann equilibrium: Brownian spheres between stress-free walls sample a
uniform density above the wall barrier only if the integrator supplies kT dM_zz/dz
(docs/film.md; moved out of tests/test_walls.py for its ~80 s; the suite keeps the drift
itself, tests/test_walls.py::test_drifter_corrector_carries_the_walls_thermal_drift).

Six Brownian spheres (D0 = 1, rms step 0.28a at dt = 0.04) in a film 12 x 12 x 6, 10 000
steps (400 D0-times). Above the barrier (h >= 1.2a; it acts below 1.1a) the share of the
time at h < 2a is 0.8/1.8 = 0.444. The drifter-corrector must meet it within 3 SE;
Euler-Maruyama, which misses the drift, piles the spheres near the walls, where they are
slow: >= 3 SE above it. The SE is the batch means' (20 blocks). Power: the SE is set by the
D0-times (a sphere crosses the layer in ~1), not the steps; 200 D0-times left
Euler-Maruyama at +2.9 SE in one of three seeds, too short to tell it apart.

    PYTHONPATH=. python benchmarks/film_equilibrium.py [--steps 10000] [--dt 0.04] [--seeds 3 4 5]
        -> benchmarks/results/film_equilibrium.txt
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

SCENE = """
[domain]
box = [12.0, 12.0, 6.0]
walls = "stress-free"
[fluid]
viscosity = 1.0
[thermal]
kT = 18.84955592153876  # 6 pi eta a: D0 = 1
[[species]]
name = "tracer"
radius = 1.0
rigid = false
count = 6
[time]
dt = {dt}
steps = 1
seed = {seed}
[solver]
tolerance = 1e-3
"""
UNIFORM = 0.8 / 1.8


def wall_distances(model, stepper, steps, dt):
    """Each sphere's distance from the nearer wall of SCENE's film (6 high) after every
    step, (steps, spheres)."""
    Y = np.array(model.scene.species[0].positions, float)
    p = np.tile([0.0, 0.0, 1.0], (len(Y), 1))
    Z = np.empty((steps, len(Y)))
    for k in range(steps):
        Y = stepper(model, Y, p, k, dt)[0]
        Z[k] = Y[:, 2]
    return np.minimum(Z, 6.0 - Z)


def near_wall_share(stepper, seed, steps, dt):
    """Share of the time at h in [1.2a, 2a) of h in [1.2a, 3a), with its batch-means SE."""
    from squirmsim.model import Model
    from squirmsim.scene import parse_scene

    model = Model(parse_scene(SCENE.format(dt=dt, seed=seed)), threads=1)
    h = wall_distances(model, stepper, steps, dt)
    near = ((h >= 1.2) & (h < 2.0)).reshape(20, -1).sum(axis=1)
    above = (h >= 1.2).reshape(20, -1).sum(axis=1)
    share = near / above
    return float(share.mean()), float(share.std(ddof=1) / np.sqrt(share.size))


def main():
    from squirmsim.integrate.steppers import drifter_corrector, euler_maruyama

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=10000)
    ap.add_argument("--dt", type=float, default=0.04)
    ap.add_argument("--seeds", type=int, nargs="+", default=[3])
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/film_equilibrium.txt"))
    args = ap.parse_args()
    if args.steps % 20:
        sys.exit("film_equilibrium.py: --steps must be a multiple of 20 (the batch means' blocks)")
    t0 = time.perf_counter()
    lines = [f"# uniform share at h < 2a: {UNIFORM:.3f}", "# seed  integrator  share  SE  (share - uniform)/SE"]
    failed = False
    for seed in args.seeds:
        for name, stepper, ok in (
            ("drifter-corrector", drifter_corrector, lambda z: abs(z) <= 3),
            ("euler-maruyama", euler_maruyama, lambda z: z >= 3),
        ):
            share, se = near_wall_share(stepper, seed, args.steps, args.dt)
            z = (share - UNIFORM) / se
            failed |= not ok(z)
            lines.append(f"{seed}  {name:17s}  {share:.3f}  {se:.3f}  {z:+.1f}{'' if ok(z) else '  FAILS'}")
    lines.insert(
        0,
        f"# benchmarks/film_equilibrium.py --steps {args.steps} --dt {args.dt} --seeds "
        f"{' '.join(map(str, args.seeds))} ({time.perf_counter() - t0:.0f} s)",
    )
    text = "\n".join(lines) + "\n"
    print(text, end="")
    args.out.write_text(text)
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()
