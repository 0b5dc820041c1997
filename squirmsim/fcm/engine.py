"""The FCM mobility engine: particles as arrays in, velocities out.

Plan / set positions / execute, like FINUFFT or libMobility: the grid, FFT plans and
support widths are fixed at construction; `set_positions` builds the Gaussian tables
of one configuration; `solve` returns the velocities of the flow driven by the given
forces, squirming modes and rigidity stresslets (plus an optional background flow,
e.g. the random flow of fluctuating hydrodynamics). What the Model asks of it is
written down in `fcm.protocol.MobilityEngine`; the warm start of the rigidity CG is
`fcm.predictor.RigidityPredictor`'s.
"""

from __future__ import annotations

import math
import time
from collections import defaultdict
from dataclasses import dataclass

import numpy as np

from . import accuracy, kernels, lanes
from .dense_rigidity import DenseRigidity
from .noise import RandomFlow
from .split_rigidity import SplitRigidity
from .stokes import SpectralStokes

# Orthonormal basis (Frobenius) of symmetric traceless 3x3 matrices: in these five
# coordinates the map S -> E of the rigidity problem is a symmetric matrix, so CG applies.
_r2, _r6 = math.sqrt(2.0), math.sqrt(6.0)
STRESSLET_BASIS = np.array(
    [
        [[1 / _r2, 0, 0], [0, -1 / _r2, 0], [0, 0, 0]],
        [[1 / _r6, 0, 0], [0, 1 / _r6, 0], [0, 0, -2 / _r6]],
        [[0, 1 / _r2, 0], [1 / _r2, 0, 0], [0, 0, 0]],
        [[0, 0, 1 / _r2], [0, 0, 0], [1 / _r2, 0, 0]],
        [[0, 0, 0], [0, 0, 1 / _r2], [0, 1 / _r2, 0]],
    ]
)


CG_TOLERANCE_FACTOR = 5.0  # the strain residual's stop, in units of the velocity tolerance
# The coarse grid's tolerance, in units of the CG tolerance. Its error on a steady forcing
# follows the configuration smoothly, and the warm start's extrapolated fine-coarse
# difference takes it out (fcm.predictor). A beat's modes change within a step, and the
# difference then changes with them: at 0.1 the C. reinhardtii scene (9.4 steps a beat)
# had a warm residual 1.2 times the CG target and a fine correction most steps (56³); at
# 0.03 (60³) it is 0.25 of the target and there are none (benchmarks/results/coarse_accuracy.txt).
COARSE_ACCURACY = 0.1
BEATING_COARSE_ACCURACY = 0.03
# The coarse solves that predict the warm start stop at this fraction of the CG tolerance
PREDICTOR_CG_FACTOR = 0.1
# Rigid particles up to this many get the dense rigidity map (use_dense_rigidity): its
# build grows like n², a coarse-grid product does not (docs/fast_method.md, "Speed").
DENSE_MAX_RIGID = 150
# The split map's far grid and near cut-off at this fraction of the CG tolerance: its products
# then agree with the dense map to ~1e-3 (the far grid's (1 + k²ξ²/2) lifts its band-edge
# error), enough for the predictor and the coarse corrections, which the fine residual
# checks: no fine CG iteration more a step at 2.2 % (L = 230) and 10 % (L = 115), measured.
SPLIT_TOLERANCE_FACTOR = 0.01

# gather_moments prefetches the supports' lines this many lines ahead where the field is
# larger than PREFETCH_MIN_BYTES (this machine's L2 is 512 KiB a core): there a support is
# read from L3 line by line. Alternated on the paper scenes' captured 1-thread gathers
# (72³ float32, 4.5 MB): 0.64-0.69x at 2.2 and 5 %, 0.79-0.88 at 10 and 15 %; on their
# 32³ rigidity grid (393 KB, in L2) 1.09-1.15x, so none there (docs/performance.md).
PREFETCH_LINES = 2
PREFETCH_MIN_BYTES = 1 << 20

# The gathers from the interleaved flow (fcm.lanes: about half the scalar loop's time a
# support point) pay a pass over the grid to interleave it first (~1 ms on one thread at
# 72³ float32, ~2.5 ms in float64 with a background): taken where a call's supports hold
# at least this many points a grid point. Captured calls, after / before, the pass
# included (benchmarks/four_lanes.py, docs/performance.md): the 1255 tracers (2.4 a grid
# point) 0.84-0.93x, phi_5's strains (1.9) 0.90x but 1.08x with a background, phi_10's
# (3.6-6.5) 0.58-0.89x but 0.96x with a background, phi_15's (5.5-9.7) 0.53-0.80x and
# 0.70-0.93x with one; the 64 squirmers at 2.2 % (0.8) 0.87-2.8x. The choice moves no bit.
LANE_POINTS = 2.0
LANE_POINTS_BACKGROUND = 4.0
# The spread into the interleaved density (kernels.spread_lanes) adds one pass over the grid
# (its components made planar again for the transforms): 0.82-0.90x the spread at 0.8-2.3
# support points a grid point (phi_2.2 with 1255 and 12 550 tracers), 0.66-0.81x at 5.5-9.7
# (phi_15), so taken from 0.75 (captured calls, 1 and 2 threads). The choice moves no bit.
SPREAD_LANE_POINTS = 0.75


def prefetch_lines(u) -> int:
    """gather_moments' `ahead` for a field u: PREFETCH_LINES where u is out of L2, else 0."""
    return PREFETCH_LINES if u.nbytes > PREFETCH_MIN_BYTES else 0


def to_five(T: np.ndarray) -> np.ndarray:
    """(n, 3, 3) -> (n, 5): coordinates of the symmetric traceless part."""
    return np.einsum("nij,kij->nk", T, STRESSLET_BASIS)


def from_five(s: np.ndarray) -> np.ndarray:
    """(n, 5) -> (n, 3, 3) symmetric traceless."""
    return np.einsum("nk,kij->nij", s, STRESSLET_BASIS)


def rotation_from_gradient(M: np.ndarray) -> np.ndarray:
    """Ω_i = ½ ε_ijk ∂_j u_k from M_ij = ∫ ∂_j u_i Θ."""
    return 0.5 * np.stack([M[:, 2, 1] - M[:, 1, 2], M[:, 0, 2] - M[:, 2, 0], M[:, 1, 0] - M[:, 0, 1]], axis=1)


@dataclass
class Solution:
    V: np.ndarray  # (N, 3) ∫ u Δ
    Omega: np.ndarray  # (N, 3) ½ ∫ (∇×u) Θ, zero where not requested
    E: np.ndarray  # (N, 3, 3) ∫ E(u) Θ, zero where not requested
    S: np.ndarray  # (N, 3, 3) rigidity stresslets (zero for non-rigid particles)
    iterations: int = 0  # fine-grid CG iterations (or two-grid corrections)
    residual: float = 0.0  # relative strain residual reached on the fine grid
    coarse_iterations: int = 0  # CG iterations on the coarse grid (two-grid solves only)
    warm_residual: float = 0.0  # relative strain residual of the warm start (before any correction)
    S_refined: np.ndarray | None = None  # S plus the coarse (or Jacobi) solve of the residual left:
    # not applied to the flow; a better base than S for predicting the next solve's S


class FCM:
    """Force-coupling method for spheres of any radii in a periodic box.

    rigid[n]: particle n's rigidity stresslet is solved (E_n = K_n).
    rotation[n]: Ω_n is wanted (swimmers' orientations); implies Θ-averaging.
    velocity[n]: V_n is wanted (default all; the fast method's small slots are not).
    sigma_theta: the Θ widths, default accuracy.sigma_theta(radii) (the fast method's small
    slots and the forces' coarse grid put other widths there).
    gather_by_particle: averages by particle (kernels.gather_moments) rather than by
    plane item: for a few large particles among many left out (the fast method's grid
    engine); both give the same numbers to rounding (tests/test_engine_contract.py).
    """

    def __init__(
        self,
        box,
        grid,
        viscosity,
        radii,
        *,
        rigid=None,
        rotation=None,
        tolerance=1e-4,
        threads=1,
        planning="estimate",
        cg_max_iterations=200,
        two_grid="auto",
        precision="double",
        wisdom=None,
        velocity=None,
        sigma_theta=None,
        gather_by_particle=False,
        coarse_accuracy=COARSE_ACCURACY,
    ):
        self.stokes = SpectralStokes(
            box, grid, viscosity, threads=threads, planning=planning, precision=precision, wisdom=wisdom
        )
        self.box = self.stokes.box
        self.grid = self.stokes.grid
        self.h = self.stokes.h
        self.eta = float(viscosity)
        self.tolerance = float(tolerance)
        # A strain residual r moves velocities by ~ r times the rigidity's share of them,
        # a share that grows with the number of rigid neighbours: 0.15 at 15 % (436
        # squirmers in the paper box), so CG_TOLERANCE_FACTOR = 5 keeps the velocity error
        # below the tolerance there (10 accepted residuals that left 2.3e-4 at tolerance
        # 2e-4 in the full model, 4e-4 in the fast one; tests/test_split_rigidity.py).
        self.cg_tolerance = CG_TOLERANCE_FACTOR * float(tolerance)
        self.cg_max_iterations = int(cg_max_iterations)
        self.radii = np.asarray(radii, float)
        N = self.N = self.radii.size
        self.rigid = np.zeros(N, bool) if rigid is None else np.asarray(rigid, bool)
        rot = np.zeros(N, bool) if rotation is None else np.asarray(rotation, bool)
        self.needM = self.rigid | rot
        self.needV = np.ones(N, bool) if velocity is None else np.array(velocity, bool)
        self.sigD = accuracy.sigma_delta(self.radii)
        self.sigT = accuracy.sigma_theta(self.radii) if sigma_theta is None else np.array(sigma_theta, float)
        self._allocate_tables()
        self._u = None  # total flow buffer, allocated when a fine rigidity correction needs it
        self._last = None  # (flow buffer, background) of the last solve
        # Self-term of the rigidity map: E = -3 S / (20 pi eta a^3) (σ_Θ is chosen for it).
        self.self_strain = 3.0 / (20.0 * math.pi * self.eta * self.radii**3)
        self.positions = None
        self._items = None
        self._active = None  # set_positions(active=): the particles with tables
        self._by_plane = None
        self._lanes = {}  # the interleaved fields of the gathers and spreads, by dtype (_lane_buffer)
        self.coarse_accuracy = float(coarse_accuracy)
        self.coarse = self._make_coarse(planning, threads, two_grid, precision)
        self.dense_rigidity = None  # use_dense_rigidity: the coarse map as a matrix
        self.gather_by_particle = bool(gather_by_particle)
        # sees the spectrum of each flow before its inverse transform (the fast method's
        # small particles filter it there), when set
        self.on_flow_spectrum = None
        # the Θ envelope's tables and the nodes' distances; an engine that only ever spreads
        # forces and averages velocities (the fast method's small-particle groups) turns
        # them off and saves half the tables' work
        self.theta_tables = True
        # wall time per stage (s), for `validate` and the benchmarks; a few perf_counter calls a solve
        self.timers = defaultdict(float)
        self.counts = defaultdict(int)

    def _allocate_tables(self):
        """The Gaussian tables' buffers, sized by the supports (Δ is the wider envelope, so
        its support covers Θ's terms too)."""
        N = self.N
        # once per width, not per particle (125 500 tracers of one width: 36 s -> nothing)
        widths, which = np.unique(self.sigD, return_inverse=True)
        per_width = [[accuracy.support_halfwidth(s, h, self.tolerance) for h in self.h] for s in widths]
        self.m = np.array(per_width, dtype=np.int64).reshape(-1, 3)[np.asarray(which).reshape(-1)].reshape(N, 3)
        self._points = np.prod(2 * self.m + 1, axis=1)  # each support's grid points (LANE_POINTS)
        self._points_total = int(self._points.sum())
        w = 2 * int(self.m.max(initial=1)) + 1
        self._tabD = np.zeros((N, 3, w))
        self._tabT = np.zeros((N, 3, w))
        self._dist = np.zeros((N, 3, w))
        self._start = np.zeros((N, 3), np.int64)
        self._idx = np.zeros((N, 3, w), np.int64)
        self._zero3 = np.zeros((N, 3))
        self._zero33 = np.zeros((N, 3, 3))

    @property
    def two_grid(self) -> bool:
        """The rigidity CG has a coarse map (grid or dense matrix): `rigid_response` applies."""
        return self.coarse is not None

    def random_flow(self, kT, dt, seed):
        """The step's random flow on this engine's grid (fcm.noise.RandomFlow)."""
        return RandomFlow(self.stokes, kT, dt, seed)

    def _make_coarse(self, planning, threads, two_grid, precision):
        """A grid for the rigidity iterations alone, when the rigid particles are large.

        The CG only moves stresslets of rigid particles, whose Θ is resolved by a grid set
        by their own widths: for squirmers five times the tracers' radius it has ~40x fewer
        points than the grid the tracers need. Its operator approximates the fine one to
        `coarse_accuracy` of the CG tolerance (a tenth unless a beat asks for more), so one
        fine correction usually converges.
        """
        if two_grid is False or two_grid == "off" or not self.rigid.any():
            return None
        r = self.radii[self.rigid]
        env = [(accuracy.sigma_theta(r.min()), True)]
        h = accuracy.max_spacing(env, self.coarse_accuracy * self.cg_tolerance)
        grid = accuracy.auto_grid(self.box, h)
        if two_grid == "auto" and any(2 * gc > gf for gc, gf in zip(grid, self.stokes.grid)):
            return None
        if any(gc >= gf for gc, gf in zip(grid, self.stokes.grid)):
            return None
        return FCM(
            self.box,
            grid,
            self.eta,
            r,
            rigid=np.ones(r.size, bool),
            tolerance=self.tolerance,
            threads=threads,
            planning=planning,
            two_grid=False,
            precision=precision,
            # strains alone, by particle: 0.72-0.79x by plane item at phi_2.2 ... phi_15
            # (13³ supports on 56³; benchmarks/results/rigidity_gathers.txt)
            gather_by_particle=True,
        )

    # --- configuration -------------------------------------------------------------
    def set_positions(self, Y, active=None):
        """Place the particles. active (indices): only these get tables and spread or are
        averaged until the next call (the others' forcing must be zero and they must not be
        asked for averages); default all."""
        t0 = time.perf_counter()
        Y = np.asarray(Y, float)
        if Y.shape != (self.N, 3):  # the kernels index without bounds checks
            raise ValueError(f"positions must have shape ({self.N}, 3), not {Y.shape}")
        self.positions = kernels.wrap_into_box(Y, self.box)
        self._by_plane = None  # average_velocity's visiting order, made on its first call
        self._active = None if active is None else np.zeros(self.N, bool)
        sel = np.arange(self.N) if active is None else np.asarray(active, np.int64)
        self._tables_for(sel)
        if self._items is None:  # set by the supports alone
            self._items = kernels.plane_items(self.m, self.N)
        self.timers["tables"] += time.perf_counter() - t0

    def _tables_for(self, sel):
        """Tables of the particles sel at the current positions (the plane lists follow at
        the next spread)."""
        grid = np.asarray(self.stokes.grid, np.int64)
        kernels.gaussian_tables(
            self.positions,
            self.sigD,
            self.sigT,
            self.m,
            self.h,
            grid,
            self._tabD,
            self._tabT,
            self._dist,
            self._start,
            sel,
            self.theta_tables,
        )
        kernels.index_tables(self._start, self.m, grid, self._idx, sel)
        # the plane lists are the spread's alone: made on its first call (many small
        # particles are only ever gathered: the fast method's tracers)
        self._planes = None
        if self._active is not None:
            self._active[sel] = True

    def _plane_lists(self):
        """For each x-plane, the (particle, x-offset) pairs of the particles with tables
        whose supports cover it (kernels.plane_lists), for spread_idx."""
        if self._active is None:
            return kernels.plane_lists(self._start, self.m, self.stokes.grid[0])
        act = np.flatnonzero(self._active)
        ptr, part, offs = kernels.plane_lists(self._start[act], self.m[act], self.stokes.grid[0])
        return ptr, act[part], offs

    def activate(self, active):
        """Give tables to these particles too (same positions): they may spread and be averaged."""
        if self._active is None:
            return
        new = np.asarray(active, np.int64)
        new = new[~self._active[new]]
        if new.size:
            t0 = time.perf_counter()
            self._tables_for(new)
            self.timers["tables"] += time.perf_counter() - t0

    def _check_active(self, need, theta=None):
        if self._active is not None and np.any(need & ~self._active):
            raise ValueError("averages asked of particles placed without tables (set_positions active=)")
        if not self.theta_tables and theta is not None and np.any(theta):
            raise ValueError("dipoles, swimming modes or strains asked of an engine without Θ tables")

    # --- the three stages of a solve ---------------------------------------------
    def spread(self, F=None, G=None, S=None, H=None, out=None):
        """Force density of the given terms into `out` (default: a new array)."""
        F = self._zero3 if F is None else np.ascontiguousarray(F, float)
        G = self._zero33 if G is None else np.ascontiguousarray(G, float)
        S = self._zero33 if S is None else np.ascontiguousarray(S, float)
        H = self._zero3 if H is None else np.ascontiguousarray(H, float)
        useD = kernels.nonzero_rows(F)
        useG = kernels.nonzero_rows(G.reshape(-1, 9))
        useT = kernels.nonzero_rows(S.reshape(-1, 9)) | kernels.nonzero_rows(H)
        self._check_active(useD | useG | useT, useT | useG)
        out = np.empty(self.stokes.real.shape, self.stokes.real_dtype) if out is None else out
        t0 = time.perf_counter()
        if self._planes is None:
            self._planes = self._plane_lists()
        ptr, part, offs = self._planes
        forcing = (self._idx, self.m, self._tabD, self._tabT, self._dist, self.sigD, self.sigT, F, G, S, H)
        points = int(self._points[useD | useG | useT].sum())
        if points >= SPREAD_LANE_POINTS * math.prod(self.stokes.grid):
            w = self._lane_buffer(out.dtype)
            kernels.zero(w)
            kernels.spread_lanes(w, ptr, part, offs, *forcing, useD, useG, useT)
            kernels.deinterleave_components(w, out)
        else:
            kernels.zero(out)
            kernels.spread_idx(out, ptr, part, offs, *forcing, useD, useG, useT)
        self.timers["spread"] += time.perf_counter() - t0
        self.counts["spread"] += 1
        return out

    def _flow(self, F=None, G=None, S=None, H=None, cut=False):
        """Velocity field of the given forcing in the solver's own buffer (overwritten by the next).

        cut: also the same flow on `background_grid` (its modes there), returned second, in
        a buffer of its own overwritten by the next cut flow.
        """
        self.spread(F, G, S, H, out=self.stokes.real)
        t0 = time.perf_counter()
        if not cut:
            u = self.stokes.solve_in_place(on_spectrum=self.on_flow_spectrum)
        else:
            u = self.stokes.solve_in_place(on_spectrum=self._cut_flow_spectrum)
            self._bg_flow[3]()
        self.timers["fft"] += time.perf_counter() - t0
        self.counts["fft"] += 1
        return (u, self._bg_flow[0]) if cut else u

    def _cut_flow_spectrum(self, spec):
        if self.on_flow_spectrum is not None:
            self.on_flow_spectrum(spec)
        kernels.truncate_spectrum(spec, self._bg_flow[1], int(self._bg_fcm.stokes.grid[2]), self._bg_factor)

    def _average_cut(self, u, ucut, background=None, background_cut=None):
        """`average` of u (+ background), the rigid particles' V and M from the same flow on
        `background_grid` (ucut + background_cut; ucut is overwritten with their sum).

        A rigid particle's averages see a flow only through its own Δ and Θ, whose transforms
        are below a hundredth of the CG tolerance beyond that grid's modes: the averages
        differ from the fine gather's by the supports' truncation (~1e-5 relative, at the
        tolerance 1e-4), and its wide supports are summed over ~20x fewer points.
        """
        rigid = self.rigid
        V, M = self.average(u, needV=self.needV & ~rigid, needM=self.needM & ~rigid, background=background)
        if background_cut is not None:
            kernels.axpy(ucut, 1.0, background_cut)
        b = self._bg_fcm
        b.set_positions(self.positions[rigid])
        V[rigid], M[rigid] = b.average(ucut)
        return V, M

    def flow(self, F=None, G=None, S=None, H=None, out=None):
        """Velocity field (3, nx, ny, nz) of the given forcing: a new array, or written into `out`."""
        u = self._flow(F, G, S, H)
        if out is None:
            return u.copy()
        np.copyto(out, u)
        return out

    def average(self, u, needV=None, needM=None, background=None):
        """(V, M): V = ∫ u Δ and M_ij = ∫ ∂_j u_i Θ at each particle (of u + background if given)."""
        needV = self.needV if needV is None else needV
        needM = self.needM if needM is None else needM
        need = np.asarray(needV, bool) | np.asarray(needM, bool)
        self._check_active(need, needM)
        if self.gather_by_particle:
            return self._gather_by_particle(u, background, np.flatnonzero(need), needM, needV)
        t0 = time.perf_counter()
        V = np.zeros((self.N, 3))
        M = np.zeros((self.N, 3, 3))
        ip, jx = self._items
        kernels.gather_planes(
            u,
            u if background is None else background,
            background is not None,
            ip,
            jx,
            self._idx,
            self.m,
            self._tabD,
            self._tabT,
            self._dist,
            self.sigT,
            np.asarray(needV, np.bool_),
            np.asarray(needM, np.bool_),
            self.stokes.cell_volume,
            V,
            M,
        )
        self.timers["gather"] += time.perf_counter() - t0
        self.counts["gather"] += 1
        return V, M

    def average_velocity(self, u, background=None):
        """V = ∫ u Δ of every particle (of u + background if given), no M: by particle in
        the order of their supports' first plane, for many small supports."""
        self._check_active(np.ones(self.N, bool))
        if self._by_plane is None:
            # the supports' first planes (which start below 0 where they wrap), counted from the lowest
            keys = self._start[:, 0] * self.stokes.grid[1] + self._start[:, 1]
            low = int(keys.min(initial=0))
            self._by_plane = kernels.stable_order(keys - low, int(keys.max(initial=0)) - low + 1)
        sel = self._by_plane
        if not self._lanes_pay(sel, background):
            return self._gather_by_particle(u, background, sel, np.zeros(self.N, bool))[0]
        t0 = time.perf_counter()
        V = np.zeros((self.N, 3))
        w = self._interleave(u, background)
        kernels.gather_velocities(w, sel, self._idx, self.m, self._tabD, self.stokes.cell_volume, V)
        self.timers["gather"] += time.perf_counter() - t0
        self.counts["gather"] += 1
        return V

    def _lanes_pay(self, sel, background) -> bool:
        """Whether the gathers of `sel` go through the interleaved flow (LANE_POINTS)."""
        need = LANE_POINTS_BACKGROUND if background is not None else LANE_POINTS
        points = self._points_total if sel.size == self.N else int(self._points[sel].sum())
        return points >= need * math.prod(self.stokes.grid)

    def _lane_buffer(self, dtype):
        """A field of this grid with its components side by side at each point (x, y, z, 4),
        one per dtype, shared by the gathers and spreads (each done with it on return)."""
        dtype = np.dtype(dtype)
        w = self._lanes.get(dtype)
        if w is None:
            w = self._lanes[dtype] = np.empty(tuple(self.stokes.grid) + (lanes.LANES,), dtype)
        return w

    def _interleave(self, u, background):
        """u (+ background, summed in float64 as gather_moments sums them) interleaved."""
        w = self._lane_buffer(np.float64 if background is not None else u.dtype)
        kernels.interleave_components(u, u if background is None else background, background is not None, w)
        return w

    def _gather_by_particle(self, u, background, sel, needM, needV=None):
        """(V, M) by particle of `sel`; V only where needV (default every particle): the
        rigidity grids' strain-only gathers skip V's sums. From the interleaved flow
        (kernels.gather_moments_lanes) where that pays, else from u (gather_moments): the
        same bits either way."""
        needV = np.asarray(np.ones(self.N, bool) if needV is None else needV, np.bool_)
        needM = np.asarray(needM, np.bool_)
        t0 = time.perf_counter()
        V = np.zeros((self.N, 3))
        M = np.zeros((self.N, 3, 3))
        tables = (sel, self._idx, self.m, self._tabD, self._tabT, self._dist, self.sigT, needV, needM)
        dV = self.stokes.cell_volume
        if self._lanes_pay(sel, background):
            kernels.gather_moments_lanes(self._interleave(u, background), *tables, dV, V, M)
        else:
            b = u if background is None else background
            kernels.gather_moments(u, b, background is not None, *tables, dV, V, M, prefetch_lines(u))
        self.timers["gather"] += time.perf_counter() - t0
        self.counts["gather"] += 1
        return V, M

    # --- mobility problem -------------------------------------------------------------
    def solve(self, F=None, G=None, H=None, K=None, S0=None, background=None, background_cut=None) -> Solution:
        """Velocities of rigid and free particles.

        F (N,3) forces; G (N,3,3) and H (N,3) squirming modes; K (N,3,3) the strain each
        rigid particle must have (the squirmers' self-strain, zero for passive spheres);
        S0 the warm start; background a flow field added to the particles' flow.
        For rigid particles, S solves ∫E(u)Θ_n = K_n by preconditioned conjugate gradients
        on the five independent components; the flow of each CG direction is accumulated so
        that the final velocities need no extra solve.

        background_cut: the background on `background_grid` (`cut_to_background_grid`):
        the rigid particles' averages are then taken from the flow's modes on that grid.
        """
        rigid = self.rigid
        nr = int(rigid.sum())
        S = np.zeros((self.N, 3, 3)) if S0 is None or nr == 0 else np.array(S0, float)
        S[~rigid] = 0.0
        if nr == 0:
            u = self._flow(F, G, None, H)
            self._last = (u, background)
            V, M = self.average(u, background=background)
            return Solution(V, rotation_from_gradient(M), _sym(M), S)
        # the rigid particles' averages from the flow's modes on the background grid
        route = self.background_grid() is not None and (background is None or background_cut is not None)
        if route:
            u, ucut = self._flow(F, G, S, H, cut=True)
        else:
            u = self._flow(F, G, S, H)
        self._last = (u, background)
        # one gather for everything: when the warm start already meets the residual it is final
        if route:
            V, M = self._average_cut(u, ucut, background, background_cut)
        else:
            V, M = self.average(u, background=background)
        Kr = np.zeros((nr, 5)) if K is None else to_five(np.asarray(K, float)[rigid])
        # B = -(map S -> E) is SPD; solve B x = E_now - K for the correction x.
        r = to_five(M[rigid]) - Kr
        s = to_five(S[rigid])
        scale = float(np.linalg.norm(r + self.self_strain[rigid][:, None] * s))
        target = self.cg_tolerance * scale
        warm = float(np.linalg.norm(r)) / scale if scale > 0 else 0.0
        it = coarse_it = 0
        if float(np.linalg.norm(r)) > target:
            if self._u is None:
                self._u = np.empty_like(u)
            utot = self._u
            np.copyto(utot, u)
            self._last = (utot, background)
            if self.coarse is None:
                V, M, r, it = self._fine_cg(utot, r, s, S, target, background)
            else:
                r, it, coarse_it = self._two_grid_cg(utot, r, s, S, target, V, M, route)
        res = float(np.linalg.norm(r)) / scale if scale > 0 else 0.0
        Sr, k = self._refined(S, r, target)
        return Solution(V, rotation_from_gradient(M), _sym(M), S, it, res, coarse_it + k, warm, Sr)

    def _fine_cg(self, utot, r, s, S, target, background):
        """CG on the fine grid alone: (V, M, residual, iterations); s and S updated, the
        directions' flows accumulated into utot."""
        rigid = self.rigid
        Sp = np.zeros((self.N, 3, 3))
        onlyM = np.zeros(self.N, bool)

        def fine_flow(p):
            Sp[rigid] = from_five(p)
            up = self._flow(S=Sp)
            _, Mp = self.average(up, needV=onlyM, needM=rigid)
            return -to_five(Mp[rigid]), up

        d = self.self_strain[rigid][:, None]
        x, r, it = _pcg(
            fine_flow, r, d, target, self.cg_max_iterations, lambda alpha, up: kernels.axpy(utot, alpha, up)
        )
        s += x
        S[rigid] = from_five(s)
        V, M = self.average(utot, background=background)
        return V, M, r, it

    def _two_grid_cg(self, utot, r, s, S, target, V, M, route):
        """Two grids: CG on the coarse grid that resolves the rigid particles, one fine
        solve per correction; the fine residual decides convergence, as without it. Each
        correction's flow is gathered at every particle at once (the averages are linear in
        u): no second gather of the total flow. V, M, s, S and utot updated in place;
        (residual, fine corrections, coarse iterations)."""
        rigid = self.rigid
        Sp = np.zeros((self.N, 3, 3))
        it = coarse_it = 0
        self._place_rigidity_map()
        while float(np.linalg.norm(r)) > target and it < self.cg_max_iterations:
            x, k = self._coarse_cg(r, 0.1 * target)
            coarse_it += k
            Sp[rigid] = from_five(x)
            if route:
                ux, uxcut = self._flow(S=Sp, cut=True)
                dV, dM = self._average_cut(ux, uxcut)
            else:
                ux = self._flow(S=Sp)
                dV, dM = self.average(ux)
            V += dV
            M += dM
            kernels.axpy(utot, 1.0, ux)
            s += x
            r = r - (-to_five(dM[rigid]))
            it += 1
        S[rigid] = from_five(s)
        return r, it, coarse_it

    def _refined(self, S, r, target):
        """S plus the solution of the accepted residual r (coarse grid, else Jacobi), and
        the coarse iterations: a better base than S for the next solve's warm start.

        An accepted residual (<= target) left in S would accumulate in an extrapolation
        from one step to the next (measured: the warm residual then grows by ~0.15 target
        per step); the residual's own solution, on the coarse grid, removes it.
        """
        k = 0
        if self.coarse is not None and float(np.linalg.norm(r)) > 0:
            xr, k = self.rigid_response(r, 0.1 * target)
        else:
            xr = r / self.self_strain[self.rigid][:, None]
        Sr = S.copy()
        Sr[self.rigid] += from_five(xr)
        return Sr, k

    def rigid_response(self, r, target):
        """(x, iterations): the stresslets x (nr, 5) whose strain at the rigid particles is
        -r under the coarse rigidity map (B x = r, B = -(map S -> E)), by Jacobi-preconditioned
        CG until |r - B x| <= target. Needs a coarse map (`two_grid`)."""
        self._place_rigidity_map()
        return self._coarse_cg(r, target)

    def _coarse_cg(self, r, target):
        """`rigid_response` on the rigidity map as last placed."""
        x, _, k = _pcg(self._coarse_apply, r, self.self_strain[self.rigid][:, None], target, self.cg_max_iterations)
        return x, k

    def force_strain(self, F) -> np.ndarray:
        """Θ-strain (nr, 5) at the rigid particles of the forces F (N, 3) alone, on the coarse
        forces' grid (`_coarse_forces`: every particle's force on a Gaussian the coarse grid
        resolves; ~1 %, an approximation good enough for a warm start). Needs `two_grid`."""
        rigid = self.rigid
        ca = self._coarse_forces()
        ca.set_positions(self.positions, active=np.flatnonzero(rigid | kernels.nonzero_rows(np.asarray(F, float))))
        _, Mf = ca.average(ca._flow(F=F), needV=np.zeros(self.N, bool), needM=rigid)
        return to_five(Mf[rigid])

    def coarse_rigidity(self, F=None, G=None, H=None, K=None, S0=None, background_strain=None) -> np.ndarray | None:
        """Rigidity stresslets of the current configuration solved on the coarse grid alone,
        CG warm-started at S0; None without a coarse grid. background_strain (nr, 5): a
        background flow's strain at the rigid particles (`background_strain`), whose rigid
        response is then solved in the same CG.

        The fine solution differs from it by what the coarse grid misses, which follows the
        configuration smoothly: predicting S as this plus the extrapolated difference tracks
        changes that an extrapolation of S alone cannot (near pairs, random turns of the
        squirmers). Forces act through `_coarse_forces` (exact widths, ~1 %).
        """
        rigid = self.rigid
        if self.coarse is None or not rigid.any():
            return None
        S = np.zeros((self.N, 3, 3)) if S0 is None else np.array(S0, float)
        S[~rigid] = 0.0
        r = self._coarse_strain(F, G, H, S)
        if K is not None:
            r -= to_five(np.asarray(K, float)[rigid])
        if background_strain is not None:
            r += background_strain
        d = self.self_strain[rigid][:, None]
        scale = float(np.linalg.norm(r + d * to_five(S[rigid])))
        target = PREDICTOR_CG_FACTOR * self.cg_tolerance * scale
        x, _, k = _pcg(self._coarse_apply, r, d, target, self.cg_max_iterations)
        self.counts["coarse_rigidity_it"] += k
        S[rigid] += from_five(x)
        return S

    def _coarse_strain(self, F, G, H, S):
        """Θ-strain (nr, 5) at the rigid particles of the forcing and stresslets S, on the
        coarse grid (the rigidity map placed for this configuration on the way)."""
        rigid = self.rigid
        c = self.coarse
        r = np.zeros((int(rigid.sum()), 5))
        # the non-rigid particles' forcing: forces, and potential dipoles (the fast method's
        # forced small particles carry one, on ∇²Θ of their Δ's width)
        Hn = None if H is None else np.where(rigid[:, None], 0.0, np.asarray(H, float))
        ca = None
        if (F is not None and np.any(F != 0)) or (Hn is not None and np.any(Hn != 0)):
            ca = self._coarse_forces()
            # tables for the particles it spreads or averages: the rigid ones and the forced
            act = rigid.copy()
            for X in (F, H):
                if X is not None:
                    act |= kernels.nonzero_rows(np.asarray(X, float))
            ca.set_positions(self.positions, active=np.flatnonzero(act))
        self._place_rigidity_map()
        if ca is not None and self._coarse_forces_is_coarse():
            # every term in one flow: the forces' grid has the coarse grid's own Gaussians at
            # the rigid particles (the fast method's grid engine, whose narrowest width is Θ's)
            Gr = None if G is None else np.where(rigid[:, None, None], np.asarray(G, float), 0.0)
            _, Mc = ca.average(ca._flow(F=F, G=Gr, S=S, H=H), needV=np.zeros(self.N, bool), needM=rigid)
            r += to_five(Mc[rigid])
        else:
            if ca is not None:
                _, Mf = ca.average(ca._flow(F=F, H=Hn), needV=np.zeros(self.N, bool), needM=rigid)
                r += to_five(Mf[rigid])
            Gr = None if G is None else np.asarray(G, float)[rigid]
            Hr = None if H is None else np.asarray(H, float)[rigid]
            c.set_positions(self.positions[rigid])
            _, Mc = c.average(c._flow(G=Gr, S=S[rigid], H=Hr), needV=np.zeros(c.N, bool))
            r += to_five(Mc)
        return r

    def background_grid(self):
        """The rigid particles on the coarsest grid that keeps their Θ-strain of any flow:
        the one whose Nyquist wavenumber k_N has Θ's transform exp(-k_N² σ_Θ² / 2) at most
        a hundredth of the CG tolerance (the modes it drops then move that strain by about
        as much, measured on the random flow). None without a coarse grid or when that grid
        is not coarser than the fine one. Built once (plans included) on the first call.
        """
        if self.coarse is None:
            return None
        if getattr(self, "_bg_fcm", None) is None:
            sT = float(self.sigT[self.rigid].min())
            kN = math.sqrt(2.0 * math.log(1.0 / (0.01 * self.cg_tolerance))) / sT
            grid = accuracy.auto_grid(self.box, math.pi / kN)
            if any(g >= n for g, n in zip(grid, self.stokes.grid)):
                self._bg_fcm = False
            else:
                st = self.stokes
                self._bg_fcm = FCM(
                    self.box,
                    grid,
                    self.eta,
                    self.radii[self.rigid],
                    rigid=np.ones(int(self.rigid.sum()), bool),
                    tolerance=self.tolerance,
                    threads=st.threads,
                    planning=st.planning,
                    two_grid=False,
                    precision=st.precision,
                )
                self._bg_buffers = self._bg_fcm.stokes.make_buffers()  # the background's cut
                self._bg_flow = self._bg_fcm.stokes.make_buffers()  # the solver flow's cut
                # spectra hold the coefficients times 1/(N x inverse_scale) of their own grid
                bs = self._bg_fcm.stokes
                nf = float(np.prod(st.grid)) * st.inverse_scale
                self._bg_factor = float(np.prod(bs.grid)) * bs.inverse_scale / nf
        return self._bg_fcm or None

    def rigid_strain(self, u, cut=None) -> np.ndarray:
        """Θ-strain (nr, 5) at the rigid particles of a flow u, from its cut to
        `background_grid` when given (`cut_to_background_grid`), else from u itself."""
        if cut is not None:
            return self.background_strain(cut)
        return to_five(self.average(u, needV=np.zeros(self.N, bool), needM=self.rigid)[1][self.rigid])

    def background_strain(self, cut) -> np.ndarray:
        """Θ-strain (nr, 5) at the rigid particles of a flow on `background_grid` (a cut)."""
        b = self.background_grid()
        b.set_positions(self.positions[self.rigid])
        return to_five(b.average(cut, needV=np.zeros(b.N, bool))[1])

    def cut_to_background_grid(self, spec) -> np.ndarray | None:
        """The flow whose fine spectrum is `spec`, on `background_grid` (its modes there,
        3 small inverse transforms), in a buffer owned here and overwritten by the next
        call; None without that grid. The solve's `background_cut`.
        """
        b = self.background_grid()
        if b is None:
            return None
        real, bspec, _, backward = self._bg_buffers
        kernels.truncate_spectrum(spec, bspec, int(b.stokes.grid[2]), self._bg_factor)
        backward()
        return real

    def velocities_with_cut(self, u, cut) -> np.ndarray:
        """V = ∫ u Δ at every particle, the rigid particles' from `cut` (u on `background_grid`).

        Their Δ is wider than their Θ, so the modes that grid drops move it by less than
        exp(-k_N² σ_Δ² / 2) ~ 1e-8 of it (for the CG tolerance 1e-3), and their wide
        supports are gathered on ~20x fewer points. What differs from the fine gather is
        the supports' truncation at the tolerance (1.5e-5 of V measured on the half-box
        2.2 % scene for tolerance 1e-4; tests/test_speed.py).
        """
        b = self.background_grid()
        rigid = self.rigid
        V, _ = self.average(u, needV=~rigid, needM=np.zeros(self.N, bool))
        b.set_positions(self.positions[rigid])
        V[rigid] = b.average(cut, needV=np.ones(b.N, bool), needM=np.zeros(b.N, bool))[0]
        return V

    def _coarse_forces(self):
        """The coarse grid with every particle, for F_change.

        Exact widths on a coarse grid: the strain at rigid particle m of a force (or a
        potential dipole of the same width) on j is a
        Gaussian smoothing of the point-force strain with variance sT_m^2 + sD_j^2, however
        it is split between the spread and the gather. Splitting it as s'^2 (gather) +
        sT^2 + sD_j^2 - s'^2 (spread), with s'^2 = (sT^2 + sD_min^2) / 2, keeps every width
        >= s' (~1.7 um for the paper's squirmers and tracers), which the coarse grid
        resolves to ~1 %: good for a warm start (the fine residual decides).
        """
        if getattr(self, "_coarse_all", None) is None:
            c = self.coarse
            sT = float(self.sigT[self.rigid].min())
            sp2 = 0.5 * (sT**2 + float(self.sigD.min()) ** 2)
            spread = np.sqrt(sT**2 + self.sigD**2 - sp2)
            radii = spread / accuracy.SIGMA_DELTA_OVER_A
            # Θ of a rigid particle: s'; a non-rigid particle's dipole on ∇²Θ has its Δ's
            # width (sigT = sigD there, as for the fast method's small slots), split as its
            # force is
            sigma_theta = np.where(self.rigid, math.sqrt(sp2), accuracy.sigma_delta(radii))
            ca = FCM(
                self.box,
                c.stokes.grid,
                self.eta,
                radii,
                rigid=self.rigid,
                tolerance=self.tolerance,
                threads=c.stokes.threads,
                planning=c.stokes.planning,
                two_grid=False,
                precision=c.stokes.precision,
                sigma_theta=sigma_theta,
            )
            self._coarse_all = ca
        return self._coarse_all

    def _coarse_forces_is_coarse(self) -> bool:
        """The forces' grid spreads and gathers the rigid particles' terms as the coarse grid does."""
        ca, c = self._coarse_forces(), self.coarse
        rigid = self.rigid
        return bool(
            np.allclose(ca.sigD[rigid], c.sigD, rtol=1e-12, atol=0.0)
            and np.allclose(ca.sigT[rigid], c.sigT, rtol=1e-12, atol=0.0)
            and np.array_equal(ca.m[rigid], c.m)
        )

    def use_dense_rigidity(self, max_rigid=None, split=True) -> bool:
        """Apply the coarse rigidity map as a dense matrix (fcm.dense_rigidity) where the
        rigid particles are of one radius and at most max_rigid (default DENSE_MAX_RIGID) of
        them; beyond that, split (fcm.split_rigidity: near pairs in closed form, the rest on
        a grid of wide Gaussians) where `split` and the box allows it; else the coarse Θ
        grid's solve per CG product. True when a matrix or the split map is in use."""
        max_rigid = DENSE_MAX_RIGID if max_rigid is None else int(max_rigid)
        a = self.radii[self.rigid]
        self.dense_rigidity = None
        if self.coarse is None or a.size == 0 or np.ptp(a) > 1e-12 * a.max():
            return False
        sig, d = float(self.coarse.sigT[0]), float(self.coarse.self_strain[0])
        if a.size <= max_rigid:
            self.dense_rigidity = DenseRigidity(self.box, sig, d, self.eta, STRESSLET_BASIS)
            return True
        if not split:
            return False
        c = self.coarse.stokes
        tol, radius = SPLIT_TOLERANCE_FACTOR * self.cg_tolerance, float(a[0])

        def make_far(n, grid, sigma):
            return FCM(
                self.box,
                grid,
                self.eta,
                np.full(n, radius),
                rigid=np.ones(n, bool),
                tolerance=tol,
                threads=c.threads,
                planning=c.planning,
                two_grid=False,
                precision=c.precision,
                sigma_theta=np.full(n, sigma),
                gather_by_particle=True,  # 0.61x by plane item (9³ supports on 32³, strains alone)
            )

        try:
            m = SplitRigidity(self.box, sig, d, self.eta, STRESSLET_BASIS, tol, make_far)
        except ValueError:  # a box too small for the near part's cut-off: the Θ grid's solves
            return False
        if any(gs >= gc for gs, gc in zip(m.grid, c.grid)):
            return False  # no coarser than the Θ grid: nothing gained
        self.dense_rigidity = m
        return True

    def _place_rigidity_map(self):
        """The rigid particles' current positions for the coarse rigidity map."""
        if self.dense_rigidity is not None:
            t0 = time.perf_counter()
            self.dense_rigidity.set_positions(self.positions[self.rigid])
            self.timers["dense_rigidity"] += time.perf_counter() - t0
        else:
            self.coarse.set_positions(self.positions[self.rigid])

    def _coarse_apply(self, p):
        if self.dense_rigidity is not None:
            return self.dense_rigidity.apply(p), None
        c = self.coarse
        M = c.average(c._flow(S=from_five(p)), needV=np.zeros(c.N, bool))[1]
        return -to_five(M), None

    def rest(self):
        """The fluid is at rest (a caller skipped the solve): the last flow is zero."""
        self._last = None

    def last_flow_into(self, out=None):
        """The total flow field of the last solve (rigidity and background included), as a new
        array or written into `out`; zero before any solve."""
        if out is None:
            out = np.zeros(self.stokes.real.shape, self.stokes.real_dtype)
        if self._last is None:
            out[...] = 0.0
            return out
        u, bg = self._last
        np.copyto(out, u)
        if bg is not None:
            kernels.axpy(out, 1.0, bg)
        return out

    @property
    def last_flow(self):
        """A copy of the total flow field of the last solve (see last_flow_into)."""
        return self.last_flow_into()

    def wisdom(self) -> tuple:
        """FFTW wisdom of the measured plans (empty for "estimate"): saved with a run."""
        return self.stokes.wisdom()

    def memory_bytes(self) -> int:
        """Bytes held by the engine: grids, spectra, Green's function, tables, coarse grid."""
        total = self.stokes.memory_bytes()
        total += sum(a.nbytes for a in (self._tabD, self._tabT, self._dist, self._start, self._idx))
        if self.rigid.any():
            total += self.stokes.real.nbytes  # the corrections' flow buffer
        if self.coarse is not None:
            total += self.coarse.memory_bytes()
        if getattr(self, "_bg_fcm", None):
            total += self._bg_fcm.memory_bytes() + sum(a.nbytes for a in self._bg_buffers[:2])
        if self.dense_rigidity is not None:
            total += self.dense_rigidity.memory_bytes()
        total += sum(w.nbytes for w in self._lanes.values())
        return int(total)


def _pcg(apply, r, d, target, maxit, on_step=None):
    """Jacobi-preconditioned CG for B x = r until |r - B x| <= target; apply(p) -> (B p, aux)."""
    r = r.copy()
    x = np.zeros_like(r)
    it = 0
    if float(np.linalg.norm(r)) <= target:
        return x, r, it
    z = r / d
    p = z.copy()
    rz = float(np.vdot(r, z))
    while it < maxit:
        q, aux = apply(p)
        alpha = rz / float(np.vdot(p, q))
        x += alpha * p
        r -= alpha * q
        if on_step is not None:
            on_step(alpha, aux)
        it += 1
        if float(np.linalg.norm(r)) <= target:
            break
        z = r / d
        rz_new = float(np.vdot(r, z))
        p = z + (rz_new / rz) * p
        rz = rz_new
    return x, r, it


def _sym(M):
    return 0.5 * (M + np.swapaxes(M, 1, 2))
