"""The physics of one scene as arrays: what moves the particles, and nothing it does not need.

Builds the FCM engine (from plain parameters: fcm knows no Scene), the barrier, the
squirming modes and the random flow from a resolved Scene, and answers the stepper's
questions (integrate.protocol.SteppableModel). The rigidity CG's warm start is the
engine-independent `fcm.predictor.RigidityPredictor`. Scene problems the engines
refuse (ValueError) are reported here as SceneError. Numba's thread count is not set
here: `Simulation` sets it while it steps (threads_scope).
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np

from .fcm import accuracy
from .fcm.engine import BEATING_COARSE_ACCURACY, COARSE_ACCURACY, FCM
from .fcm.predictor import NOISY_HISTORY, RigidityPredictor
from .fcm.protocol import EngineOptions, MobilityEngine, background_grid_of
from .integrate.carried import CarriedVelocity
from .physics import squirmers
from .physics.steric import Barrier, ContactSubsteps, default_strength
from .scene_types import Scene, SceneError


def core_count() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def resolve_threads(requested: int) -> int:
    """Numba and FFTW threads follow the cores unless the scene says otherwise."""
    import numba

    n = requested if requested > 0 else core_count()
    return max(1, min(n, numba.config.NUMBA_NUM_THREADS))


def set_threads(requested: int) -> int:
    """Set Numba's thread count for the whole process (scripts that ask for it)."""
    import numba

    n = resolve_threads(requested)
    numba.set_num_threads(n)
    return n


@contextmanager
def threads_scope(n: int) -> Iterator[int]:
    """Numba's parallel kernels run on ``n`` threads inside, as before outside."""
    import numba

    before = numba.get_num_threads()
    numba.set_num_threads(n)
    try:
        yield n
    finally:
        numba.set_num_threads(before)


def envelopes(scene: Scene):
    """(species name, envelope, sigma, derivative) of every Gaussian the scene uses.

    Δ always; Θ for rigid or swimming species; `derivative` marks the envelopes whose
    spectra carry extra powers of k (squirming modes, Θ-averaged rotation of swimmers).
    """
    out = []
    for sp in scene.species:
        if sp.count == 0:
            continue
        out.append((sp.name, "Delta", accuracy.sigma_delta(sp.radius), sp.squirms))
        if sp.rigid or sp.swims:
            out.append((sp.name, "Theta", accuracy.sigma_theta(sp.radius), sp.swims))
    return out


def fast_spacing_of(scene: Scene) -> tuple[float, list]:
    """(largest spacing of the fast method's grid, the large species that set it: none where
    solver.fast_width does); ValueError where "fast" cannot apply (fcm.fast.classify)."""
    from .fcm.fast import classify, fast_spacing

    large, _ = classify(species_kinds(scene), scene.solver.fast_width)
    env = [(sg, d) for n, _, sg, d in envelopes(scene) if n in large]
    return fast_spacing(env, scene.solver.tolerance, scene.solver.fast_width)[0], large


def resolve_grid(scene: Scene) -> tuple[int, int, int]:
    tol = scene.solver.tolerance
    h_max = accuracy.max_spacing([(s, d) for _, _, s, d in envelopes(scene)], tol)
    if scene.domain.grid is None:
        return accuracy.auto_grid(scene.domain.box, h_max)
    problem = accuracy.grid_problem(scene.domain.box, scene.domain.grid, h_max, tol)
    if problem:
        raise SceneError("domain.grid", problem)
    return tuple(scene.domain.grid)


def phases_of(sp) -> np.ndarray:
    """Beat phase offsets (radians), resolved by the scene from `phase` and the seed."""
    if sp.gait.kind == "steady" or sp.phases is None:
        return np.zeros(sp.count)
    return np.asarray(sp.phases, float)


def engine_options(scene: Scene, threads: int) -> EngineOptions:
    """The scene's `[solver]` options as the engines take them."""
    sol = scene.solver
    # a beat's modes change within a step: the coarse grid must then meet more of the CG
    # tolerance itself (engine.BEATING_COARSE_ACCURACY)
    beating = any(s.count > 0 and s.swims and s.flow and s.gait.kind != "steady" for s in scene.species)
    return EngineOptions(
        tolerance=sol.tolerance,
        threads=threads,
        planning=sol.fft_planning,
        cg_max_iterations=sol.cg_max_iterations,
        precision=getattr(sol, "precision", "double"),
        coarse_accuracy=BEATING_COARSE_ACCURACY if beating else COARSE_ACCURACY,
    )


def make_engine(scene: Scene, radii, rigid, swims, squirms, threads: int, wisdom=None) -> MobilityEngine:
    """The scene's engine (solver.method), from plain arrays and options; SceneError where
    the fast method cannot apply."""
    opts = engine_options(scene, threads).kwargs()
    box = np.asarray(scene.domain.box, float)
    if scene.domain.film:
        return film_engine(scene, radii, rigid, swims, squirms, opts, wisdom)
    if scene.solver.method != "fast":
        return _full_model(scene, opts, wisdom, box, resolve_grid(scene), radii, rigid, swims)
    from .fcm.fast import check_fast  # the engine is the only difference

    try:
        check_fast(species_kinds(scene), scene.thermal.kT, box, scene.solver.fast_width)
        return _fast_model(scene, opts, wisdom, box, radii, rigid, swims, squirms)
    except ValueError as e:
        raise SceneError("solver.method", str(e)) from None


def _full_model(scene: Scene, opts: dict, wisdom, box, grid, radii, rigid, rotation, velocity=None) -> FCM:
    return FCM(
        box,
        grid,
        scene.viscosity,
        radii,
        rigid=rigid,
        rotation=rotation,
        two_grid=scene.solver.two_grid,
        wisdom=wisdom,
        velocity=velocity,
        **opts,
    )


def species_kinds(scene: Scene) -> list:
    """[(name, radius, rigid, swims)] of the species present: what the fast method classifies."""
    return [(s.name, s.radius, s.rigid, s.swims) for s in scene.species if s.count > 0]


def _fast_model(scene: Scene, opts: dict, wisdom, box, radii, rigid, rotation, squirms, grid=None):
    from .fcm.fast import FastFCM

    return FastFCM(
        box,
        scene.viscosity,
        radii,
        rigid | rotation,
        rigid=rigid,
        rotation=rotation,
        squirms=squirms,
        grid=grid,
        wisdom=wisdom,
        width=scene.solver.fast_width,
        **opts,
    )


def film_engine(scene: Scene, radii, rigid, swims, squirms, opts: dict, wisdom=None) -> MobilityEngine:
    """The film's engine (fcm.walls.MirrorWalls) around the scene's method on the doubled
    box: the film's grid (nx, ny, nz) is the doubled box's (nx, ny, 2 nz), so both walls
    are grid planes."""
    from .fcm.walls import MirrorWalls

    box = np.asarray(scene.domain.box, float)
    if scene.solver.method != "fast":
        nx, ny, nz = resolve_grid(scene)

        def make_inner(box2, radii2, rigid2, rotation2, _squirms2, velocity):
            return _full_model(scene, opts, wisdom, box2, (nx, ny, 2 * nz), radii2, rigid2, rotation2, velocity)

        return MirrorWalls(box, radii, make_inner, rigid=rigid, rotation=swims, squirms=squirms)
    try:
        h, _ = fast_spacing_of(scene)
    except ValueError as e:
        raise SceneError("solver.method", str(e)) from None
    nx, ny, nz = accuracy.smooth_grid(box, h)

    def make_fast(box2, radii2, rigid2, rotation2, squirms2, _velocity):
        return _fast_model(scene, opts, wisdom, box2, radii2, rigid2, rotation2, squirms2, (nx, ny, 2 * nz))

    try:
        return MirrorWalls(box, radii, make_fast, rigid=rigid, rotation=swims, squirms=squirms)
    except ValueError as e:
        raise SceneError("solver.method", str(e)) from None


def make_beat(species) -> squirmers.Beat | None:
    """The swimmers' beat (their modes at time t), None without swimmers."""
    U, beta, period, Ush, Bsh, ph, kinds = [], [], [], [], [], [], []
    for s in species:
        if not s.swims:
            continue
        n = s.count
        U += [s.swim_speed] * n
        beta += [s.beta] * n
        g = s.gait
        period += [g.period if g.kind != "steady" else 0.0] * n
        shape_u = None if g.kind == "steady" else (g.U.mean, tuple(g.U.sin), tuple(g.U.cos))
        shape_b = None if g.kind == "steady" else (g.B2.mean, tuple(g.B2.sin), tuple(g.B2.cos))
        Ush += [shape_u] * n
        Bsh += [shape_b] * n
        kinds += [g.kind] * n
        ph.append(phases_of(s))
    if not U:
        return None
    return squirmers.Beat(U, beta, period, Ush, Bsh, np.concatenate(ph), kinds)


def make_barrier(scene: Scene):
    """The scene's steric barrier (None when off or with a single particle)."""
    st = scene.steric
    sp_list = list(scene.species)
    radii = np.concatenate([np.full(s.count, s.radius) for s in sp_list]) if sp_list else np.zeros(0)
    if not st.enabled or (radii.size < 2 and not scene.domain.film):
        return None
    speeds = np.concatenate([np.full(s.count, s.swim_speed) for s in sp_list])
    forces = np.concatenate([np.tile(np.asarray(s.force, float), (s.count, 1)) for s in sp_list])
    strength = (
        st.strength
        if st.strength is not None
        else default_strength(radii, speeds, forces, scene.viscosity, scene.thermal.kT)
    )
    box = np.asarray(scene.domain.box, float)
    return Barrier(radii, box, strength, st.range, st.overlap_stop, st.scaling, walls=scene.domain.film)


@dataclass
class Physics:
    """What a scene switches on, for `validate` and for skipping work."""

    rigid: int
    swimmers: int
    squirmers: int
    brownian: bool
    steric: bool
    forces: bool
    time_dependent: bool


BARRIER_FORCES = ("mean", "point")


class Model:
    """The scene's physics (see the module doc).

    barrier_force: the barrier force the solve carries: "mean", the force the barrier
    exerted over the previous step (the sub-steps' average; zero before the first), or
    "point", its value at the evaluation point (for comparison). The drifter's midpoint
    has no barrier in it, so a pair pushed together (a squirmer swimming into a tracer)
    sits deeper in the barrier there than it ever gets, and the far field of that force
    kicked every neighbour each step. Measured at the half-box 10 % scene, tracers'
    MSD/(6 Δt) at 0.12 s: 45.9, 21.1, 10.0 um^2/s for dt = 1e-3, 5e-4, 2.5e-4 with "point";
    8.0, 7.6, 8.2 with "mean" (tests/test_barrier.py).
    coarse_predictor: the rigidity warm start from the coarse map's solve of each
    configuration (fcm.predictor.RigidityPredictor); False: extrapolation alone.
    """

    def __init__(
        self,
        scene: Scene,
        threads: int | None = None,
        wisdom=None,
        *,
        barrier_force: str = "mean",
        coarse_predictor: bool = True,
    ):
        if barrier_force not in BARRIER_FORCES:
            raise ValueError(f"barrier_force must be one of {BARRIER_FORCES}, not {barrier_force!r}")
        self.scene = scene
        # resolved, not set: Simulation runs its steps in threads_scope(self.threads)
        self.threads = resolve_threads(scene.solver.threads if threads is None else threads)
        self._particle_arrays(scene)
        self.beat = make_beat(scene.species)
        self.barrier = make_barrier(scene)
        # the barrier is sub-stepped within each step (stable at any dt, steric.ContactSubsteps)
        self.contacts = ContactSubsteps(self.barrier, self.eta) if self.barrier is not None else None
        self._barrier_force = barrier_force
        self._F_barrier = np.zeros((self.N, 3))  # barrier forces at the last evaluation point
        self._F_barrier_mean = np.zeros((self.N, 3))  # their sub-steps' average over the last step
        self.engine = make_engine(scene, self.radii, self.rigid, self.swims, self.squirms, self.threads, wisdom)
        self.grid = self.engine.grid
        self.noise = self.engine.random_flow(self.kT, scene.time.dt, scene.time.seed) if self.kT > 0 else None
        self._noise_cut = None  # (the random flow's field, the same flow on the background grid)
        if self.noise is not None and background_grid_of(self.engine) is not None:
            # the step's random flow cut to a grid that keeps the squirmers' strain of it,
            # for the warm start's background strain (one fine gather fewer a step)
            self.noise.on_spectrum = self._cut_noise
        # a noisy history is fitted over more points, unless a beat curves it (predictor doc)
        steady = self.beat is None or not self.beat.time_dependent
        history = NOISY_HISTORY if self.noise is not None and steady else 2
        self.predictor = RigidityPredictor(self.N, self.rigid, coarse=coarse_predictor, history=history)
        self.carried = CarriedVelocity()  # the drifter-corrector's, from one step to the next
        self.cg_iterations = 0
        self.cg_residual = 0.0
        self.warm_residual = 0.0  # of the last solve's warm start, against cg_tolerance
        self.solves = 0
        self.fine_corrections = 0  # fine rigidity corrections over the run (0 = predictor always met it)

    def _particle_arrays(self, scene: Scene) -> None:
        """Per-particle arrays in species order, and each species' slice."""
        sp_list = list(scene.species)

        def per_particle(value):
            return np.concatenate([np.full(s.count, value(s)) for s in sp_list]) if sp_list else np.zeros(0)

        self.radii = per_particle(lambda s: s.radius)
        self.N = self.radii.size
        self.slices = {}
        i0 = 0
        for s in sp_list:
            self.slices[s.name] = slice(i0, i0 + s.count)
            i0 += s.count
        self.eta = scene.viscosity
        self.box = np.asarray(scene.domain.box, float)
        self.rigid = np.concatenate([np.full(s.count, s.rigid) for s in sp_list])
        self.swims = np.concatenate([np.full(s.count, s.swims) for s in sp_list])
        self.squirms = np.concatenate([np.full(s.count, s.squirms) for s in sp_list])
        self.F_ext = np.concatenate([np.tile(np.asarray(s.force, float), (s.count, 1)) for s in sp_list])
        self.kT = scene.thermal.kT
        self.sw = np.flatnonzero(self.swims)
        self.sq = np.flatnonzero(self.squirms)

    @property
    def S(self) -> np.ndarray:
        """The rigidity warm start's last stresslets (N, 3, 3), kept with a checkpoint."""
        return self.predictor.S

    @S.setter
    def S(self, value) -> None:
        self.predictor.S = value

    @property
    def coarse_predictor(self) -> bool:
        """The constructor's coarse_predictor (the predictor's mode)."""
        return self.predictor.coarse

    @property
    def barrier_force(self) -> str:
        """The constructor's barrier_force ("mean" or "point")."""
        return self._barrier_force

    @property
    def physics(self) -> Physics:
        return Physics(
            rigid=int(self.rigid.sum()),
            swimmers=int(self.swims.sum()),
            squirmers=int(self.squirms.sum()),
            brownian=self.kT > 0,
            steric=self.barrier is not None,
            forces=bool(np.any(self.F_ext != 0)),
            time_dependent=bool(self.beat is not None and self.beat.time_dependent),
        )

    # --- the stepper's interface (integrate.protocol.SteppableModel) -----------------
    def swim_velocity(self, p: np.ndarray, t: float, span: float = 0.0) -> np.ndarray:
        V = np.zeros((self.N, 3))
        if self.beat is not None:
            V[self.sw] = self.beat.speed(t, span)[:, None] * p[self.sw]
        return V

    def random_flow(self, step: int) -> np.ndarray | None:
        return None if self.noise is None else self.noise.draw(step)

    def _cut_noise(self, spec):
        self._noise_cut = (self.noise.field, self.engine.cut_to_background_grid(spec))

    def _cut_of(self, field):
        """The random flow's cut to the background grid, when field is that flow."""
        cut = self._noise_cut
        return cut[1] if cut is not None and field is not None and field is cut[0] else None

    def noise_velocity(self, Y: np.ndarray, field: np.ndarray | None) -> np.ndarray:
        if field is None:
            return np.zeros((self.N, 3))
        self.engine.set_positions(Y)
        cut = self._cut_of(field)
        if cut is not None:
            return self.engine.velocities_with_cut(field, cut)
        V, _ = self.engine.average(field, needM=np.zeros(self.N, bool))
        return V

    def _forces(self, Y: np.ndarray) -> np.ndarray:
        """External forces plus the barrier's (see barrier_force)."""
        F = self.F_ext.copy()
        if self.barrier is not None:
            if self._barrier_force == "mean" and self.contacts is not None:
                self._F_barrier[:] = self._F_barrier_mean
            else:
                self._F_barrier[:] = 0.0
                self.barrier.forces(Y, out=self._F_barrier)
            F += self._F_barrier
        return F

    def _squirming(self, modes, p: np.ndarray):
        """(G, H, K, Vself) of the squirmers (flow = true; swimmers with flow = false just
        translate), None for each without squirmers."""
        if not self.sq.size:
            return None, None, None, None
        _, B1, B2 = modes
        iq = np.searchsorted(self.sw, self.sq)
        Hq, Gq, Vself, Kq = squirmers.squirming_modes(self.radii[self.sq], B1[iq], B2[iq], p[self.sq], self.eta)
        N = self.N
        G = np.zeros((N, 3, 3))
        H = np.zeros((N, 3))
        K = np.zeros((N, 3, 3))
        G[self.sq], H[self.sq], K[self.sq] = Gq, Hq, Kq
        return G, H, K, Vself

    def velocities(
        self, Y: np.ndarray, p: np.ndarray, t: float, background: np.ndarray | None = None, span: float = 0.0
    ) -> tuple[np.ndarray, np.ndarray]:
        N = self.N
        F = self._forces(Y)
        modes = self.beat.modes(t, span) if self.beat is not None else None
        G, H, K, Vself = self._squirming(modes, p)
        if background is None and G is None and not np.any(F):
            # nothing drives the fluid: no solve, and the warm start stays valid (S = 0 here)
            V = np.zeros((N, 3))
            W = np.zeros((N, 3))
            self.predictor.reset()
            self.cg_iterations = 0
            self.engine.rest()
        else:
            self.engine.set_positions(Y)
            sol = self.predictor.solve(self.engine, F, G, H, K, background, self._cut_of(background))
            self.cg_iterations = sol.iterations
            self.cg_residual = sol.residual
            self.warm_residual = sol.warm_residual
            self.solves += 1 + sol.iterations
            self.fine_corrections += sol.iterations
            V, W = sol.V, sol.Omega
        if self.beat is not None:
            V[self.sw] += modes[0][:, None] * p[self.sw]
            if self.sq.size:
                V[self.sq] -= Vself
        W[~self.swims] = 0.0
        return V, W

    def advance(self, Y, V, dt):
        """(Y + dt V, V), with pairs in the barrier's reach sub-stepped (steric.ContactSubsteps);
        V is the last evaluation's velocity, whose barrier forces the sub-steps correct; the
        second value is the velocity that moved the particles (V except for sub-stepped pairs)."""
        if self.contacts is None:
            return Y + dt * V, V
        out = self.contacts.advance(Y, V, dt, self._F_barrier)
        self._F_barrier_mean = self.contacts.mean_force
        return out

    def flow_field(self, out=None):
        """The total flow of the last evaluation (a new array, or written into `out`); in a
        film its planes z = 0 ... Lz (`field_shape`), both walls included."""
        if self.scene.domain.film:
            from .fcm.walls import film_field

            return np.ascontiguousarray(film_field(self.engine.last_flow_into()))
        return self.engine.last_flow_into(out)

    @property
    def field_shape(self) -> tuple:
        """The points of `flow_field` per axis: the grid's, plus the wall plane z = Lz in a film."""
        nx, ny, nz = self.grid
        return (nx, ny, nz + 1) if self.scene.domain.film else tuple(self.grid)

    @property
    def field_spacing(self) -> np.ndarray:
        return self.box / np.asarray(self.grid, float)

    # --- what a checkpoint keeps beyond positions and S ------------------------------------
    def predictor_state(self) -> dict:
        """The warm start's history (RigidityPredictor.state), the barrier's mean force and
        the drifter-corrector's carried velocity."""
        d = self.predictor.state() | self.carried.state()
        if np.any(self._F_barrier_mean):
            d["F_barrier_mean"] = self._F_barrier_mean
        return d

    def restore_predictor(self, state: dict) -> None:
        self.predictor.restore(state)
        self.carried.restore(state)
        v = state.get("F_barrier_mean")
        self._F_barrier_mean = np.zeros((self.N, 3)) if v is None else np.array(v, float)

    def wisdom(self) -> tuple:
        """FFTW wisdom of the measured plans (empty with fft_planning = "estimate")."""
        return self.engine.wisdom()

    # --- facts for validate --------------------------------------------------------
    def memory_bytes(self) -> int:
        """Bytes of the engine's grids, spectra, tables and the random flow's own field."""
        total = self.engine.memory_bytes()
        if self.noise is not None:
            total += self.noise.memory_bytes()
        return int(total)

    def diffusivity(self, radius: float) -> float:
        """Periodic-box Stokes–Einstein D = kT mu for a sphere alone in this box (model.md §2)."""
        L = float(np.cbrt(np.prod(self.box)))
        x = radius / L
        return self.kT * (1 - 2.837297 * x + 4 * x**3) / (6 * math.pi * self.eta * radius)
