"""Spectral Stokes solve in a triply periodic box with pyFFTW real transforms.

u = ifft( (I - k̂k̂) fft(f) / (eta k^2) ): with numpy's DFT conventions the grid
factors cancel (u_x = (1/V) Σ_k û(k) e^{ikx} and f̂(k) = ΔV Σ_x f_x e^{-ikx}).
The k = 0 mode is zero (no mean flow) and Nyquist modes of even grids are zero:
they cannot be differentiated consistently (model.md §2).

Plans are made once per grid; FFTW_ESTIMATE plans are deterministic, so the same
input gives bit-identical output for any thread count (checked in the tests).
"""

from __future__ import annotations

import numpy as np
import pyfftw

from . import kernels


def wavenumbers(L: float, n: int, real_axis: bool = False) -> np.ndarray:
    """Angular wavenumbers 2 pi m / L in FFT order (the r2c half axis when real_axis)."""
    freq = np.fft.rfftfreq(n, d=L / n) if real_axis else np.fft.fftfreq(n, d=L / n)
    return 2.0 * np.pi * freq


class SpectralStokes:
    """One grid's FFT plans, wavenumbers and Green's function, reused every solve."""

    def __init__(self, box, grid, viscosity: float, threads: int = 1, planning: str = "estimate"):
        self.box = np.asarray(box, float)
        self.grid = tuple(int(n) for n in grid)
        self.eta = float(viscosity)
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
        flags = ("FFTW_MEASURE",) if planning == "measure" else ("FFTW_ESTIMATE",)
        self.real = pyfftw.empty_aligned((3, nx, ny, nz), dtype="float64")
        self.spec = pyfftw.empty_aligned((3, nx, ny, nz // 2 + 1), dtype="complex128")
        # One 3-D plan per component: FFTW_ESTIMATE picks faster plans for a contiguous
        # 3-D array than for the batched 4-D one (measured ~25 % at 192^3 on 2 cores).
        fl = flags + ("FFTW_DESTROY_INPUT",)
        self._fwd = [pyfftw.FFTW(self.real[c], self.spec[c], axes=(0, 1, 2), threads=threads, flags=fl)
                     for c in range(3)]
        self._bwd = [pyfftw.FFTW(self.spec[c], self.real[c], axes=(0, 1, 2), direction="FFTW_BACKWARD",
                                 threads=threads, flags=fl) for c in range(3)]
        self.real[...] = 0.0

    def forward(self):
        for plan in self._fwd:
            plan()

    def backward(self):
        for plan in self._bwd:
            plan()

    def solve_in_place(self):
        """self.real holds the force density on entry and the velocity on return."""
        self.forward()
        kernels.project_stokes(self.spec, self.kx, self.ky, self.kz, self.green)
        self.backward()
        return self.real
