"""What a stepper may ask of a model, written down (`squirmsim.model.Model` is one).

Arrays: ``Y`` unwrapped positions and ``p`` unit orientations, both (N, 3); ``t`` the
time of the evaluation and ``span`` the width of the window around it over which the
swimmers' time-dependent modes are averaged (0: their values at t; a step's own width:
the beat integrated exactly within the step at frozen configuration); a random flow is
whatever `random_flow` returns (a grid field for `Model`), handed back unchanged to
`velocities` and `noise_velocity`.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

from .carried import CarriedVelocity


@runtime_checkable
class SteppableModel(Protocol):
    carried: CarriedVelocity  # what a drifter-corrector step hands to the next (checkpointed)

    def velocities(
        self, Y: np.ndarray, p: np.ndarray, t: float, background: Any | None = None, span: float = 0.0
    ) -> tuple[np.ndarray, np.ndarray]:
        """(V, Omega), each (N, 3): the full deterministic solve at (Y, p, t), plus the
        flow ``background`` (the step's random flow) when given, swimming included."""
        ...

    def random_flow(self, step: int) -> Any | None:
        """The random flow of ``step`` (the same for every call with that step); None at kT = 0."""
        ...

    def noise_velocity(self, Y: np.ndarray, field: Any | None) -> np.ndarray:
        """(N, 3): the Δ-average of the flow ``field`` alone (no forces, no stresslets)."""
        ...

    def swim_velocity(self, p: np.ndarray, t: float, span: float = 0.0) -> np.ndarray:
        """(N, 3): U(t) p (U averaged over the span around t) for swimmers, zero for passive particles."""
        ...


@runtime_checkable
class Stepper(Protocol):
    def __call__(
        self, model: SteppableModel, Y: np.ndarray, p: np.ndarray, step: int, dt: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One step from (Y, p) at time step * dt: (Y_new, p_new, (Y_new - Y) / dt)."""
        ...
