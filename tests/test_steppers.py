"""The drifter-corrector's order in the deterministic flow, and the velocity it carries.

Reference: explicit midpoint (second order, two solves a step) at dt = 2.5e-4, 8x below
the step tested; its own error there is ~4e-5 of a tracer's displacement
(benchmarks/results/gait_dt.txt). The scene is benchmarks/gait_dt.py's: a squirmer with
five tracers 1.5-4 radii from its surface, no Brownian motion, over 0.096 s (5.08 beats
of C. reinhardtii's gait, a multiple of every dt).
"""

import numpy as np
import pytest

from squirmsim.integrate import INTEGRATORS
from squirmsim.integrate.steppers import drifter_corrector, drifter_corrector_paper
from squirmsim.model import Model
from squirmsim.scene import parse_scene
from squirmsim.simulation import Simulation

TRACERS = [[20.0, 20.0, 31.5], [27.0, 20.0, 20.0], [20.0, 12.0, 24.0], [14.0, 26.0, 16.0], [25.0, 25.0, 27.0]]
DURATION = 0.096


def gait_scene(dt, integrator="midpoint", gait="chlamydomonas"):
    """benchmarks/gait_dt.py's scene too."""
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
steps = {int(round(DURATION / dt))}
seed = 1
integrator = "{integrator}"
[output]
path = "unused.h5"
checkpoint_every = 0
[solver]
tolerance = 1e-2
""")


def _tracer_error(gait, integrator, dt, ref):
    sim = Simulation(gait_scene(dt, integrator, gait))
    Y0 = sim.positions("tracer")
    sim.step(sim.scene.time.steps)
    d = sim.positions("tracer") - Y0
    return float(np.max(np.linalg.norm(d - ref, axis=1) / np.linalg.norm(ref, axis=1)))


def _reference(gait):
    sim = Simulation(gait_scene(2.5e-4, "midpoint", gait))
    Y0 = sim.positions("tracer")
    sim.step(sim.scene.time.steps)
    return sim.positions("tracer") - Y0


@pytest.mark.parametrize(
    "gait, within",
    [
        # steady (measured): 1.5e-4 with the carried velocity (the reference's floor),
        # 5.1e-3 with the paper's drifter (2.6e-3 at dt = 1e-3: first order)
        ("steady", 1e-3),
        # the beat at 9 steps a period, the 1 % (measured): 0.42 % (0.084 % at
        # 1e-3: second order), the paper's drifter 1.6 % (0.89 %)
        ("chlamydomonas", 1e-2),
    ],
)
def test_drifter_corrector_is_second_order_in_the_flow(gait, within):
    """At dt = 2e-3 every tracer's displacement is within `within` of the converged
    reference with the carried velocity, and not with the paper's drifter (swimming only):
    the test tells the two apart. With the carried velocity the error falls >= 3x from
    dt = 2e-3 to 1e-3 unless it is at the reference's floor (~1e-4 here); the paper's
    falls 1.6-2.6x (first order)."""
    ref = _reference(gait)
    new = _tracer_error(gait, "drifter-corrector", 2e-3, ref)
    new_half = _tracer_error(gait, "drifter-corrector", 1e-3, ref)
    paper = _tracer_error(gait, "drifter-corrector-paper", 2e-3, ref)
    paper_half = _tracer_error(gait, "drifter-corrector-paper", 1e-3, ref)
    assert new <= within, (new, paper)
    assert paper > within, (new, paper)
    assert new_half <= max(new / 3, 2e-4), (new, new_half)
    assert 1.6 <= paper / paper_half <= 2.6, (paper, paper_half)  # first order


def test_carried_velocity_only_for_the_step_that_follows():
    """A step taken again from the same positions (not where the last one ended) gets no
    carried velocity: it is the paper's step, bit for bit; a step from where the last one
    ended is not. The registry names both schemes."""
    assert INTEGRATORS["drifter-corrector"] is drifter_corrector
    assert INTEGRATORS["drifter-corrector-paper"] is drifter_corrector_paper
    sc = gait_scene(2e-3, "drifter-corrector", "steady")
    model = Model(sc)
    Y = np.concatenate([s.positions for s in sc.species]).astype(float)
    p = np.tile([0.0, 0.0, 1.0], (model.N, 1))
    Y1, p1, _ = drifter_corrector(model, Y, p, 0, sc.time.dt)
    again, _, _ = drifter_corrector(model, Y, p, 1, sc.time.dt)  # step 1, but from Y
    plain, _, _ = drifter_corrector_paper(model, Y, p, 1, sc.time.dt)
    np.testing.assert_array_equal(again, plain)
    follows, _, _ = drifter_corrector(model, Y1, p1, 1, sc.time.dt)
    plain_follows, _, _ = drifter_corrector_paper(model, Y1, p1, 1, sc.time.dt)
    assert np.max(np.abs(follows - plain_follows)) > 1e-6
