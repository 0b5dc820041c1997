"""Time steppers (the one registry: `INTEGRATORS`) and the model interface they use."""

from .protocol import SteppableModel, Stepper
from .steppers import INTEGRATORS, choose_integrator

__all__ = ["INTEGRATORS", "SteppableModel", "Stepper", "choose_integrator", "integrator_names"]


def integrator_names() -> tuple[str, ...]:
    """What `time.integrator` accepts: "auto" and every registered stepper."""
    return ("auto", *INTEGRATORS)
