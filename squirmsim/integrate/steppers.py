"""Time steppers, independent of how velocities are computed.

A stepper asks its model only what `protocol.SteppableModel` lists (the full solve,
the step's random flow, the Δ-average of a flow alone, the swimming velocity) and
advances unwrapped positions Y and orientations p by one step. Each returns the
velocity that moved the particles, (Y_new - Y)/dt, for the trajectory file.

A model may also offer advance(Y, V, dt) -> Y_new for the position update by the last
evaluation's V (the full model sub-steps the steric barrier there, so that its stiffness
does not limit dt); without it the update is Y + dt V.

Every evaluation asks for the swimmers' modes averaged over the time it stands for (the
whole step, or its first half for a predictor): a beat of period T sampled at points
would carry a relative error ~ (k ω dt)²/24 in harmonic k (with explicit midpoint, 1.3 %
in the tracers' displacements at dt = 2e-3, 9 steps a beat, against 0.10 % with the
means; benchmarks/results/gait_dt.txt). Steady gaits are unchanged.
"""

from __future__ import annotations

import numpy as np

from ..physics.squirmers import rotate
from .protocol import SteppableModel, Stepper

StepResult = tuple[np.ndarray, np.ndarray, np.ndarray]  # (Y_new, p_new, (Y_new - Y) / dt)


def _advance(model, Y, V, dt):
    """(Y_new, the velocity that moved the particles)."""
    adv = getattr(model, "advance", None)
    return (Y + dt * V, V) if adv is None else adv(Y, V, dt)


def euler(model: SteppableModel, Y: np.ndarray, p: np.ndarray, step: int, dt: float) -> StepResult:
    t = step * dt
    V, W = model.velocities(Y, p, t + 0.5 * dt, span=dt)
    Yn, Vm = _advance(model, Y, V, dt)
    return Yn, rotate(p, dt * W), Vm


def midpoint(model: SteppableModel, Y: np.ndarray, p: np.ndarray, step: int, dt: float) -> StepResult:
    """Explicit midpoint (RK2): second order, two solves a step."""
    t = step * dt
    V1, W1 = model.velocities(Y, p, t + 0.25 * dt, span=0.5 * dt)
    Ym = _advance(model, Y, V1, 0.5 * dt)[0]
    pm = rotate(p, 0.5 * dt * W1)
    V, W = model.velocities(Ym, pm, t + 0.5 * dt, span=dt)
    Yn, Vm = _advance(model, Y, V, dt)
    return Yn, rotate(p, dt * W), Vm


def euler_maruyama(model: SteppableModel, Y: np.ndarray, p: np.ndarray, step: int, dt: float) -> StepResult:
    """Euler with the random flow: misses the thermal drift kT ∇·M (kept for comparison)."""
    t = step * dt
    field = model.random_flow(step)
    V, W = model.velocities(Y, p, t + 0.5 * dt, background=field, span=dt)
    Yn, Vm = _advance(model, Y, V, dt)
    return Yn, rotate(p, dt * W), Vm


def drifter_corrector(model: SteppableModel, Y: np.ndarray, p: np.ndarray, step: int, dt: float) -> StepResult:
    """Midpoint drifter-corrector (Delmotte & Keaveny 2015; model.md §5), second order in
    the deterministic flow.

    Drifter: the random flow alone, Δ-averaged without stresslets, plus swimming, plus the
    hydrodynamic velocity the previous step left (`carried`: for no solve, the midpoint to
    O(dt²) instead of O(dt)), moves the particles to the midpoint; the corrector solves
    everything there with the same random flow. The correlation of the two random
    velocities supplies kT ∇·M; the carried velocity is independent of this step's noise,
    so it moves the midpoint without touching that correlation.
    """
    return _drifter_corrector(model, Y, p, step, dt, carry=True)


def drifter_corrector_paper(model: SteppableModel, Y: np.ndarray, p: np.ndarray, step: int, dt: float) -> StepResult:
    """The drifter-corrector as the paper's code has it: the drifter moves by the random
    flow and swimming only (first order in the flow that advects the tracers)."""
    return _drifter_corrector(model, Y, p, step, dt, carry=False)


def _drifter_corrector(model, Y, p, step, dt, carry):
    t = step * dt
    field = model.random_flow(step)
    Vnoise = model.noise_velocity(Y, field)
    V0 = Vnoise + model.swim_velocity(p, t + 0.25 * dt, span=0.5 * dt)
    carried = model.carried.get(step, Y) if carry else None
    if carried is not None:
        V0 = V0 + carried
    Ym = Y + 0.5 * dt * V0
    V, W = model.velocities(Ym, p, t + 0.5 * dt, background=field, span=dt)
    Yn, Vm = _advance(model, Y, V, dt)
    if carry:  # what moved the particles, less this step's noise and their own swimming
        model.carried.put(step, Yn, Vm - Vnoise - model.swim_velocity(p, t + 0.5 * dt, span=dt))
    return Yn, rotate(p, dt * W), Vm


INTEGRATORS: dict[str, Stepper] = {  # the registry: time.integrator names -> steppers
    "euler": euler,
    "midpoint": midpoint,
    "euler-maruyama": euler_maruyama,
    "drifter-corrector": drifter_corrector,
    "drifter-corrector-paper": drifter_corrector_paper,
}


def choose_integrator(name: str, brownian: bool) -> str:
    """'auto': drifter-corrector with Brownian motion, else explicit midpoint."""
    if name == "auto":
        return "drifter-corrector" if brownian else "midpoint"
    return name
