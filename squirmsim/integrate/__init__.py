from .steppers import INTEGRATORS, choose_integrator  # noqa: F401
