"""The fast method: one grid set by the large particles, small particles coupled spectrally.

Same contract as fcm.engine.FCM (fcm.protocol.MobilityEngine: set_positions / solve /
average, Solution), so the Model and the steppers do not know which engine they drive.

* Large particles (rigid or swimming) live on a grid that resolves their envelopes; the
  rigidity CG involves them alone.
* Small non-rigid particles' velocities: the grid's flow is band-limited by the large
  envelopes, so V_s = (1/V) Σ_k û(k) ĝ_s(k) e^{ik·Y_s} is exact to the tolerance. It is
  evaluated by Gaussian gridding on the same grid: û ĝ_s/ĝ_τ back to real space, then a
  τ-Gaussian average at Y_s (τ = Σ/√2 makes the alias of the band edge meet the
  tolerance without upsampling; see evaluation_width). Measured faster here than a
  FINUFFT type-2 transform, whose upsampled FFTs cost more than the whole step
  (benchmarks/fast_speed.py).
* Forces on small particles: spread with the resolved width Σ plus a potential dipole,
  and corrected by the short-range pair terms of fcm.fast_pairs, self term included.
* Brownian motion (the split option): large particles get the grid's random flow (FDT on
  the grid, as in FCM); small particles get that flow at their own ĝ_s plus an
  independent increment carrying the rest of the exact periodic self-mobility,
  variance 2 kT (μ_s - m_s)/dt, m_s the part the grid already carries. The one
  approximation of the method: small–small and small–large noise correlations shorter
  than the grid's resolution are dropped.
"""

from __future__ import annotations

import math
import time

import numpy as np
from numba import njit, prange

from .. import rng
from . import accuracy, kernels
from .engine import COARSE_ACCURACY, DENSE_MAX_RIGID, FCM, Solution, _sym, rotation_from_gradient, to_five
from .fast_pairs import DIRECT_SEARCH_PAIRS, cutoff, pair_corrections
from .noise import RandomFlow

# Evaluating the grid's flow at a small particle weights its band edge by ĝ_s ~ 1 rather
# than by a second large Gaussian: the large envelopes must reach the tolerance with one
# Gaussian factor, exp(-(π σ/h)²/2) <= tol, besides FCM's own criterion for the large-large
# coupling. Measured on the oracle scene of tests/test_fast.py (tol 1e-4): FCM's criterion
# alone (24³) misses by 6.5e-4, 28³ (just coarser than this criterion's 30³) gives 9e-6.
PAIR_SAFETY = 0.1  # pair tails cut where they fall below a tenth of the tolerance
STREAM_SMALL_NOISE = 1  # rng stream of the small particles' independent increments


def large_envelopes(radii, rigid, rotation, squirms):
    """(σ, derivative) of every Gaussian the large particles put on the grid."""
    out = []
    for a, r, w, q in zip(radii, rigid, rotation, squirms):
        out.append((float(accuracy.sigma_delta(a)), bool(q)))
        if r or w:
            out.append((float(accuracy.sigma_theta(a)), bool(w)))
    return out


def fast_spacing(envelopes, tolerance, width=None):
    """(h_max, Σ): spacing resolving the large envelopes and the spreading width Σ.

    Σ is the narrowest large envelope, or `width` where there is none (no rigid or
    swimming particle: then Σ only sets which of the small particles' noise correlations
    the grid carries, and the grid resolves Σ alone); its potential dipole carries k²,
    hence derivative.
    """
    envelopes = list(envelopes)
    if (width is None) == (not envelopes):
        raise ValueError("the fast method's width comes from the large envelopes or, without any, from `width`")
    sigma = float(width) if width is not None else min(s for s, _ in envelopes)
    h_pair = accuracy.max_spacing(envelopes + [(sigma, True)], tolerance)
    h_single = sigma * math.pi / math.sqrt(2.0 * math.log(1.0 / tolerance))
    return min(h_pair, h_single), sigma


def evaluation_width(sigma_grid):
    """τ of the Gaussian gridding: alias ĝ_τ(2π/h - k)/ĝ_τ(k) times the flow's ĝ_Σ(k) stays
    below ĝ_Σ(π/h) at every k when τ ≥ Σ/√2 (the exponent k²Σ²/2 + 2π(π/h - k)τ²/h is
    smallest at the band edge then)."""
    return sigma_grid / math.sqrt(2.0)


def grid_spectrum_weights(stokes):
    """Weights of the r2c half-spectrum entries in a full k-sum (1 on the k_z = 0 plane, else 2)."""
    w = np.full(stokes.green.shape, 2.0)
    w[:, :, 0] = 1.0
    if stokes.grid[2] % 2 == 0:
        w[:, :, -1] = 1.0
    return w


@njit(cache=True, parallel=True)
def _filter(spec, filt):
    for c in range(3):
        for i in prange(spec.shape[1]):
            for j in range(spec.shape[2]):
                for l in range(spec.shape[3]):
                    spec[c, i, j, l] *= filt[i, j, l]


@njit(cache=True, parallel=True)
def _add_into(dst, src):
    """dst += src, two fields of one grid."""
    for c in range(dst.shape[0]):
        for i in prange(dst.shape[1]):
            for j in range(dst.shape[2]):
                for l in range(dst.shape[3]):
                    dst[c, i, j, l] += src[c, i, j, l]


@njit(cache=True, parallel=True)
def _filter_into(dst, src, filt, add):
    """dst (+)= filt src: a spectrum filtered into another buffer, no copy first."""
    for c in range(3):
        for i in prange(src.shape[1]):
            for j in range(src.shape[2]):
                for l in range(src.shape[3]):
                    if add:
                        dst[c, i, j, l] += filt[i, j, l] * src[c, i, j, l]
                    else:
                        dst[c, i, j, l] = filt[i, j, l] * src[c, i, j, l]


class _SmallGroup:
    """Small particles of one width: spectral filter ĝ_s/ĝ_τ and a τ-Gaussian average."""

    def __init__(self, index, sigma, box, grid, eta, tau, tolerance, threads, planning, green, precision="double"):
        self.index = index
        self.sigma = float(sigma)
        self.fcm = FCM(
            box,
            grid,
            eta,
            np.full(index.size, tau * math.sqrt(math.pi)),
            tolerance=tolerance,
            threads=threads,
            planning=planning,
            two_grid="off",
            precision=precision,
        )
        self.fcm.theta_tables = False  # velocities only
        st = self.fcm.stokes
        kk = st.kx[:, None, None] ** 2 + st.ky[None, :, None] ** 2 + st.kz[None, None, :] ** 2
        # on a spectrum drawn for this grid's backward transform (the random flow's), and on a
        # forward-backward pair, which unnormalised (measured) plans leave N times too large
        self.filt = np.where(green > 0, np.exp(-0.5 * kk * (self.sigma**2 - tau**2)), 0.0)
        self.filt_roundtrip = self.filt * st.inverse_scale
        # the step's random flow, filtered (kept for the drifter and the corrector), in
        # buffers of its own so that the solve's flows can be filtered meanwhile
        self.noise_real, self._noise_spec, _, self._noise_backward = st.make_buffers()

    def evaluate(self, u):
        st = self.fcm.stokes
        np.copyto(st.real, u)
        st.forward()
        _filter(st.spec, self.filt_roundtrip)
        st.backward()
        return self.fcm.average_velocity(st.real)

    def filter_spectrum(self, spec):
        """Filter a flow given by its spectrum (the random flow's) into noise_real (3 inverse FFTs)."""
        _filter_into(self._noise_spec, spec, self.filt, False)
        self._noise_backward()

    def add_spectrum(self, spec, first):
        """Filter a solve's flow, given by its spectrum, into this group's spectrum (summed)."""
        _filter_into(self.fcm.stokes.spec, spec, self.filt, not first)

    def evaluate_summed(self, plus_noise=False):
        """V of the summed filtered flows (3 inverse FFTs), plus the filtered random flow:
        added to the flow first, so that the gather reads one field (its cost is the reads
        of the supports: with 12 550 tracers two fields cost 2x one, the sum ~2 % of that)."""
        st = self.fcm.stokes
        st.backward()
        if plus_noise:
            _add_into(st.real, self.noise_real)
        return self.fcm.average_velocity(st.real)

    def evaluate_noise(self):
        return self.fcm.average_velocity(self.noise_real)

    def memory_bytes(self) -> int:
        total = self.fcm.memory_bytes() + self.filt.nbytes + self.filt_roundtrip.nbytes
        return int(total + self.noise_real.nbytes + self._noise_spec.nbytes)


class FastRandomFlow(RandomFlow):
    """The grid's random flow plus the small particles' independent increments of the step."""

    def __init__(self, stokes, kT, dt, seed, small_std, on_spectrum=None):
        super().__init__(stokes, kT, dt, seed)
        self.small_std = np.asarray(small_std, float)
        self.small = np.zeros((self.small_std.size, 3))
        self.on_spectrum = on_spectrum

    def draw(self, step):
        super().draw(step)  # on_spectrum: the small particles' filtered copies
        rng.fill_normal(self.small, self.seed, int(step), STREAM_SMALL_NOISE)
        self.small *= self.small_std[:, None]
        return self.field


class FastFCM:
    """FCM for large particles on their own grid, small non-rigid particles coupled spectrally.

    large[n]: particle n is resolved by the grid (rigid or swimming); the others must be
    non-rigid and need no rotation. width: the spreading width Σ where no particle is
    large (then required; refused otherwise). grid: default the coarsest meeting the
    tolerance.
    Implements fcm.protocol.MobilityEngine. Thresholds that select a code path (the
    tests put a small scene on either side): direct_search_pairs (fast_pairs: direct
    search against a cell list for the pair corrections), dense_max_rigid (the dense
    rigidity map up to this many rigid particles, engine.DENSE_MAX_RIGID); pair_cutoff
    overrides the computed cut-off of the pair corrections.
    """

    def __init__(
        self,
        box,
        viscosity,
        radii,
        large,
        *,
        rigid=None,
        rotation=None,
        squirms=None,
        tolerance=1e-4,
        threads=1,
        planning="estimate",
        cg_max_iterations=200,
        grid=None,
        wisdom=None,
        precision="double",
        pair_cutoff=None,
        direct_search_pairs=DIRECT_SEARCH_PAIRS,
        dense_max_rigid=DENSE_MAX_RIGID,
        width=None,
        coarse_accuracy=COARSE_ACCURACY,
    ):
        self.radii = np.asarray(radii, float)
        N = self.N = self.radii.size
        self.large = np.asarray(large, bool)
        rigid, rotation, squirms = (
            np.zeros(N, bool) if x is None else np.asarray(x, bool) for x in (rigid, rotation, squirms)
        )
        if not self.large.any() and width is None:
            raise ValueError("the fast method needs at least one large particle, or a width Σ to spread with")
        if self.large.any() and width is not None:
            raise ValueError("the fast method's width is set by its large particles: no width may be given")
        if np.any((rigid | rotation) & ~self.large):
            raise ValueError("small particles must be non-rigid and need no rotation")
        self.eta = float(viscosity)
        self.tolerance = float(tolerance)
        self.il = np.flatnonzero(self.large)
        self.isml = np.flatnonzero(~self.large)
        env = large_envelopes(self.radii[self.il], rigid[self.il], rotation[self.il], squirms[self.il])
        h, self.Sigma = fast_spacing(env, self.tolerance, width)
        box = np.broadcast_to(np.asarray(box, float), (3,)).copy()
        self.grid = tuple(grid) if grid is not None else accuracy.smooth_grid(box, h)
        self.sigD = accuracy.sigma_delta(self.radii)
        self.sigT = accuracy.sigma_theta(self.radii)
        self.coarse = self._grid_engine(
            box, rigid, rotation, threads, planning, cg_max_iterations, wisdom, precision, coarse_accuracy
        )
        # (two_grid "on": the rigidity CG on a grid resolving Θ alone, one correction on this
        # grid per pass; halves the fast step on phi_2.2 with its 4 -> 1 fine solves)
        # The CG's products as a dense matrix where the large particles are few and alike:
        # the periodic Θ-Θ map to ~1e-6, against 5e-5 for the Θ grid's solves
        # (tests/test_dense_rigidity.py), at a fraction of their cost.
        self.dense_rigidity = self.coarse.use_dense_rigidity(max_rigid=dense_max_rigid)
        self._share_grid_engine()
        self.csmall = 0.5 * (self.Sigma**2 - self.sigD[self.isml] ** 2)
        self.tau = evaluation_width(self.Sigma)
        self.groups = self._small_groups(box, threads, planning, precision)
        if pair_cutoff is None:
            self.pair_cutoffs = self._pair_cutoffs()
        else:
            self.pair_cutoffs = np.full(self.N, float(pair_cutoff))
        self.pair_cutoff = float(self.pair_cutoffs.max(initial=0.0))  # the neighbour search's radius
        self.direct_search_pairs = int(direct_search_pairs)
        self.noise = None
        self.positions = None
        self._slots_cache = None
        self._coarse_active = None
        self._flows = 0  # the solve's flows seen so far (the first one starts the small sums)

    def _grid_engine(
        self, box, rigid, rotation, threads, planning, cg_max_iterations, wisdom, precision, coarse_accuracy
    ):
        """The large particles' FCM, then one slot per small particle that spreads only
        while forced: its force on Δ_Σ, its potential dipole -c F on ∇²Θ_Σ (same width),
        no velocity asked of it (the small particles' come spectrally)."""
        nl, ns = self.il.size, self.isml.size
        radii = np.concatenate([self.radii[self.il], np.full(ns, self.Sigma * math.sqrt(math.pi))])
        return FCM(
            box,
            self.grid,
            self.eta,
            radii,
            rigid=np.concatenate([rigid[self.il], np.zeros(ns, bool)]),
            rotation=np.concatenate([rotation[self.il], np.zeros(ns, bool)]),
            tolerance=self.tolerance,
            threads=threads,
            planning=planning,
            cg_max_iterations=cg_max_iterations,
            two_grid="on",
            wisdom=wisdom,
            precision=precision,
            velocity=np.arange(nl + ns) < nl,
            sigma_theta=np.concatenate([accuracy.sigma_theta(radii[:nl]), np.full(ns, self.Sigma)]),
            # its averages are the large particles' alone (17³ supports on the paper's 72³):
            # by particle: cheaper than by plane item for few large supports (benchmarks/fast_kernels.py)
            gather_by_particle=True,
            coarse_accuracy=coarse_accuracy,
        )

    def _share_grid_engine(self):
        """The grid engine's grid, timers and per-particle facts, in particle order."""
        c, N, nl = self.coarse, self.N, self.il.size
        self.stokes, self.box, self.h, self.cg_tolerance = c.stokes, c.box, c.h, c.cg_tolerance
        self.timers, self.counts = c.timers, c.counts
        self.needM = np.zeros(N, bool)
        self.needM[self.il] = c.needM[:nl]
        self.rigid = np.zeros(N, bool)
        self.rigid[self.il] = c.rigid[:nl]
        self.self_strain = np.zeros(N)
        self.self_strain[self.il] = c.self_strain[:nl]

    def _small_groups(self, box, threads, planning, precision):
        """One _SmallGroup per width of the small particles."""
        sig_small = self.sigD[self.isml]
        opts = (self.tolerance, threads, planning, self.stokes.green, precision)
        return [
            _SmallGroup(np.flatnonzero(sig_small == s), s, box, self.grid, self.eta, self.tau, *opts)
            for s in np.unique(sig_small)
        ]

    def _pair_cutoffs(self):
        """Each target's cut-off for the pair corrections: the worst source width against the
        target's own envelopes (σ_Δ, and σ_Θ where its moments are needed), where the tail
        falls below PAIR_SAFETY of the tolerance. A tracer target's tail ends sooner than a
        squirmer's (12.5 against 18.2 µm in the paper box): most pairs of a dense tracer
        suspension are tracer pairs, so the per-target cut-off spares ~2/3 of their terms."""
        eps = PAIR_SAFETY * self.tolerance
        sources = sorted(set(np.round(self.sigD[self.isml], 12)))
        widths = np.stack([np.round(self.sigD, 12), np.where(self.needM, np.round(self.sigT, 12), 0.0)], axis=1)
        classes, which = np.unique(widths, axis=0, return_inverse=True)
        # beyond half an edge the corrections add the images one period away
        # (fast_pairs.image_offsets: a thin film's doubled box), up to the edge itself
        limit = float(self.box.min())
        per_class = np.zeros(len(classes))
        for k, (sd, st) in enumerate(classes):
            for sj in (sd, st) if st > 0 else (sd,):
                for si in sources:
                    c = 0.5 * (self.Sigma**2 - si**2)
                    w1, w2 = math.sqrt(si**2 + sj**2), math.sqrt(self.Sigma**2 + sj**2)
                    per_class[k] = max(per_class[k], cutoff(w1, w2, c, self.eta, eps, limit))
        rc = per_class[np.asarray(which).reshape(-1)] if sources else np.zeros(self.N)
        if self.isml.size and rc.max(initial=0.0) >= limit * (1 - 1e-9):
            raise ValueError(
                f"box edge {self.box.min():g} is too small for the fast method's pair "
                f"corrections (cut-off {rc.max():.3g} must be below the shortest edge)"
            )
        return rc

    # --- facts ---------------------------------------------------------------------
    @property
    def two_grid(self) -> bool:
        return self.coarse.two_grid

    @property
    def last_flow(self):
        return self.coarse.last_flow

    def last_flow_into(self, out=None):
        """The grid's total flow of the last solve (the large particles' and the forced small ones')."""
        return self.coarse.last_flow_into(out)

    def rest(self):
        self.coarse.rest()

    def wisdom(self) -> tuple:
        return self.coarse.wisdom()

    def memory_bytes(self) -> int:
        """The grid's engine plus each small-particle group's filter grid and tables."""
        return int(self.coarse.memory_bytes() + sum(g.memory_bytes() for g in self.groups))

    def grid_self_mobility(self, sigma):
        """m_s: the self-mobility (1/V) Σ_grid ĝ_s² (2/3)/(η k²) the grid's flow carries for width σ."""
        st = self.stokes
        kk = st.kx[:, None, None] ** 2 + st.ky[None, :, None] ** 2 + st.kz[None, None, :] ** 2
        w = grid_spectrum_weights(st)
        return float(np.sum(w * np.exp(-kk * sigma**2) * st.green) * (2.0 / 3.0) / np.prod(st.box))

    def random_flow(self, kT, dt, seed):
        """The step's random flow for this engine (registered: solve/average recognise it)."""
        L = float(np.cbrt(np.prod(self.box)))
        a = self.radii[self.isml]
        x = a / L
        mu = (1.0 - 2.8372974794806 * x + 4.0 * x**3) / (6.0 * math.pi * self.eta * a)
        m = np.empty(a.size)
        for g in self.groups:
            m[g.index] = self.grid_self_mobility(g.sigma)
        self.small_mobility = (mu, m)
        std = np.sqrt(2.0 * kT * np.maximum(mu - m, 0.0) / dt)
        self.noise = FastRandomFlow(self.stokes, kT, dt, seed, std, on_spectrum=self._noise_spectrum)
        return self.noise

    def _see_flow_spectrum(self, spec):
        """The grid engine's hook (its on_flow_spectrum during a solve): each flow's spectrum
        filtered into the small groups' sums, the first one starting them."""
        t0 = time.perf_counter()
        for g in self.groups:
            g.add_spectrum(spec, self._flows == 0)
        self.timers["small_eval"] += time.perf_counter() - t0
        self._flows += 1

    def _noise_spectrum(self, spec):
        t0 = time.perf_counter()
        for g in self.groups:
            g.filter_spectrum(spec)
        self.timers["small_eval"] += time.perf_counter() - t0

    # --- configuration ---------------------------------------------------------------
    def set_positions(self, Y):
        Y = np.asarray(Y, float)
        if Y.shape != (self.N, 3):  # the kernels index without bounds checks
            raise ValueError(f"positions must have shape ({self.N}, 3), not {Y.shape}")
        self.positions = Y = kernels.wrap_into_box(Y, self.box)
        t0 = time.perf_counter()
        Ys = Y[self.isml]
        for g in self.groups:
            g.fcm.set_positions(Ys[g.index])
        self.timers["small_tables"] += time.perf_counter() - t0
        self._coarse_active = None

    def _place_coarse(self, forced):
        """Tables on the grid for the large particles and the forced small ones, once per
        configuration (small ones forced later in it get theirs then)."""
        nl = self.il.size
        active = np.concatenate([np.arange(nl), nl + np.flatnonzero(forced)])
        key = active.tobytes()
        if self._coarse_active == key:
            return
        if self._coarse_active is None:
            self.coarse.set_positions(
                np.concatenate([self.positions[self.il], self.positions[self.isml]]), active=active
            )
        else:  # same configuration, other forced particles: their tables, new plane lists
            self.coarse.activate(active)
        self._coarse_active = key

    def _small_velocities(self, u):
        t0 = time.perf_counter()
        V = np.zeros((self.isml.size, 3))
        for g in self.groups:
            V[g.index] = g.evaluate(u)
        self.timers["small_eval"] += time.perf_counter() - t0
        return V

    def _add_noise(self, V, background):
        if self.noise is not None and background is self.noise.field:
            V[self.isml] += self.noise.small

    # --- the engine interface (fcm.protocol.MobilityEngine) ------------------------------
    def average(self, u, needM=None):
        """(V, M) of a flow alone (no forcing): large particles on the grid, small spectrally."""
        needM = self.needM if needM is None else np.asarray(needM, bool)
        self._place_coarse(np.zeros(self.isml.size, bool))
        nl = self.il.size
        cV = np.zeros(self.coarse.N, bool)
        cV[:nl] = True
        cM = np.zeros(self.coarse.N, bool)
        cM[:nl] = needM[self.il]
        Vc, Mc = self.coarse.average(u, needV=cV, needM=cM)
        V = np.zeros((self.N, 3))
        M = np.zeros((self.N, 3, 3))
        V[self.il] = Vc[:nl]
        M[self.il] = Mc[:nl]
        if self.isml.size:
            if self.noise is not None and u is self.noise.field:  # the drifter: filtered at the draw
                t0 = time.perf_counter()
                for g in self.groups:
                    V[self.isml[g.index]] = g.evaluate_noise()
                self.timers["small_eval"] += time.perf_counter() - t0
            else:
                V[self.isml] = self._small_velocities(u)
        self._add_noise(V, u)
        return V, M

    def _slots(self, F, G, H, K):
        """The grid engine's forcing and rigid targets for this configuration, with the pair
        corrections of the forced small particles: (Fc, Gc, Hc, Kc, Vcorr, Mcorr, forced).
        Kept for the same positions and forcing, so the predictor and the solve share them."""
        arrays = (F, G, H, K)
        key = (self.positions.tobytes(),) + tuple(None if a is None else np.asarray(a, float).tobytes() for a in arrays)
        if self._slots_cache is not None and self._slots_cache[0] == key:
            return self._slots_cache[1]
        N, nl, Nc = self.N, self.il.size, self.coarse.N
        F = np.zeros((N, 3)) if F is None else np.asarray(F, float)
        Fs = F[self.isml]
        forced = kernels.nonzero_rows(Fs)
        Fc = np.zeros((Nc, 3))
        Hc = np.zeros((Nc, 3))
        Fc[:nl] = F[self.il]
        Fc[nl:] = Fs
        Hc[nl:] = -self.csmall[:, None] * Fs
        if H is not None:
            Hc[:nl] = np.asarray(H, float)[self.il]
        Gc = None
        if G is not None:
            Gc = np.zeros((Nc, 3, 3))
            Gc[:nl] = np.asarray(G, float)[self.il]
        Vcorr, Mcorr = self._pair_terms(Fs, forced)
        # rigid targets: the grid must supply the strain K minus what the pair terms add
        Kc = np.zeros((Nc, 3, 3))
        if K is not None:
            Kc[:nl] = np.asarray(K, float)[self.il]
        Kc[:nl] -= _sym(Mcorr[self.il])
        out = (Fc, Gc, Hc, Kc, Vcorr, Mcorr, forced)
        self._slots_cache = (key, out)
        return out

    def _pair_terms(self, Fs, forced):
        """(Vcorr, Mcorr) of the forced small particles' pair corrections (fcm.fast_pairs)."""
        Vcorr = np.zeros((self.N, 3))
        Mcorr = np.zeros((self.N, 3, 3))
        if forced.any():
            t0 = time.perf_counter()
            q = np.flatnonzero(forced)
            pair_corrections(
                self.positions,
                self.box,
                self.isml[q],
                np.ascontiguousarray(Fs[q]),
                self.sigD[self.isml[q]],
                self.csmall[q],
                self.Sigma**2,
                self.sigD,
                self.sigT,
                self.needM,
                self.pair_cutoffs,
                self.eta,
                Vcorr,
                Mcorr,
                direct_search_pairs=self.direct_search_pairs,
            )
            self.timers["pairs"] += time.perf_counter() - t0
        return Vcorr, Mcorr

    def _to_slots(self, A):
        """An (N, 3, 3) array of the particles in the grid engine's slots (large ones only)."""
        if A is None:
            return None
        out = np.zeros((self.coarse.N, 3, 3))
        out[: self.il.size] = np.asarray(A, float)[self.il]
        return out

    def _from_slots(self, a):
        if a is None:
            return None
        out = np.zeros((self.N, 3, 3))
        out[self.il] = a[: self.il.size]
        return out

    def rigid_strain(self, u) -> np.ndarray:
        """Θ-strain (nr, 5) of a flow on the grid at the rigid (large) particles."""
        self._place_coarse(np.zeros(self.isml.size, bool))
        c = self.coarse
        M = c.average(u, needV=np.zeros(c.N, bool), needM=c.rigid)[1]
        return to_five(M[c.rigid])

    def rigid_response(self, r, target):
        """The grid engine's `rigid_response` (its rigid particles are the rigid ones here, in order)."""
        return self.coarse.rigid_response(r, target)

    def force_strain(self, F) -> np.ndarray:
        """The grid engine's `force_strain` of the forces F (N, 3), every particle in its slot."""
        F = np.asarray(F, float)
        nl = self.il.size
        Fc = np.zeros((self.coarse.N, 3))
        Fc[:nl] = F[self.il]
        Fc[nl:] = F[self.isml]
        if self._coarse_active is None:  # the grid engine's positions for this configuration
            self._place_coarse(np.zeros(self.isml.size, bool))
        return self.coarse.force_strain(Fc)

    def coarse_rigidity(self, F=None, G=None, H=None, K=None, S0=None, background_strain=None):
        """The grid engine's coarse-grid rigidity solve (its rigidity grid resolves Θ alone),
        with the forced small particles' spreading and pair terms as in `solve`."""
        if not self.coarse.two_grid or not self.coarse.rigid.any():
            return None
        Fc, Gc, Hc, Kc, _, _, forced = self._slots(F, G, H, K)
        self._place_coarse(forced)
        S = self.coarse.coarse_rigidity(
            F=Fc, G=Gc, H=Hc, K=Kc, S0=self._to_slots(S0), background_strain=background_strain
        )
        return self._from_slots(S)

    def solve(self, F=None, G=None, H=None, K=None, S0=None, background=None) -> Solution:
        """The grid engine's solve of the large particles and the forced small slots, the
        small particles' velocities from each of its flows' spectra, the pair terms added."""
        Fc, Gc, Hc, Kc, Vcorr, Mcorr, forced = self._slots(F, G, H, K)
        self._place_coarse(forced)
        c = self.coarse
        self._flows = 0
        if self.isml.size:
            c.on_flow_spectrum = self._see_flow_spectrum
        try:
            sol = c.solve(F=Fc, G=Gc, H=Hc, K=Kc, S0=self._to_slots(S0), background=background)
        finally:
            c.on_flow_spectrum = None
        return self._assemble(sol, Vcorr, Mcorr, background)

    def _assemble(self, sol, Vcorr, Mcorr, background) -> Solution:
        """The grid engine's solution in particle order, the small particles' velocities added."""
        N, nl = self.N, self.il.size
        il, isml = self.il, self.isml
        V = np.zeros((N, 3))
        Om = np.zeros((N, 3))
        E = np.zeros((N, 3, 3))
        S = np.zeros((N, 3, 3))
        V[il] = sol.V[:nl]
        rot = self.coarse.needM[:nl]
        Om[il] = sol.Omega[:nl] + np.where(rot[:, None], rotation_from_gradient(Mcorr[il]), 0.0)
        E[il] = sol.E[:nl] + _sym(Mcorr[il])
        S[il] = sol.S[:nl]
        if isml.size:
            noise = self.noise is not None and background is self.noise.field
            if self._flows and (background is None or noise):
                t0 = time.perf_counter()
                for g in self.groups:
                    V[isml[g.index]] = g.evaluate_summed(plus_noise=noise)
                self.timers["small_eval"] += time.perf_counter() - t0
            else:
                V[isml] = self._small_velocities(self.coarse.last_flow)
        V += Vcorr
        self._add_noise(V, background)
        return Solution(
            V,
            Om,
            E,
            S,
            sol.iterations,
            sol.residual,
            sol.coarse_iterations,
            warm_residual=sol.warm_residual,
            S_refined=self._from_slots(sol.S_refined),
        )


SMALL_FRACTION = 0.5  # a rigid or swimming species this much smaller than the largest is "small"


def classify(species, width=None):
    """(large names, spectrally coupled names) of [(name, radius, rigid, swims)], or ValueError.

    Large: rigid or swimming species, whose envelopes set the grid. Coupled spectrally:
    non-rigid passive species. A rigid or swimming species under SMALL_FRACTION of the
    largest radius would set a grid as fine as the full model's: refused, by name. Without
    a large species the grid needs `width` (solver.fast_width: the Σ the forces are spread
    with); with one, `width` is refused (its envelopes set Σ).
    """
    species = [s for s in species]
    lg = [s for s in species if s[2] or s[3]]
    if not lg and width is None:
        raise ValueError(
            '"fast" needs a rigid or swimming species to set the grid and this scene has none; '
            'give solver.fast_width (the width it spreads forces with) or use method = "fcm"'
        )
    if lg and width is not None:
        raise ValueError(
            f"solver.fast_width is for scenes without a rigid or swimming species: here '{lg[0][0]}' sets the width"
        )
    amax = max((s[1] for s in lg), default=0.0)
    for name, a, rigid, _swims in lg:
        if a < SMALL_FRACTION * amax:
            why = "rigid" if rigid else "swimming"
            raise ValueError(
                f"species '{name}' is small (radius {a:g} < {SMALL_FRACTION:g} x {amax:g}) and {why}: "
                f'"fast" couples only non-rigid, non-swimming small particles spectrally; '
                f'use method = "fcm"' + (" or rigid = false" if rigid else "")
            )
    return [s[0] for s in lg], [s[0] for s in species if not (s[2] or s[3])]


def check_fast(large_species, kT, box, width=None):
    """ValueError where the fast method cannot apply: `classify`'s refusals, and Brownian
    motion in a box that is not a cube. large_species: [(name, radius, rigid, swims)]."""
    classify(large_species, width)
    box = np.asarray(box, float)
    if kT > 0 and np.ptp(box) > 1e-12 * box.max():
        raise ValueError(
            '"fast" with Brownian motion needs a cubic box (the small particles\' exact '
            "periodic self-mobility, model.md §2, is the cube's)"
        )
