"""A film between two stress-free walls, by mirror images (docs/film.md).

Free-slip planes z = 0 and z = Lz make the flow the mirror-symmetric solution of the
periodic problem of height 2 Lz: every particle at (x, y, z) has one image at
(x, y, -z), which also serves the wall z = Lz (modulo 2 Lz). With R = diag(1, 1, -1) the
image carries R F, R S R, the squirming modes R G R and R H, the target strain R K R;
the flow it makes with its particle has u_z = 0 and ∂u_x/∂z = ∂u_y/∂z = 0 on both walls.
A particle's velocity is its Gaussian average over the doubled domain: the grid there is
periodic, so nothing is cut at a wall.

`MirrorWalls` implements fcm.protocol.MobilityEngine over any periodic engine of 2N
particles in the doubled box (the full model or the fast method): the physical
particles are 0..N-1, their images N..2N-1. The rigidity CG runs over both halves; its
iterates stay mirror-symmetric because the map S -> E commutes with the mirror, so the
images' stresslets are R S R of their particles' at every iteration.

The random flow (`MirroredFlow`) is the doubled domain's, symmetrised,
ũ_s = (ũ + 𝓡ũ)/√2 with (𝓡u)(x, y, z) = R u(x, y, -z): its covariance is the doubled
domain's times (1 + 𝓡), i.e. 2kT/dt times the wall-bounded mobility J G (1 + 𝓡) Jᵀ,
so the FDT holds for the mobility `solve` applies (tests/test_walls.py). The fast
method's small particles draw, besides the grid's flow, an independent increment of the
part of their mobility the grid does not carry: in a film that part depends on the
height (fcm.film_remainder), so it is drawn here, at each evaluation's heights, with the
thermal drift of its gradient.

The doubled FFT was chosen over FFTW's real-to-real (DCT/DST) kinds on the half grid,
measured: `benchmarks/film_transforms.py` (docs/film.md, "Speed").
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from .. import rng
from .engine import Solution
from .fast import STREAM_SMALL_NOISE
from .film_remainder import SmallRemainder
from .mirror import doubled_box, mirror_positions, with_images


def symmetrise_spectrum(spec: np.ndarray) -> None:
    """û <- (û + 𝓡û)/√2 in place: spec (3, nx, ny, nz//2 + 1), the r2c spectrum of a field on
    the doubled domain (z the half axis). u(x, y, -z) has the spectrum û(kx, ky, -kz) =
    conj û(-kx, -ky, kz), so 𝓡û = R conj û(-kx, -ky, kz); the kz = 0 plane stays Hermitian."""
    nx, ny = spec.shape[1], spec.shape[2]
    ix = (-np.arange(nx)) % nx
    iy = (-np.arange(ny)) % ny
    r2 = 1.0 / math.sqrt(2.0)
    for c in range(3):
        mirrored = np.conj(spec[c][ix][:, iy])
        if c == 2:
            np.subtract(spec[c], mirrored, out=spec[c])
        else:
            np.add(spec[c], mirrored, out=spec[c])
        spec[c] *= r2


class MirroredFlow:
    """The doubled domain's random flow of one step, symmetrised in its spectrum before the
    inner flow's own spectrum hook (the fast method filters its small particles' copies
    there), so every copy of the flow has the walls' symmetry."""

    def __init__(self, inner, on_draw=None):
        self.inner = inner
        self.on_draw = on_draw  # called with the step after each draw (the small particles' increments)
        after = inner.on_spectrum

        def hook(spec):
            symmetrise_spectrum(spec)
            if after is not None:
                after(spec)

        inner.on_spectrum = hook

    @property
    def field(self) -> np.ndarray:
        return self.inner.field

    @property
    def step(self):
        return self.inner.step

    def draw(self, step: int) -> np.ndarray:
        field = self.inner.draw(step)
        if self.on_draw is not None:
            self.on_draw(int(step))
        return field

    def memory_bytes(self) -> int:
        return int(self.inner.memory_bytes())


class MirrorWalls:
    """Stress-free walls at z = 0 and z = Lz around a periodic engine of the doubled box.

    make_inner(box, radii, rigid, rotation, squirms, velocity) -> the periodic engine of
    the 2N particles (positions mirror_positions(Y)); velocity marks the particles whose
    velocities are asked (the images' are never), for engines that can skip them.
    """

    def __init__(self, box, radii, make_inner: Callable[..., Any], *, rigid=None, rotation=None, squirms=None):
        self.film_box = np.broadcast_to(np.asarray(box, float), (3,)).copy()
        self.radii = np.asarray(radii, float)
        N = self.N = self.radii.size
        flags = [np.zeros(N, bool) if x is None else np.asarray(x, bool) for x in (rigid, rotation, squirms)]
        self.rigid = flags[0]
        self.inner = make_inner(
            doubled_box(self.film_box),
            with_images(self.radii, "flag"),
            *(with_images(f, "flag") for f in flags),
            np.concatenate([np.ones(N, bool), np.zeros(N, bool)]),
        )
        self.self_strain = np.asarray(self.inner.self_strain)[:N]
        self.cg_tolerance = self.inner.cg_tolerance
        self.timers = self.inner.timers
        self.counts = self.inner.counts
        self.noise = None
        self.positions = None
        # the fast method's spectrally coupled particles (theirs, not their images'): their
        # Brownian remainder depends on the height (fcm.film_remainder), drawn here
        isml = getattr(self.inner, "isml", None)
        self._small = np.zeros(0, np.int64) if isml is None else np.asarray(isml)[np.asarray(isml) < N]
        self._remainder = None

    # --- what the contract lists ---------------------------------------------------------
    @property
    def box(self) -> np.ndarray:
        return self.film_box

    @property
    def grid(self) -> tuple:
        """The film's grid: the doubled domain's with half its points in z."""
        nx, ny, nz = self.inner.grid
        return (nx, ny, nz // 2)

    @property
    def two_grid(self) -> bool:
        return self.inner.two_grid

    def set_positions(self, Y: np.ndarray) -> None:
        Y = np.asarray(Y, float)
        if Y.shape != (self.N, 3):
            raise ValueError(f"positions must have shape ({self.N}, 3), not {Y.shape}")
        self.positions = Y
        self.inner.set_positions(mirror_positions(Y))

    def solve(self, F=None, G=None, H=None, K=None, S0=None, background=None) -> Solution:
        sol = self.inner.solve(**_forcing_with_images(F, G, H, K, S0), background=background)
        N = self.N
        V = sol.V[:N]
        if self._is_noise(background):
            # the remainder at the corrector's point, and the other half of its drift (the
            # midpoint gives (kT/2) ∂r_zz/∂z: `_small_increments`)
            inc, drift = self._small_increments()
            V[self._small] += inc
            V[self._small, 2] += drift
        return Solution(
            V,
            sol.Omega[:N],
            sol.E[:N],
            sol.S[:N],
            sol.iterations,
            sol.residual,
            sol.coarse_iterations,
            sol.warm_residual,
            None if sol.S_refined is None else sol.S_refined[:N],
        )

    def average(self, u, *, needM=None):
        V, M = self.inner.average(u, needM=with_images(needM, "flag"))
        V = V[: self.N]
        if self._is_noise(u):
            V[self._small] += self._small_increments()[0]
        return V, M[: self.N]

    def _is_noise(self, u) -> bool:
        return self._remainder is not None and u is not None and u is self.noise.field

    def _small_increments(self):
        """The small particles' independent increments of the step at their present heights,
        sqrt(2 kT r(z)/dt) ξ (ξ drawn once a step, as the random flow), and (kT/2) ∂r_zz/∂z.
        Evaluated at the drifter's start and again at the corrector's midpoint with the same
        ξ, the increment's correlation with the drifter's supplies the other (kT/2) ∂r_zz/∂z
        (Itô: E[√r(z + ½dt V₀) ξ] √(2kT/dt) = (kT/2) ∂r/∂z + O(dt))."""
        r, dr = self._remainder.diagonal(self.positions[self._small, 2])
        kT, dt = self._noise_kT_dt
        return np.sqrt(2.0 * kT * r / dt) * self._xi, 0.5 * kT * dr

    def _draw_small(self, step: int) -> None:
        rng.fill_normal(self._xi, self._seed, step, STREAM_SMALL_NOISE)

    def rigid_strain(self, u) -> np.ndarray:
        return self._half_five(self.inner.rigid_strain(u))

    def _half_five(self, x):
        return None if x is None else x[: int(self.rigid.sum())]

    def coarse_rigidity(self, F=None, G=None, H=None, K=None, S0=None, background_strain=None):
        S = self.inner.coarse_rigidity(
            **_forcing_with_images(F, G, H, K, S0), background_strain=with_images(background_strain, "five")
        )
        return None if S is None else S[: self.N]

    def rigid_response(self, r, target):
        # the doubled residual's norm is √2 times the half's
        x, k = self.inner.rigid_response(with_images(r, "five"), math.sqrt(2.0) * target)
        return self._half_five(x), k

    def force_strain(self, F) -> np.ndarray:
        return self._half_five(self.inner.force_strain(with_images(F, "vector")))

    def random_flow(self, kT, dt, seed):
        inner = self.inner.random_flow(kT, dt, seed)
        on_draw = None
        if getattr(inner, "small_std", None) is not None:
            # the fast method: the inner engine's increments are the periodic cube's; the film's
            # depend on the height and are drawn here instead
            inner.small_std[:] = 0.0
            e = self.inner
            self._remainder = SmallRemainder(e.stokes.box, e.stokes.grid, e.sigD[self._small], e.eta)
            self._xi = np.zeros((self._small.size, 3))
            self._noise_kT_dt = (float(kT), float(dt))
            self._seed = int(seed)
            on_draw = self._draw_small
        self.noise = MirroredFlow(inner, on_draw)
        return self.noise

    def rest(self) -> None:
        self.inner.rest()

    def last_flow_into(self, out=None):
        """The doubled domain's total flow of the last solve (see `film_field`)."""
        return self.inner.last_flow_into(out)

    def wisdom(self) -> tuple:
        return self.inner.wisdom()

    def memory_bytes(self) -> int:
        return int(self.inner.memory_bytes())


def _forcing_with_images(F, G, H, K, S0) -> dict:
    """The solve's forcing of the 2N particles: each array and its images' (R F, R G R, ...)."""
    kinds = {"F": "vector", "G": "tensor", "H": "vector", "K": "tensor", "S0": "tensor"}
    given = {"F": F, "G": G, "H": H, "K": K, "S0": S0}
    return {k: with_images(a, kinds[k]) for k, a in given.items()}


def film_field(u: np.ndarray) -> np.ndarray:
    """The film's part of a doubled-domain field: the planes z = 0 ... Lz, both walls included."""
    return u[..., : u.shape[3] // 2 + 1]
