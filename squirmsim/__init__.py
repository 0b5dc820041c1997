"""squirmsim: Brownian tracers in squirmer suspensions by the force-coupling method.

    import squirmsim
    sim = squirmsim.Simulation("scene.toml")   # or a dict shaped like the TOML, or a Scene
    sim.step(100); sim.positions("tracer")

See docs/api.md. `Simulation`, `load_scene` and the rest are imported on first use, so
``import squirmsim`` (and the CLI's start) stays light.
"""

import os as _os

__version__ = "0.1.0"  # the one place the version is written (pyproject reads it)

# Numba's OpenMP layer spins idle threads by default (300 000 spins); next to FFTW's own
# threads on a few cores that made every small parallel kernel slow by an order of
# magnitude (README, "Reproducibility"). Passive waiting alone (0 spins) costs a wake-up of
# the team, ~70 us, at every parallel kernel and threaded transform instead: 3000 spins
# catch the next kernel of a short step and still leave the core to FFTW's threads
# (benchmarks/omp_wait.py). Both must be set before libgomp loads, so they are the only
# things importing squirmsim changes; values already set (by the user) are kept.
_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
_os.environ.setdefault("GOMP_SPINCOUNT", "3000")

_API = {
    "Simulation": "api",
    "load_scene": "simulation",
    "RunError": "simulation",
    "RunResult": "run",
    "Scene": "scene_types",
    "SceneError": "scene_types",
}

__all__ = ["__version__", *_API]


def __getattr__(name: str):
    if name in _API:
        import importlib

        value = getattr(importlib.import_module(f".{_API[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'squirmsim' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_API))
