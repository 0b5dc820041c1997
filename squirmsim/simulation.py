"""The Python API: one scene, one model, one step loop.

    sim = Simulation("scene.toml")          # or a dict shaped like the TOML, or a Scene
    sim.step(100)
    x = sim.positions("tracer")              # unwrapped, (N, 3)
    sim.run("out.h5")                        # the CLI's run: H5MD file, checkpoints, resume

Everything that advances particles (the CLI's `run` and `resume`, `validate`'s timed
step, the benchmarks) goes through `Simulation.advance`, so a stepped simulation and a
written trajectory are the same numbers.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .integrate import INTEGRATORS, Stepper, choose_integrator
from .model import Model, threads_scope
from .scene_types import Scene, SceneError

SceneLike = Scene | Mapping[str, Any] | str | os.PathLike
Observer = Callable[["Simulation"], None]


class RunError(RuntimeError):
    """A run that cannot go on (overlap, non-finite velocities): one line for the user.
    ``step`` is the step that failed (the state stays at the one before it)."""

    def __init__(self, message: str, step: int | None = None):
        super().__init__(message)
        self.step = step


def load_scene(source: SceneLike, overrides: Iterable[str] = ()) -> Scene:
    """A resolved `Scene` from a TOML file path, a dict with the TOML's structure, or a Scene.

    ``overrides`` are ``"key.path=value"`` strings applied before validation (species by
    name or index: ``"species.tracer.count=10"``). Raises `SceneError` naming the key.
    A dict's relative file paths (positions = "file.npy") are relative to the current
    directory; a Scene is returned as it is (overrides are refused for it).
    """
    from . import scene as _scene

    if isinstance(source, Scene):
        if list(overrides):
            raise SceneError("overrides", "apply overrides to a TOML path or a dict, not to a resolved Scene")
        return source
    if isinstance(source, Mapping):
        import tomli_w

        try:
            text = tomli_w.dumps(_plain(source))
        except (TypeError, ValueError) as e:
            raise SceneError("scene", f"the dict is not TOML-shaped: {e}") from None
        return _scene.parse_scene(text, source="", base_dir=Path.cwd(), overrides=overrides)
    if isinstance(source, (str, os.PathLike)):
        return _scene.load_scene(source, overrides)
    raise TypeError(f"a scene is a TOML path, a dict or a Scene, not {type(source).__name__}")


def _plain(v):
    """numpy arrays and scalars as the lists and numbers TOML writes."""
    if isinstance(v, Mapping):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, np.ndarray):
        return _plain(v.tolist())
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, os.PathLike):
        return os.fspath(v)
    return v


def integrator_name(scene: Scene) -> str:
    """The stepper a scene uses: its `time.integrator`, with "auto" resolved."""
    name = choose_integrator(scene.time.integrator, scene.thermal.kT > 0)
    if scene.thermal.kT > 0 and name in ("euler", "midpoint"):
        raise SceneError(
            "time.integrator",
            f"'{name}' has no Brownian motion but thermal.kT > 0; "
            'use "drifter-corrector" (or "euler-maruyama", which misses the drift)',
        )
    return name


def initial_state(scene: Scene, model: Model) -> tuple[np.ndarray, np.ndarray]:
    """(positions, orientations) at step 0; passive particles carry p = (0, 0, 1)."""
    Y = np.concatenate([s.positions for s in scene.species]).astype(float)
    p = np.tile([0.0, 0.0, 1.0], (model.N, 1))
    for s in scene.species:
        if s.swims and s.orientations is not None:
            p[model.slices[s.name]] = s.orientations
    return Y, p


@dataclass
class StepStats:
    """What the solves cost so far (CG iterations of the rigidity solve per evaluation)."""

    integrator: str
    evaluations: int = 0
    cg_iterations_max: int = 0
    cg_iterations_sum: int = 0

    def as_dict(self) -> dict:
        return {
            "integrator": self.integrator,
            "cg_iterations_max": self.cg_iterations_max,
            "cg_iterations_sum": self.cg_iterations_sum,
            "evaluations": self.evaluations,
        }


@dataclass
class _Watch:
    callback: Observer
    every: int


@dataclass
class Pending:
    """A step computed from the current state but not yet applied (see `Simulation.advance`)."""

    Y: np.ndarray
    p: np.ndarray
    V: np.ndarray  # (Y - Y_now) / dt: the velocity the trajectory stores with the current frame


class Simulation:
    """A scene, ready to step.

    ``scene``: a TOML path, a dict with the TOML's structure (see docs/architecture.md),
    or a resolved `Scene`; ``overrides``: ``"key.path=value"`` strings as for the CLI's
    ``--set``. ``threads``: Numba and FFTW threads (default: the scene's
    ``solver.threads``, 0 = all cores). Numba's thread count is set only while this
    simulation steps and restored afterwards; nothing else process-wide is changed.

    Positions are unwrapped (they leave the box as the particles move), indexed by
    species name in `[[species]]` order.
    """

    def __init__(
        self,
        scene: SceneLike,
        *,
        overrides: Iterable[str] = (),
        threads: int | None = None,
        wisdom: tuple | None = None,
    ):
        # wisdom: FFTW wisdom of measured plans to reuse (a checkpoint's), so a resumed run
        # plans exactly as the run it continues
        self.scene: Scene = load_scene(scene, overrides)
        self.integrator: str = integrator_name(self.scene)
        self._stepper: Stepper = INTEGRATORS[self.integrator]
        self.model = Model(self.scene, threads=threads, wisdom=wisdom)
        self._Y, self._p = initial_state(self.scene, self.model)
        self._V: np.ndarray | None = None
        self._step = 0
        self._watch: list[_Watch] = []
        self.stats = StepStats(self.integrator)

    # --- state ---------------------------------------------------------------------
    @property
    def step_index(self) -> int:
        """The current step, counted from the scene's initial state (a resumed run starts
        at its checkpoint's step, not at 0)."""
        return self._step

    @property
    def time(self) -> float:
        return self._step * self.scene.time.dt

    @property
    def dt(self) -> float:
        return self.scene.time.dt

    @property
    def species(self) -> list[str]:
        return [s.name for s in self.scene.species]

    def _slice(self, species: str | None) -> slice:
        if species is None:
            return slice(None)
        try:
            return self.model.slices[species]
        except KeyError:
            raise KeyError(f"no species {species!r} (the scene has {', '.join(self.species)})") from None

    def positions(self, species: str | None = None) -> np.ndarray:
        """Unwrapped centres, (N, 3), of one species (all particles when None); a copy."""
        return self._Y[self._slice(species)].copy()

    def orientations(self, species: str | None = None) -> np.ndarray:
        """Unit swimming directions p, (N, 3); passive particles keep (0, 0, 1). A copy."""
        return self._p[self._slice(species)].copy()

    def velocities(self, species: str | None = None) -> np.ndarray:
        """The velocity of the step just taken, (Y_now - Y_before)/dt, (N, 3); a copy.

        The trajectory file stores this velocity with the frame *before* the step (frame
        n holds the velocity that moved the particles from step n).
        """
        if self._V is None:
            raise RuntimeError("no step taken yet: velocities are those of the last step")
        return self._V[self._slice(species)].copy()

    def set_state(self, step: int, Y: np.ndarray, p: np.ndarray, S: np.ndarray | None = None) -> None:
        """Continue from a stored state (a checkpoint's step, positions, orientations and
        rigidity warm start ``S``); the next step is ``step``."""
        N = self.model.N
        Y, p = np.asarray(Y, float), np.asarray(p, float)
        if Y.shape != (N, 3) or p.shape != (N, 3) or (S is not None and np.shape(S) != (N, 3, 3)):
            raise ValueError(f"state does not fit the scene's {N} particles")
        self._step, self._Y, self._p, self._V = int(step), Y, p, None
        self.model.carried.clear()  # a checkpoint's comes back with restore_predictor
        if S is not None:
            self.model.S = np.asarray(S, float)

    # --- observers -----------------------------------------------------------------
    def observe(self, callback: Observer, every: int = 1) -> Observer:
        """Call ``callback(sim)`` after every ``every``-th step (steps counted from 0, so
        a resumed run calls it at the same steps as an uninterrupted one), from `step`
        and `run` alike. Returns the callback, so it can be used as a decorator
        argument or removed with `unobserve`."""
        if int(every) < 1:
            raise ValueError(f"every must be >= 1, got {every}")
        self._watch.append(_Watch(callback, int(every)))
        return callback

    def unobserve(self, callback: Observer) -> None:
        self._watch = [w for w in self._watch if w.callback is not callback]

    def notify(self) -> None:
        """Call the observers due at the current step."""
        for w in list(self._watch):
            if self._step % w.every == 0:
                w.callback(self)

    # --- the one step loop -----------------------------------------------------------
    def advance(self) -> Pending:
        """Compute the step from the current state without applying it.

        `commit` applies it. The two halves are separate because the trajectory writes
        the current frame with the velocity of the step that leaves it, and the last
        frame's velocity is computed without moving the particles.
        """
        from .physics.steric import Overlap

        n = self._step
        try:
            Yn, pn, V = self._stepper(self.model, self._Y, self._p, n, self.dt)
        except Overlap as e:
            what = (
                f"{self.particle_name(e.i)} is across the wall z = {e.wall} (h = {e.ratio:.3f} a"
                if e.j < 0
                else f"{self.particle_name(e.i)} and {self.particle_name(e.j)} overlap (r = {e.ratio:.3f} (a_i+a_j)"
            )
            raise RunError(
                f"step {n}: {what} < steric.overlap_stop): reduce time.dt or raise steric.strength",
                step=n,
            ) from None
        st = self.stats
        st.evaluations += 1
        st.cg_iterations_max = max(st.cg_iterations_max, self.model.cg_iterations)
        st.cg_iterations_sum += self.model.cg_iterations
        if not np.all(np.isfinite(Yn)):
            raise RunError(f"non-finite positions at step {n}: reduce time.dt", step=n)
        return Pending(Yn, pn, V)

    def commit(self, pending: Pending, notify: bool = True) -> None:
        """Apply a step from `advance` and (unless ``notify`` is False: call `notify` then)
        tell the observers."""
        self._Y, self._p, self._V = pending.Y, pending.p, pending.V
        self._step += 1
        if notify:
            self.notify()

    def step(self, n: int = 1) -> Simulation:
        """Advance ``n`` steps (observers are called as they fall due). Raises `RunError`
        on an overlap or non-finite positions, leaving the state at the last good step."""
        with self.threads():
            for _ in range(int(n)):
                self.commit(self.advance())
        return self

    def threads(self):
        """A context in which Numba runs on this simulation's threads (restored on exit)."""
        return threads_scope(self.model.threads)

    def flow_field(self) -> np.ndarray:
        """The fluid velocity on the grid, (3, nx, ny, nz), of the last evaluation; a copy."""
        return np.array(self.model.flow_field(), copy=True)

    def particle_name(self, i: int) -> str:
        """``species[k]`` of global particle index ``i``."""
        for s in self.scene.species:
            sl = self.model.slices[s.name]
            if sl.start <= i < sl.stop:
                return f"{s.name}[{i - sl.start}]"
        return f"particle {i}"
