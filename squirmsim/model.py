"""The physics of one scene as arrays: what moves the particles, and nothing it does not need.

Builds the FCM engine, the barrier, the squirming modes and the random flow from a
resolved Scene, and answers the stepper's questions (see integrate.steppers).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np

from .fcm import accuracy
from .fcm.engine import FCM
from .fcm.noise import RandomFlow
from .physics import squirmers
from .physics.steric import Barrier, default_strength
from .scene_types import Scene, SceneError


def core_count() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def set_threads(requested: int) -> int:
    """Numba and FFTW threads follow the cores unless the scene says otherwise."""
    import numba

    n = requested if requested > 0 else core_count()
    n = max(1, min(n, numba.config.NUMBA_NUM_THREADS))
    numba.set_num_threads(n)
    return n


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
    def __init__(self, scene: Scene, threads: int | None = None):
        self.scene = scene
        self.threads = set_threads(scene.solver.threads if threads is None else threads)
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
            U, beta, period, Ush, Bsh, ph = [], [], [], [], [], []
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
                ph.append(phases_of(s))
            self.beat = squirmers.Beat(U, beta, period, Ush, Bsh, np.concatenate(ph))
        else:
            self.beat = None

        st = scene.steric
        self.barrier = None
        if st.enabled and N > 1:
            speeds = np.concatenate([np.full(s.count, s.swim_speed) for s in sp_list])
            strength = st.strength if st.strength is not None else default_strength(
                self.radii, speeds, self.F_ext, self.eta, self.kT)
            self.barrier = Barrier(self.radii, self.box, strength, st.range, st.overlap_stop)

        if scene.solver.method == "fast":
            from .fcm.fast import make_fast_engine  # the engine is the only difference

            self.engine = make_fast_engine(scene, self)
            self.grid = self.engine.grid
            self.noise = self.engine.random_flow(self.kT, scene.time.dt, scene.time.seed) if self.kT > 0 else None
        else:
            self.engine = FCM(self.box, self.grid, self.eta, self.radii, rigid=self.rigid, rotation=self.swims,
                              tolerance=scene.solver.tolerance, threads=self.threads,
                              planning=scene.solver.fft_planning, two_grid=scene.solver.two_grid,
                              cg_max_iterations=scene.solver.cg_max_iterations)
            self.noise = RandomFlow(self.engine.stokes, self.kT, scene.time.dt, scene.time.seed) if self.kT > 0 else None
        self.S = np.zeros((N, 3, 3))  # rigidity stresslets: the CG warm start
        self.cg_iterations = 0
        self.cg_residual = 0.0
        self.solves = 0
        self.fluid_at_rest = True  # the last evaluation skipped the solve: the flow is zero

    @property
    def physics(self) -> Physics:
        return Physics(rigid=int(self.rigid.sum()), swimmers=int(self.swims.sum()),
                       squirmers=int(self.squirms.sum()), brownian=self.kT > 0,
                       steric=self.barrier is not None, forces=bool(np.any(self.F_ext != 0)),
                       time_dependent=bool(self.beat is not None and self.beat.time_dependent))

    # --- the stepper's interface -------------------------------------------------
    def swim_velocity(self, p, t):
        V = np.zeros((self.N, 3))
        if self.beat is not None:
            V[self.sw] = self.beat.speed(t)[:, None] * p[self.sw]
        return V

    def random_flow(self, step):
        return None if self.noise is None else self.noise.draw(step)

    def noise_velocity(self, Y, field):
        if field is None:
            return np.zeros((self.N, 3))
        self.engine.set_positions(Y)
        V, _ = self.engine.average(field, needM=np.zeros(self.N, bool))
        return V

    def velocities(self, Y, p, t, background=None):
        N = self.N
        F = self.F_ext.copy()
        if self.barrier is not None:
            self.barrier.forces(Y, out=F)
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
            self.cg_iterations = 0
            self.fluid_at_rest = True
        else:
            self.fluid_at_rest = False
            self.engine.set_positions(Y)
            sol = self.engine.solve(F=F, G=G, H=H, K=K, S0=self.S, background=background)
            self.S = sol.S
            self.cg_iterations = sol.iterations
            self.cg_residual = sol.residual
            self.solves += 1 + sol.iterations
            V, W = sol.V, sol.Omega
        if self.beat is not None:
            V[self.sw] += U[:, None] * p[self.sw]
            if self.sq.size:
                V[self.sq] -= Vself
        W[~self.swims] = 0.0
        return V, W

    def flow_field(self):
        """The flow of the last evaluation (the engine's buffers are stale after a skipped solve)."""
        u = self.engine.last_flow
        return np.zeros_like(u) if self.fluid_at_rest else u

    # --- facts for validate --------------------------------------------------------
    def memory_bytes(self) -> int:
        nx, ny, nz = self.grid
        real = 3 * nx * ny * nz * 8
        spec = 3 * nx * ny * (nz // 2 + 1) * 16
        green = nx * ny * (nz // 2 + 1) * 8
        total = real + spec + green
        if self.rigid.any():
            total += real
        if self.noise is not None:
            total += real + spec  # kept random field + its normal draws
        w = self.engine._tabD.shape[2]
        total += 3 * self.N * 3 * w * 8
        return int(total)

    def diffusivity(self, radius: float) -> float:
        """Periodic-box Stokes–Einstein D = kT mu for a sphere alone in this box (model.md §2)."""
        L = float(np.cbrt(np.prod(self.box)))
        x = radius / L
        return self.kT * (1 - 2.837297 * x + 4 * x ** 3) / (6 * math.pi * self.eta * radius)
