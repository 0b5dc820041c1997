"""Time per step of the paper's scenes, deterministic and Brownian, with the share of each stage.

    python benchmarks/paper_steps.py [--steps 4] [--threads 1] [--scenes phi_0.4,phi_2.2,...] \
        > benchmarks/results/paper_steps.txt

For each scene of configs/paper/ (192^3, 1255 tracers, 12 ... 451 squirmers): the median
step without Brownian motion (thermal.kT = 0) by the explicit midpoint scheme (two
solves, what "auto" picks) and by the drifter-corrector (one solve: its drifter is the
swimming predictor alone), then with Brownian motion (the scene as shipped:
drifter-corrector); the Brownian/deterministic ratio is against the same integrator.
Also the CG corrections per step and the FFT share of the same steps (`fft` = forward +
projection + inverse, measured inside the steps).
"""

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from profile_step import profile  # noqa: E402

from squirmsim.scene import load_scene  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=4)
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--scenes", default="phi_0.4,phi_2.2,phi_10,phi_15")
    ap.add_argument("--set", dest="sets", action="append", default=[])
    a = ap.parse_args()
    print(f"# python benchmarks/paper_steps.py --steps {a.steps} --threads {a.threads} --scenes {a.scenes}"
          + "".join(f" --set {s}" for s in a.sets))
    print(f"{'scene':>12} {'N_sq':>5} {'kind':>14} {'step_s':>8} {'cg_it':>10} {'fft%':>5} {'spread%':>8} "
          f"{'gather%':>8} {'noise%':>7} {'brownian/det':>12}")
    for name in a.scenes.split(","):
        path = ROOT / "configs" / "paper" / f"{name}.toml"
        base = [f"solver.threads={a.threads}"] + a.sets
        mid = profile(load_scene(path, base + ["thermal.kT=0"]), a.steps)
        det = profile(load_scene(path, base + ["thermal.kT=0", 'time.integrator="drifter-corrector"']), a.steps)
        bro = profile(load_scene(path, base), a.steps)
        nsq = load_scene(path, base).species[0].count
        for kind, r in (("det-midpoint", mid), ("det-DC", det), ("brownian-DC", bro)):
            s = r["shares"]
            ratio = f"{bro['median_s'] / det['median_s']:12.2f}" if kind == "brownian-DC" else ""
            print(f"{name:>12} {nsq:>5} {kind:>14} {r['median_s']:8.3f} {str(r['cg']):>10} "
                  f"{100 * s.get('fft', 0):5.0f} {100 * s.get('spread', 0):8.0f} {100 * s.get('gather', 0):8.0f} "
                  f"{100 * s.get('random flow', 0):7.0f} {ratio}", flush=True)


if __name__ == "__main__":
    main()
