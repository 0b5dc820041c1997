"""Spectral Stokes solve in a triply periodic box with pyFFTW real transforms.

u = ifft( (I - k̂k̂) fft(f) / (eta k^2) ): with numpy's DFT conventions the grid
factors cancel (u_x = (1/V) Σ_k û(k) e^{ikx} and f̂(k) = ΔV Σ_x f_x e^{-ikx}).
The k = 0 mode is zero (no mean flow) and Nyquist modes of even grids are zero:
they cannot be differentiated consistently (model.md §2).

Two ways to plan, both giving bit-identical output for any thread count:

* "estimate": one FFTW_ESTIMATE 3-D plan per component (deterministic, portable, slow:
  ~2-4x a measured plan at 192^3);
* "measure": each 3-D transform is cut into a fixed number of slabs (set by the grid
  alone: `slab_count`), a 2-D transform over (y, z) per x-slab then a 1-D transform along x per
  y-slab, every slab by its own single-threaded FFTW_MEASURE plan, the slabs run by a
  pool of `threads` workers. A slab's arithmetic does not depend on which worker runs
  it or how many there are, so the bits do not depend on the thread count; the plans
  FFTW measured are kept as wisdom (`wisdom()`), and a run resumed with that wisdom
  makes exactly the same plans, hence the same bits.

precision "single" keeps the grids in float32 (the Gaussians, tables and sums over
particles stay float64): the transforms cost about half and the grid memory halves,
for a relative velocity error ~1e-6 (tests/test_speed.py, benchmarks/float32_error.py),
far below any tolerance the Gaussians' supports are chosen for (>= 1e-5).
"""

from __future__ import annotations

import threading

import numpy as np
import pyfftw

from . import kernels

PLANNING = ("estimate", "measure")
PRECISION = ("double", "single")
# Slabs per transform: enough to balance 2-16 workers, few enough that a slab stays long.
SLABS = 8
# Grids up to this many points get two slabs per component: their transforms are so short
# that dispatching 8 slabs costs more than the work, and one slab a component leaves one
# of two workers idle part of the time. Two slabs give the faster minimum; their medians
# are within noise of one slab's (benchmarks/fast_kernels.py, docs/fast_method.md "Speed").
SMALL_GRID_POINTS = 2**19
SMALL_GRID_SLABS = 2
# Estimate plans on grids up to this many points run on one thread whatever `threads` is.
# A threaded FFTW call wakes its own OpenMP team (pyFFTW bundles a libgomp of its own,
# beside Numba's): with passive waiting alone that cost ~230 us a forward and backward pair
# on 2 cores, against 10 us on one thread at 12^3 and 150 at 32^3; with squirmsim's 3000
# spins, in a step whose Numba kernels alternate with the transforms, one thread was
# 0.75-1.11x the threaded step at 12^3-32^3 (benchmarks/results/estimate_serial_*.txt).
# An estimate plan's arithmetic does not depend on its thread count: this moves no bit.
ESTIMATE_SERIAL_POINTS = 32**3
# Measured plans' slabs on grids up to this many points run on the caller's thread alone:
# a hand-off to the pool's worker (two a transform) costs more than the half of the work
# it takes. Forward and backward, 3 float32 components, alternated: 24³ 0.36 against 0.55 ms
# with two workers, 32³ 0.32 against 0.54, 40³ 0.96 against 1.06, 48³ 1.60 against 1.63,
# 56³ 2.59 against 2.51 (benchmarks/serial_slabs.py, results/serial_slabs_2026-12-25.txt;
# in phi_15's step, whose split map's far grid is 32³, 0.94-1.03: within the step's noise).
# The slabs and their plans are the same either way: this moves no bit.
SERIAL_SLAB_POINTS = 40**3


def slab_count(shape) -> int:
    """Slabs per transform of a grid: set by the grid alone, so bits never follow threads."""
    return SMALL_GRID_SLABS if int(np.prod(shape)) <= SMALL_GRID_POINTS else SLABS


def wavenumbers(L: float, n: int, real_axis: bool = False) -> np.ndarray:
    """Angular wavenumbers 2 pi m / L in FFT order (the r2c half axis when real_axis)."""
    freq = np.fft.rfftfreq(n, d=L / n) if real_axis else np.fft.fftfreq(n, d=L / n)
    return 2.0 * np.pi * freq


def import_wisdom(wisdom) -> None:
    """Make FFTW's planner reuse measured plans (a tuple of bytes from `SpectralStokes.wisdom`)."""
    if wisdom:
        pyfftw.import_wisdom(tuple(bytes(w) for w in wisdom))


def export_wisdom() -> tuple:
    return tuple(pyfftw.export_wisdom())


def _bounds(n, parts):
    edges = np.linspace(0, n, min(parts, n) + 1).round().astype(int)
    return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:]) if b > a]


class SlabTransforms:
    """Forward r2c and backward c2r of a (3, nx, ny, nz) field, slab by slab (see module doc).

    The backward transform is NOT normalised: callers fold 1/N into their multipliers.
    """

    def __init__(self, real, spec, threads):
        flags = ("FFTW_MEASURE",)
        slabs = slab_count(real.shape[1:])
        xs = _bounds(real.shape[1], slabs)
        ys = _bounds(real.shape[2], slabs)
        f1, f2, b1, b2 = [], [], [], []
        for c in range(real.shape[0]):
            for a, b in xs:
                f1.append(
                    pyfftw.FFTW(
                        real[c, a:b], spec[c, a:b], axes=(1, 2), threads=1, flags=flags + ("FFTW_DESTROY_INPUT",)
                    )
                )
                b1.append(
                    pyfftw.FFTW(
                        spec[c, a:b],
                        real[c, a:b],
                        axes=(1, 2),
                        threads=1,
                        direction="FFTW_BACKWARD",
                        flags=flags + ("FFTW_DESTROY_INPUT",),
                    )
                )
            for a, b in ys:
                f2.append(pyfftw.FFTW(spec[c, :, a:b], spec[c, :, a:b], axes=(0,), threads=1, flags=flags))
                b2.append(
                    pyfftw.FFTW(
                        spec[c, :, a:b], spec[c, :, a:b], axes=(0,), threads=1, direction="FFTW_BACKWARD", flags=flags
                    )
                )
        # measuring overwrote the arrays
        real[...] = 0.0
        spec[...] = 0.0
        self.threads = int(threads)
        # each stage's slabs dealt out once to the workers (the caller's thread is worker 0)
        n = max(1, min(self.threads, max(len(f1), len(f2))))
        if int(np.prod(real.shape[1:])) <= SERIAL_SLAB_POINTS:
            n = 1
        self._stages_fwd = tuple(_deal(st, n) for st in (f1, f2))
        self._stages_bwd = tuple(_deal(st, n) for st in (b2, b1))
        self._pool = _StaticPool(n) if n > 1 else None

    def _run(self, stages):
        for groups in stages:
            if self._pool is None:
                for p in groups[0]:
                    p.execute()
            else:
                self._pool.run(groups)

    def forward(self):
        self._run(self._stages_fwd)

    def backward(self):
        self._run(self._stages_bwd)

    def close(self):
        if self._pool is not None:
            self._pool.close()
            self._pool = None


def _deal(plans, n):
    """The plans of a stage in n groups of (nearly) equal size, in order."""
    return tuple(tuple(plans[g::n]) for g in range(n))


class _StaticPool:
    """Worker threads that each run a fixed group of a stage's plans; the caller runs group 0.

    One hand-off a stage instead of one future a slab: at the fast method's 72³ grid a
    3-component transform is ~2 ms and a future ~30 us (12 slabs a transform). Which
    thread runs a plan never changes its arithmetic, so bits do not follow threads. The
    workers hold no reference to the pool: when it is collected they are told to stop.
    """

    def __init__(self, n):
        self._go = [threading.Semaphore(0) for _ in range(n - 1)]
        self._done = threading.Semaphore(0)
        self._box = [None]  # the stage being run, shared with the workers
        for g in range(1, n):
            args = (self._go[g - 1], self._done, self._box, g)
            threading.Thread(target=_pool_worker, args=args, daemon=True).start()

    def run(self, groups):
        self._box[0] = groups
        for s in self._go:
            s.release()
        try:
            for p in groups[0]:
                p.execute()
        finally:
            for _ in self._go:
                self._done.acquire()

    def close(self):
        self._box[0] = None
        for s in self._go:
            s.release()
        self._go = []

    def __del__(self):
        self.close()


def _pool_worker(go, done, box, g):
    while True:
        go.acquire()
        groups = box[0]
        if groups is None:
            return
        try:
            for p in groups[g]:
                p.execute()
        finally:
            done.release()


class SpectralStokes:
    """One grid's FFT plans, wavenumbers and Green's function, reused every solve."""

    def __init__(
        self,
        box,
        grid,
        viscosity: float,
        threads: int = 1,
        planning: str = "estimate",
        precision: str = "double",
        wisdom=None,
    ):
        if planning not in PLANNING:
            raise ValueError(f"planning must be one of {PLANNING}, not {planning!r}")
        if precision not in PRECISION:
            raise ValueError(f"precision must be one of {PRECISION}, not {precision!r}")
        self.box = np.asarray(box, float)
        self.grid = tuple(int(n) for n in grid)
        self.eta = float(viscosity)
        self.threads = int(threads)
        self.planning = planning
        self.precision = precision
        self.real_dtype = np.float32 if precision == "single" else np.float64
        self.complex_dtype = np.complex64 if precision == "single" else np.complex128
        nx, ny, nz = self.grid
        self.h = self.box / np.asarray(self.grid)
        self.cell_volume = float(np.prod(self.h))
        self.kx = wavenumbers(self.box[0], nx)
        self.ky = wavenumbers(self.box[1], ny)
        self.kz = wavenumbers(self.box[2], nz, real_axis=True)
        kk = self.kx[:, None, None] ** 2 + self.ky[None, :, None] ** 2 + self.kz[None, None, :] ** 2
        green = np.zeros_like(kk)
        np.divide(1.0, self.eta * kk, out=green, where=kk > 0)
        if nx % 2 == 0:
            green[nx // 2, :, :] = 0.0
        if ny % 2 == 0:
            green[:, ny // 2, :] = 0.0
        if nz % 2 == 0:
            green[:, :, nz // 2] = 0.0
        green[0, 0, 0] = 0.0
        self.green = green
        # what the backward transform leaves to multiply by: 1 (normalised) or 1/N
        self.inverse_scale = 1.0 if planning == "estimate" else 1.0 / (nx * ny * nz)
        self._green_solve = green if planning == "estimate" else green * self.inverse_scale
        if planning == "measure":
            import_wisdom(wisdom)
        self.real, self.spec, self._fwd, self._bwd = self.make_buffers()
        self.real[...] = 0.0

    def make_buffers(self):
        """(real, spec, forward plans, backward plans) of a new field of this grid.

        The random flow owns such a set, so it never writes into the solver's buffers.
        """
        nx, ny, nz = self.grid
        real = pyfftw.empty_aligned((3, nx, ny, nz), dtype=self.real_dtype)
        spec = pyfftw.empty_aligned((3, nx, ny, nz // 2 + 1), dtype=self.complex_dtype)
        if self.planning == "measure":
            t = SlabTransforms(real, spec, self.threads)
            return real, spec, t.forward, t.backward
        # One 3-D plan per component: FFTW_ESTIMATE picks faster plans for a contiguous
        # 3-D array than for the batched 4-D one (measured when the engine was written;
        # the measured-plan path above is the one the paper scenes use).
        fl = ("FFTW_ESTIMATE", "FFTW_DESTROY_INPUT")
        th = 1 if nx * ny * nz <= ESTIMATE_SERIAL_POINTS else self.threads
        fwd = [pyfftw.FFTW(real[c], spec[c], axes=(0, 1, 2), threads=th, flags=fl) for c in range(3)]
        bwd = [
            pyfftw.FFTW(spec[c], real[c], axes=(0, 1, 2), direction="FFTW_BACKWARD", threads=th, flags=fl)
            for c in range(3)
        ]
        return real, spec, _sequence(fwd), _sequence(bwd)

    def wisdom(self) -> tuple:
        """FFTW's wisdom after planning (bytes): saved with a run, it fixes the measured plans."""
        return export_wisdom() if self.planning == "measure" else ()

    def forward(self):
        self._fwd()

    def backward(self):
        """Inverse transform of self.spec into self.real, times `inverse_scale` short of normalised."""
        self._bwd()

    def solve_in_place(self, on_spectrum=None):
        """self.real holds the force density on entry and the velocity on return;
        on_spectrum(spec) sees the velocity's spectrum before the inverse transform."""
        self.forward()
        kernels.project_stokes(self.spec, self.kx, self.ky, self.kz, self._green_solve)
        if on_spectrum is not None:
            on_spectrum(self.spec)
        self.backward()
        return self.real

    def memory_bytes(self) -> int:
        return int(
            self.real.nbytes
            + self.spec.nbytes
            + self.green.nbytes
            + (self._green_solve.nbytes if self._green_solve is not self.green else 0)
        )


def _sequence(plans):
    def run():
        for p in plans:
            p()

    return run
