"""What time step the chlamydomonas gait (beat period T = 0.0189 s) needs.

    PYTHONPATH=. python benchmarks/gait_dt.py [--integrator midpoint|drifter-corrector|drifter-corrector-paper] \
        [--gait steady] >> benchmarks/results/gait_dt.txt

A chlamydomonas squirmer (a = 5, mean U = 49.5 um/s, the paper's gait, mean beta 0.5)
with five tracers (a = 1) around it, no Brownian motion, the integrator asked for; the
displacements after 0.096 s (5.08 beats, a multiple of every dt) at dt = 2.5e-4, 5e-4,
1e-3, 2e-3 against dt = 1.25e-4 (the reference): relative error of the squirmer's and the
tracers' displacements. The tracers sit 1.5-4 radii from the squirmer's surface, where its oscillating flow is
strongest; solver tolerance 1e-2 (the error here is the time step's, the same grid for all).
"""

import argparse

import numpy as np

from squirmsim.simulation import Simulation
from tests.test_steppers import gait_scene as scene  # the scene tests/test_steppers.py holds to its order

T = 0.0189


def displacements(dt, integrator, gait):
    sim = Simulation(scene(dt, integrator, gait))  # the scene places the particles and orients the squirmer along z
    Y0 = sim.positions()
    sim.step(sim.scene.time.steps)
    return sim.positions() - Y0, sim.scene.time.steps


def main():
    ap = argparse.ArgumentParser()
    schemes = ("midpoint", "drifter-corrector", "drifter-corrector-paper", "euler")
    ap.add_argument("--integrator", default="midpoint", choices=schemes)
    ap.add_argument("--gait", default="chlamydomonas", choices=("chlamydomonas", "steady"))
    a = ap.parse_args()
    integrator, gait = a.integrator, a.gait
    print(
        f"# python benchmarks/gait_dt.py --integrator {integrator} --gait {gait}  (0.096 s = 5.08 beats of "
        "T = 0.0189 s; reference dt = 1.25e-4; the modes averaged over each evaluation's time span)"
    )
    ref, _ = displacements(1.25e-4, integrator, gait)
    print(f"{'dt':>8} {'T/dt':>6} {'steps':>6} {'squirmer_err':>12} {'tracer_err_max':>14} {'tracer_err_rms':>14}")
    for dt in (2.5e-4, 5e-4, 1e-3, 2e-3):
        d, n = displacements(dt, integrator, gait)
        es = np.linalg.norm(d[0] - ref[0]) / np.linalg.norm(ref[0])
        et = np.linalg.norm(d[1:] - ref[1:], axis=1) / np.linalg.norm(ref[1:], axis=1)
        print(f"{dt:8.2e} {T / dt:6.1f} {n:6d} {es:12.2e} {et.max():14.2e} {np.sqrt((et**2).mean()):14.2e}", flush=True)
    print("# tracer displacements (reference, um): " + ", ".join(f"{np.linalg.norm(x):.3f}" for x in ref[1:]))


if __name__ == "__main__":
    main()
