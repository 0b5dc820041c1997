"""squirmsim: Brownian tracers in squirmer suspensions by the force-coupling method."""

import os as _os

# Numba's OpenMP layer spins idle threads by default; next to FFTW's own threads on a
# few cores that made every small parallel kernel cost ~15 ms (measured: the quickstart
# ran 13x slower). Passive waiting must be set before libgomp loads. Users may override.
_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

__version__ = "0.1.0"
