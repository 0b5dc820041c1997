"""What time step the chlamydomonas gait (beat period T = 0.0189 s) needs.

    python benchmarks/gait_dt.py [--integrator midpoint|drifter-corrector|drifter-corrector-paper] \
        [--gait steady] >> benchmarks/results/gait_dt.txt

A chlamydomonas squirmer (a = 5, mean U = 49.5 um/s, the paper's gait, mean beta 0.5)
with five tracers (a = 1) around it, no Brownian motion, explicit midpoint; the
displacements after 0.096 s (5.08 beats, a multiple of every dt) at dt = 2.5e-4, 5e-4,
1e-3, 2e-3 against dt = 1.25e-4 (the reference): relative error of the squirmer's and the
tracers' displacements. The tracers sit 1.5-4 radii from the squirmer's surface, where its oscillating flow is
strongest; solver tolerance 1e-2 (the error here is the time step's, the same grid for all).
"""

import argparse

import numpy as np

from squirmsim.scene import parse_scene
from squirmsim.simulation import Simulation

T = 0.0189
TRACERS = [[20.0, 20.0, 31.5], [27.0, 20.0, 20.0], [20.0, 12.0, 24.0], [14.0, 26.0, 16.0], [25.0, 25.0, 27.0]]


def scene(dt, integrator="midpoint", gait="chlamydomonas"):
    pos = ", ".join(f"[{x}, {y}, {z}]" for x, y, z in TRACERS)
    return parse_scene(f"""
[domain]
box = 40.0
grid = "auto"
[fluid]
viscosity = 1.0e-3
[thermal]
kT = 0.0
[[species]]
name = "squirmer"
radius = 5.0
count = 1
positions = [[20.0, 20.0, 20.0]]
orientations = [[0.0, 0.0, 1.0]]
swim_speed = 49.54
beta = 0.5
flow = true
gait = "{gait}"
phase = "synchronous"
rigid = true
[[species]]
name = "tracer"
radius = 1.0
count = 5
positions = [{pos}]
rigid = false
[time]
dt = {dt!r}
steps = {int(round(0.096 / dt))}
seed = 1
integrator = "{integrator}"
[output]
path = "unused.h5"
checkpoint_every = 0
[solver]
tolerance = 1e-2
""")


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
