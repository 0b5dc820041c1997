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
method's small particles also draw independent increments sized by the periodic cube's
self-mobility, not the film's: a scene refuses the fast method with Brownian motion
between walls (model.film_engine).

The doubled FFT was chosen over FFTW's real-to-real (DCT/DST) kinds on the half grid,
measured: `benchmarks/film_transforms.py` (docs/film.md, "Speed").
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from .engine import Solution

MIRROR = np.array([1.0, 1.0, -1.0])  # R, as a vector of signs
# R T R of a symmetric traceless T in engine.STRESSLET_BASIS coordinates: xz and yz flip
MIRROR_FIVE = np.array([1.0, 1.0, 1.0, -1.0, -1.0])
_TENSOR_SIGNS = np.outer(MIRROR, MIRROR)


def doubled_box(box) -> np.ndarray:
    """The periodic box whose mirror-symmetric flows are the film's: (Lx, Ly, 2 Lz)."""
    b = np.broadcast_to(np.asarray(box, float), (3,)).copy()
    b[2] *= 2.0
    return b


def mirror_positions(Y: np.ndarray) -> np.ndarray:
    """(2N, 3): the particles then their images (x, y, -z)."""
    Y = np.asarray(Y, float)
    return np.concatenate([Y, Y * MIRROR])


def with_images(A: np.ndarray | None, kind: str) -> np.ndarray | None:
    """Per-particle array A and its images' after it: kind "vector" (R a), "tensor" (R T R),
    "five" (R T R in five coordinates), "flag" (the same)."""
    if A is None:
        return None
    A = np.asarray(A)
    if kind == "vector":
        image = A * MIRROR
    elif kind == "tensor":
        image = A * _TENSOR_SIGNS
    elif kind == "five":
        image = A * MIRROR_FIVE
    elif kind == "flag":
        image = A
    else:
        raise ValueError(f"unknown kind {kind!r}")
    return np.concatenate([A, image])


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

    def __init__(self, inner):
        self.inner = inner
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
        return self.inner.draw(step)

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
        self.inner.set_positions(mirror_positions(Y))

    def solve(self, F=None, G=None, H=None, K=None, S0=None, background=None) -> Solution:
        sol = self.inner.solve(
            F=with_images(F, "vector"),
            G=with_images(G, "tensor"),
            H=with_images(H, "vector"),
            K=with_images(K, "tensor"),
            S0=with_images(S0, "tensor"),
            background=background,
        )
        N = self.N
        return Solution(
            sol.V[:N],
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
        return V[: self.N], M[: self.N]

    def rigid_strain(self, u) -> np.ndarray:
        return self._half_five(self.inner.rigid_strain(u))

    def _half_five(self, x):
        return None if x is None else x[: int(self.rigid.sum())]

    def coarse_rigidity(self, F=None, G=None, H=None, K=None, S0=None, background_strain=None):
        S = self.inner.coarse_rigidity(
            F=with_images(F, "vector"),
            G=with_images(G, "tensor"),
            H=with_images(H, "vector"),
            K=with_images(K, "tensor"),
            S0=with_images(S0, "tensor"),
            background_strain=with_images(background_strain, "five"),
        )
        return None if S is None else S[: self.N]

    def rigid_response(self, r, target):
        # the doubled residual's norm is √2 times the half's
        x, k = self.inner.rigid_response(with_images(r, "five"), math.sqrt(2.0) * target)
        return self._half_five(x), k

    def force_strain(self, F) -> np.ndarray:
        return self._half_five(self.inner.force_strain(with_images(F, "vector")))

    def random_flow(self, kT, dt, seed):
        self.noise = MirroredFlow(self.inner.random_flow(kT, dt, seed))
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


def film_field(u: np.ndarray) -> np.ndarray:
    """The film's part of a doubled-domain field: the planes z = 0 ... Lz, both walls included."""
    return u[..., : u.shape[3] // 2 + 1]
