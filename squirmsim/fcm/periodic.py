"""The periodic minimum image, the one definition every layer uses (NumPy only;
squirmsim.fcm.neighbours compiles it for the kernels).

Geometry, not physics: it lives with the engine (fcm) that needs it, and the physics
layer and placement import it from here, so fcm imports nothing of physics."""

from __future__ import annotations

import numpy as np


def min_image(d, L):
    """The periodic image of the separation ``d`` nearest to zero, for box edges ``L``:
    ``d - L * floor(d / L + 1/2)``, each component in [-L/2, L/2). Scalars or arrays
    that broadcast (e.g. (..., 3) separations with (3,) edges)."""
    return d - L * np.floor(d / L + 0.5)
