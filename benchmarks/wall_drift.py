"""The walls' thermal drift at every height the issue names, with the power to see it at 3a
(docs/film.md; the suite's tests/test_walls.py::test_drifter_corrector_carries_the_walls_thermal_drift
runs the same measurement at 3000 steps, powered at 1.5a and 2a).

Four Brownian spheres in a film 16 x 16 x 8 at h = 1.5a, 2a, 2.5a, 3a: the mean
drifter-corrector step less the Euler-Maruyama step of the same random flow, over dt kT,
against kT dM_zz/dz of the deterministic wall mobility by central differences (+-0.05a).
Each height's deviation in SE and the drift's size in SE (12 000 steps: >= 5 SE at 3a).

    PYTHONPATH=. python benchmarks/wall_drift.py [--steps 12000] -> benchmarks/results/wall_drift.txt

--method fast: the fast method's film (tests/test_walls.py's FAST_FILM: a rigid sphere of
radius 3 and four tracers at h = 1.3a, 2a, 3a and mid-film, in 40 x 40 x 14), against the
full model's M_zz of the same positions (the suite's
test_fast_method_carries_the_films_thermal_drift runs it for 700 steps).

    PYTHONPATH=. python benchmarks/wall_drift.py --method fast --steps 3000 \
        --out benchmarks/results/wall_drift_fast.txt
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np


def measure(steps, method="fcm"):
    from squirmsim.model import Model
    from squirmsim.scene import parse_scene
    from tests.test_walls import FILM_TRACERS, _dc_minus_em, _fast_film_model, _mzz_slopes

    if method == "fast":
        model, full = _fast_film_model(), _fast_film_model(method="fcm")
        idx = np.arange(1, 5)
    else:
        model = full = Model(parse_scene(FILM_TRACERS.format(dt=0.05)), threads=1)
        idx = np.arange(4)
    mean, se = _dc_minus_em(model, steps, idx)
    Y = np.concatenate([s.positions for s in model.scene.species]).astype(float)
    return Y[idx, 2], mean, se, _mzz_slopes(full.engine, Y, idx)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=12000)
    ap.add_argument("--method", choices=["fcm", "fast"], default="fcm")
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/wall_drift.txt"))
    args = ap.parse_args()
    t0 = time.perf_counter()
    h, mean, se, slope = measure(args.steps, args.method)
    lines = [
        f"# benchmarks/wall_drift.py --method {args.method} --steps {args.steps} ({time.perf_counter() - t0:.0f} s)",
        "# h/a  kT dMzz/dz  measured (z)  SE  deviation/SE  drift/SE  |x, y|/SE (largest)",
    ]
    for k in range(len(h)):
        lines.append(
            f"{h[k]:4.1f}  {slope[k]:+.4f}  {mean[k, 2]:+.4f}  {se[k, 2]:.4f}  "
            f"{(mean[k, 2] - slope[k]) / se[k, 2]:+5.2f}  {slope[k] / se[k, 2]:5.1f}  "
            f"{np.max(np.abs(mean[k, :2]) / se[k, :2]):4.2f}"
        )
    text = "\n".join(lines) + "\n"
    print(text, end="")
    args.out.write_text(text)


if __name__ == "__main__":
    main()
