"""squirmsim: Brownian tracers in squirmer suspensions by the force-coupling method.

    import squirmsim
    sim = squirmsim.Simulation("scene.toml")   # or a dict shaped like the TOML, or a Scene
    sim.step(100); sim.positions("tracer")

See docs/api.md. `Simulation`, `load_scene` and the rest are imported on first use, so
``import squirmsim`` (and the CLI's start) stays light.
"""

import os as _os

__version__ = "0.1.0"  # the one place the version is written (pyproject reads it)

# Numba's OpenMP layer spins idle threads by default; next to FFTW's own threads on a
# few cores that made every small parallel kernel slow by an order of magnitude
# (README, "Reproducibility"). Passive waiting must be set before libgomp loads, so it is the one
# thing importing squirmsim changes; a value already set (by the user) is kept.
_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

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
