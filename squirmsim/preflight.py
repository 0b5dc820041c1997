"""Checks a scene must pass before anything is allocated or written: memory and time step.

Both are bad input (a `SceneError`, one line, exit 2), found from the scene alone:

* memory: the grid follows from the tolerance and the smallest Gaussian (`grid = "auto"`),
  so a tiny radius in a big box asks for a grid no machine holds. The buffers the engine
  will allocate (the terms of `Model.memory_bytes`) are summed from the grid size and
  compared with the memory this machine has available.
* time step: a step that moves a particle further than its own radius cannot resolve
  anything the model describes (contacts, the flow around a particle, the barrier). The
  deterministic speed of a particle is bounded by its own (force / 6 pi eta a, swimming)
  plus the fastest other particle's, which the fluid around that one carries; the
  Brownian step has rms sqrt(6 D dt), D = kT / (6 pi eta a). The refusal names the
  largest dt that would pass.
"""

from __future__ import annotations

import math
import os

import numpy as np

from .fcm import accuracy
from .scene_types import Scene, SceneError


def available_memory() -> tuple[int, int]:
    """(available, total) bytes of this machine (MemAvailable of /proc/meminfo on Linux)."""
    total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024, total
    except OSError:  # pragma: no cover - not Linux
        pass
    return total, total


def buffer_bytes(scene: Scene, grid) -> int:
    """Bytes of the engine's grid buffers and Gaussian tables (as `Model.memory_bytes`; the
    two-grid rigidity solve's coarse grid, at most an eighth of the fine one, is left out)."""
    nx, ny, nz = (int(n) for n in grid)
    single = scene.solver.precision == "single"
    real = 3 * nx * ny * nz * (4 if single else 8)
    spec = 3 * nx * ny * (nz // 2 + 1) * (8 if single else 16)
    green = nx * ny * (nz // 2 + 1) * 8
    if scene.solver.fft_planning == "measure":
        green *= 2  # the Green's function and its copy scaled for unnormalised transforms
    total = real + spec + green
    if any(s.rigid for s in scene.species):
        total += real  # the rigidity corrections' flow
    if scene.thermal.kT > 0:
        total += real + spec  # the random flow's own field and spectrum
    tol = scene.solver.tolerance
    h = min(L / n for L, n in zip(scene.domain.box, grid))
    w = max(
        (2 * accuracy.support_halfwidth(accuracy.sigma_delta(s.radius), h, tol) + 1 for s in scene.species), default=1
    )
    n_particles = sum(s.count for s in scene.species)
    total += 4 * n_particles * 3 * w * 8  # four (N, 3, w) tables: two Gaussians, distances, grid indices
    total += n_particles * 3 * 8  # support starts
    return int(total)


def _fmt(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if n < 1024 or unit == "PiB":
            return f"{n:.1f} {unit}" if unit != "B" else f"{int(n)} B"
        n /= 1024


# The fast method's engine: the large particles' FCM on its own grid plus, per group of
# small particles of one radius, an FCM on the same grid, its spectral filters and its
# filtered random flow: a few times the fast grid's buffers (Model.memory_bytes against
# buffer_bytes; tests/test_preflight.py holds the estimate to the engine's).
FAST_GROUP_FACTOR = 1.5


def fast_grid(scene: Scene):
    """(grid, number of small-particle groups) of the fast method (fcm/fast.py: the grid
    resolves the large species' envelopes alone, or solver.fast_width's), or None where
    the fast method cannot apply (its refusal is the engine's to report)."""
    from .model import fast_spacing_of

    try:
        h, large = fast_spacing_of(scene)
    except ValueError:
        return None
    sp = [s for s in scene.species if s.count > 0]
    groups = len({s.radius for s in sp if s.name not in large})
    return accuracy.smooth_grid(scene.domain.box, h), groups


def memory_needed(scene: Scene, grid=None) -> tuple[int, tuple[int, int, int]]:
    """(bytes of the engine's buffers and tables, the grid they are for), before allocating.
    A film's engine holds the doubled box (twice the points in z) and the particles' images."""
    film = 2 if scene.domain.film else 1
    if grid is None and scene.solver.method == "fast":
        fast = fast_grid(scene)
        if fast is not None:
            grid, groups = fast
            return int(film * buffer_bytes(scene, grid) * (1 + FAST_GROUP_FACTOR * groups)), grid
    if grid is None:
        from .model import resolve_grid  # grid arithmetic only: nothing is allocated

        grid = resolve_grid(scene)
    return film * buffer_bytes(scene, grid), grid


def check_memory(scene: Scene, grid=None) -> int:
    """The bytes the scene needs; SceneError when this machine cannot hold them."""
    need, grid = memory_needed(scene, grid)
    avail, total = available_memory()
    if need > avail:
        key = "domain.grid" if scene.domain.grid is not None else "solver.tolerance"
        smallest = min(s.radius for s in scene.species)
        raise SceneError(
            key,
            f"the scene needs ~{_fmt(need)} of memory ({' x '.join(map(str, grid))} grid, "
            f"its buffers and tables) but this machine has {_fmt(avail)} available "
            f"({_fmt(total)} in all); the grid follows the smallest radius ({smallest:g}) "
            f"and solver.tolerance: raise either, or shrink the box",
        )
    return need


def _stokes(scene: Scene, a: float) -> float:
    return 6.0 * math.pi * scene.viscosity * a


def speed_estimates(scene: Scene) -> list[tuple[str, float, float]]:
    """(species, deterministic speed bound, diffusivity) per species with particles."""
    own = []
    for s in scene.species:
        if s.count:
            v = float(np.linalg.norm(s.force)) / _stokes(scene, s.radius) + s.swim_speed
            own.append((s, v))
    out = []
    for s, v in own:
        # the fastest *other* particle's speed: the flow it drags along reaches this one
        others = [w for t, w in own if t is not s or t.count > 1]
        out.append((s.name, v + max(others, default=0.0), scene.thermal.kT / _stokes(scene, s.radius)))
    return out


def largest_dt(scene: Scene) -> tuple[float, str]:
    """(largest dt moving no particle further than its radius per step, what limits it)."""
    best, why = math.inf, ""
    radius = {s.name: s.radius for s in scene.species}
    for name, v, D in speed_estimates(scene):
        a = radius[name]
        if v > 0 and a / v < best:
            best = a / v
            why = (
                f"{name} (a = {a:g}) moving at up to {v:.4g}{_per(scene, 'velocity')} "
                f"(its own speed plus the fastest other particle's)"
            )
        if D > 0 and a * a / (6.0 * D) < best:
            best = a * a / (6.0 * D)
            why = f"{name} (a = {a:g}) diffusing with D = {D:.4g}{_per(scene, 'diffusivity')} (rms step sqrt(6 D dt))"
    return best, why


def _per(scene: Scene, kind: str) -> str:
    u = scene.units.of(kind)
    return f" {u}" if u else ""


def check_time_step(scene: Scene) -> None:
    dt_max, why = largest_dt(scene)
    dt = scene.time.dt
    if dt > dt_max:
        tu = _per(scene, "time")
        raise SceneError(
            "time.dt",
            f"{dt:g}{tu} moves a particle further than its own radius in one step "
            f"({why}); the largest dt that would not is {dt_max:.3g}{tu}",
        )


def check(scene: Scene) -> None:
    """Everything a scene must pass before a model is built (validate and run call this)."""
    check_time_step(scene)
    check_memory(scene)
