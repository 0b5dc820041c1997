"""The physics of one scene as arrays: what moves the particles, and nothing it does not need.

Builds the FCM engine, the barrier, the squirming modes and the random flow from a
resolved Scene, and answers the stepper's questions (integrate.protocol.SteppableModel).
Numba's thread count is not set here: `Simulation` sets it while it steps (threads_scope).
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np

from .fcm import accuracy
from .fcm.engine import FCM, from_five
from .fcm.noise import RandomFlow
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


def make_barrier(scene: Scene):
    """The scene's steric barrier (None when off or with a single particle)."""
    st = scene.steric
    sp_list = list(scene.species)
    radii = np.concatenate([np.full(s.count, s.radius) for s in sp_list]) if sp_list else np.zeros(0)
    if not st.enabled or radii.size < 2:
        return None
    speeds = np.concatenate([np.full(s.count, s.swim_speed) for s in sp_list])
    forces = np.concatenate([np.tile(np.asarray(s.force, float), (s.count, 1)) for s in sp_list])
    strength = (
        st.strength
        if st.strength is not None
        else default_strength(radii, speeds, forces, scene.viscosity, scene.thermal.kT)
    )
    return Barrier(radii, np.asarray(scene.domain.box, float), strength, st.range, st.overlap_stop)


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


class Model:
    def __init__(self, scene: Scene, threads: int | None = None, wisdom=None):
        self.scene = scene
        # resolved, not set: Simulation runs its steps in threads_scope(self.threads)
        self.threads = resolve_threads(scene.solver.threads if threads is None else threads)
        sp_list = [s for s in scene.species]
        self.radii = np.concatenate([np.full(s.count, s.radius) for s in sp_list]) if sp_list else np.zeros(0)
        N = self.N = self.radii.size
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
        self.grid = resolve_grid(scene) if scene.solver.method == "fcm" else None  # fast: its engine's

        sw = np.flatnonzero(self.swims)
        self.sw = sw
        self.sq = np.flatnonzero(self.squirms)
        if sw.size:
            U, beta, period, Ush, Bsh, ph, kinds = [], [], [], [], [], [], []
            for s in sp_list:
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
            self.beat = squirmers.Beat(U, beta, period, Ush, Bsh, np.concatenate(ph), kinds)
        else:
            self.beat = None

        self.barrier = make_barrier(scene)
        # the barrier is sub-stepped within each step (stable at any dt, steric.ContactSubsteps)
        self.contacts = ContactSubsteps(self.barrier, self.eta) if self.barrier is not None else None
        self._F_barrier = np.zeros((N, 3))  # barrier forces at the last evaluation point
        # The solve's barrier force is the one the barrier exerted over the previous step (the
        # sub-steps' average; zero before the first), not its value at the evaluation point:
        # the drifter's midpoint has no barrier in it, so a pair pushed together (a squirmer
        # swimming into a tracer) sits deeper in the barrier there than it ever gets, and the
        # far field of that force kicked every neighbour each step. Measured at the half-box
        # 10 % scene, tracers' MSD/(6 Δt) at 0.12 s: 45.9, 21.1, 10.0 um^2/s for dt = 1e-3,
        # 5e-4, 2.5e-4 with the evaluation-point force; 8.0, 7.6, 8.2 with this one
        # (tests/test_barrier.py). "point": the force at the evaluation point (for comparison).
        self._F_barrier_mean = np.zeros((N, 3))
        self.barrier_force = "mean"

        if scene.solver.method == "fast":
            from .fcm.fast import make_fast_engine  # the engine is the only difference

            self.engine = make_fast_engine(scene, self, wisdom)
            self.grid = self.engine.grid
            self.noise = self.engine.random_flow(self.kT, scene.time.dt, scene.time.seed) if self.kT > 0 else None
        else:
            self.engine = FCM(
                self.box,
                self.grid,
                self.eta,
                self.radii,
                rigid=self.rigid,
                rotation=self.swims,
                tolerance=scene.solver.tolerance,
                threads=self.threads,
                planning=scene.solver.fft_planning,
                two_grid=scene.solver.two_grid,
                cg_max_iterations=scene.solver.cg_max_iterations,
                precision=getattr(scene.solver, "precision", "double"),
                wisdom=wisdom,
            )
            self.noise = (
                RandomFlow(self.engine.stokes, self.kT, scene.time.dt, scene.time.seed) if self.kT > 0 else None
            )
            if self.noise is not None and self.engine.background_grid() is not None:
                # the step's random flow cut to a grid that keeps the squirmers' strain of it,
                # for the warm start's background strain (one fine gather fewer a step)
                self.noise.on_spectrum = self._cut_noise
        self._noise_cut = None  # (the random flow's field, the same flow on the background grid)
        # Rigidity stresslets of the last two solves, less their response to the random flow
        # (drawn afresh each step, so unpredictable; with the coarse predictor its self-term
        # estimate is what is taken out, otherwise its coarse-grid solve):
        # what is left follows the configuration smoothly, and its linear extrapolation
        # (solves are equally spaced in time for every stepper) is the warm start. Both
        # are checkpointed, so a resumed run predicts exactly as the uninterrupted one.
        self.S = np.zeros((N, 3, 3))
        self.S_prev = None  # None: one point of history, no extrapolation yet
        self.F_prev = self.F_prev2 = None  # forces of the last two solves (for F_change)
        self.Sc = self.Sc_prev = None  # coarse-grid stresslets of the last two solves (coarse predictor)
        # predict the warm start from the coarse grid's solve of this configuration (measured at
        # the paper's 2.2 % scene: warm residual 0.1-0.2 of the CG target instead of 1-3, so no
        # fine correction; benchmarks/results/paper_steps_after.txt); False: extrapolation alone
        self.coarse_predictor = True
        self.cg_iterations = 0
        self.cg_residual = 0.0
        self.warm_residual = 0.0  # of the last solve's warm start, against cg_tolerance
        self.solves = 0
        self.fine_corrections = 0  # fine rigidity corrections over the run (0 = predictor always met it)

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
    def swim_velocity(self, p: np.ndarray, t: float) -> np.ndarray:
        V = np.zeros((self.N, 3))
        if self.beat is not None:
            V[self.sw] = self.beat.speed(t)[:, None] * p[self.sw]
        return V

    def random_flow(self, step: int) -> np.ndarray | None:
        return None if self.noise is None else self.noise.draw(step)

    def _cut_noise(self, spec):
        self._noise_cut = (self.noise.field, self.engine.cut_to_background_grid(spec))

    def noise_velocity(self, Y: np.ndarray, field: np.ndarray | None) -> np.ndarray:
        if field is None:
            return np.zeros((self.N, 3))
        self.engine.set_positions(Y)
        cut = self._noise_cut
        if cut is not None and field is cut[0]:
            return self.engine.velocities_with_cut(field, cut[1])
        V, _ = self.engine.average(field, needM=np.zeros(self.N, bool))
        return V

    def velocities(
        self, Y: np.ndarray, p: np.ndarray, t: float, background: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        N = self.N
        F = self.F_ext.copy()
        if self.barrier is not None:
            if self.barrier_force == "mean" and self.contacts is not None:
                # the force the barrier exerted over the last step (sub-steps' average), not
                # its value at this evaluation point: see __init__
                self._F_barrier[:] = self._F_barrier_mean
            else:
                self._F_barrier[:] = 0.0
                self.barrier.forces(Y, out=self._F_barrier)
            F += self._F_barrier
        G = H = K = None
        if self.beat is not None:
            U, B1, B2 = self.beat.modes(t)
        if self.sq.size:
            # modes of squirmers only (flow = true); swimmers with flow = false just translate
            iq = np.searchsorted(self.sw, self.sq)
            Hq, Gq, Vself, Kq = squirmers.squirming_modes(self.radii[self.sq], B1[iq], B2[iq], p[self.sq], self.eta)
            G = np.zeros((N, 3, 3))
            H = np.zeros((N, 3))
            K = np.zeros((N, 3, 3))
            G[self.sq], H[self.sq], K[self.sq] = Gq, Hq, Kq
        if background is None and G is None and not np.any(F):
            # nothing drives the fluid: no solve, and the warm start stays valid (S = 0 here)
            V = np.zeros((N, 3))
            W = np.zeros((N, 3))
            self.S[:] = 0.0
            self.S_prev = None
            self.F_prev = self.F_prev2 = None
            self.Sc = self.Sc_prev = None
            self.cg_iterations = 0
            self.engine.rest()
        else:
            self.engine.set_positions(Y)
            cut = self._noise_cut
            cut = cut[1] if cut is not None and background is not None and background is cut[0] else None
            Sc = None
            S_jacobi = None  # the random flow's rigid response, its self term alone
            if self.coarse_predictor:
                # warm start = the coarse grid's solution now + the fine-coarse difference,
                # extrapolated (it follows the configuration smoothly; S alone does not)
                Sc_guess = (
                    None if self.Sc is None else (self.Sc if self.Sc_prev is None else 2.0 * self.Sc - self.Sc_prev)
                )
                rb = None
                if background is not None and self.rigid.any():
                    # the step's random flow joins the same coarse CG (one CG, not two); its
                    # response, unpredictable from step to step, is kept out of the history
                    # by its self-term estimate (the self term is ~95 % of it at 2.2 %)
                    rb = self.engine.rigid_strain(background, cut)
                    S_jacobi = np.zeros((N, 3, 3))
                    S_jacobi[self.rigid] = from_five(rb / self.engine.self_strain[self.rigid][:, None])
                    Sc_guess = S_jacobi if Sc_guess is None else Sc_guess + S_jacobi
                Sc = self.engine.coarse_rigidity(F=F, G=G, H=H, K=K, S0=Sc_guess, background_strain=rb)
                if Sc is None:
                    S_jacobi = None
            if Sc is not None and self.Sc is None:
                S0 = Sc
            elif Sc is not None and self.Sc_prev is None:
                S0 = self.S + (Sc - self.Sc)
            elif Sc is not None:
                S0 = 2.0 * self.S - self.S_prev + (Sc - (2.0 * self.Sc - self.Sc_prev))
            else:
                S0 = self.S if self.S_prev is None else 2.0 * self.S - self.S_prev
            # forces changing faster than linearly (the barrier's): their rigid response is
            # predicted on the coarse grid, so that a contact does not cost a fine correction
            # (not needed with the coarse predictor, whose solution saw this step's forces)
            F_change = None
            if Sc is not None:
                F_change = None
            elif self.S_prev is not None and self.F_prev is not None and self.F_prev2 is not None:
                F_change = F - (2.0 * self.F_prev - self.F_prev2)
            elif self.F_prev is not None:
                F_change = F - self.F_prev
            sol = self.engine.solve(
                F=F,
                G=G,
                H=H,
                K=K,
                S0=S0,
                background=background,
                predict_background=S_jacobi is None,
                F_change=F_change,
                background_cut=cut,
            )
            if Sc is not None:
                self.Sc_prev = self.Sc
                self.Sc = Sc if S_jacobi is None else Sc - S_jacobi
            self.F_prev2, self.F_prev = self.F_prev, F
            self.S_prev = self.S
            base = sol.S if sol.S_refined is None else sol.S_refined
            if S_jacobi is not None:
                base = base - S_jacobi  # differences S - Sc (all the warm start uses) unchanged
            self.S = base if sol.S_background is None else base - sol.S_background
            self.cg_iterations = sol.iterations
            self.cg_residual = sol.residual
            self.warm_residual = sol.warm_residual
            self.solves += 1 + sol.iterations
            self.fine_corrections += sol.iterations
            V, W = sol.V, sol.Omega
        if self.beat is not None:
            V[self.sw] += U[:, None] * p[self.sw]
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
        """The total flow of the last evaluation (a new array, or written into `out`)."""
        return self.engine.last_flow_into(out)

    # --- what a checkpoint keeps beyond positions and S ------------------------------------
    def predictor_state(self) -> dict:
        d = {
            "S_prev": self.S_prev,
            "F_prev": self.F_prev,
            "F_prev2": self.F_prev2,
            "Sc": self.Sc,
            "Sc_prev": self.Sc_prev,
            "F_barrier_mean": self._F_barrier_mean if np.any(self._F_barrier_mean) else None,
        }
        return {k: v for k, v in d.items() if v is not None}

    def restore_predictor(self, state: dict) -> None:
        for k in ("S_prev", "F_prev", "F_prev2", "Sc", "Sc_prev"):
            v = state.get(k)
            setattr(self, k, None if v is None else np.asarray(v, float))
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
