"""A film's transforms: the doubled periodic FFT (what fcm.walls ships) against FFTW's
real-to-real kinds on the film's own grid, measured in one process.

The film's grid has its points on both walls, z_k = k Lz/nz, k = 0 ... nz. u_x, u_y are
even about each wall (REDFT00 on the nz + 1 planes), u_z odd and zero on them (RODFT00 on
the nz - 1 interior planes); x and y stay periodic (a real-to-complex 2-D transform of
each z-plane's coefficients). The doubled route is one real-to-complex 3-D transform of
(nx, ny, 2 nz) per component. Both are timed forward and backward (a Stokes solve does
one of each per component), FFTW_MEASURE, single-threaded, alternately, as medians of
repeats. Also: the share of a film step the transforms are (the rest, spreading and
gathering the images too, is what the doubled route costs beyond its transforms).

    python benchmarks/film_transforms.py [nx nz] [--repeats 15]
    -> benchmarks/results/film_transforms.json
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np
import pyfftw

FLAGS = ("FFTW_MEASURE",)


def doubled_pair(nx, nz):
    real = pyfftw.empty_aligned((3, nx, nx, 2 * nz), "float64")
    spec = pyfftw.empty_aligned((3, nx, nx, nz + 1), "complex128")
    fwd = pyfftw.FFTW(real, spec, axes=(1, 2, 3), threads=1, flags=FLAGS)
    bwd = pyfftw.FFTW(spec, real, axes=(1, 2, 3), threads=1, direction="FFTW_BACKWARD", flags=FLAGS)
    real[...] = np.random.default_rng(0).random(real.shape)
    return lambda: (fwd(), bwd())


def r2r_pair(nx, nz):
    """Per component: the z transform (even or odd kind), then the periodic (x, y) one."""
    plans = []
    for kind, n in (("FFTW_REDFT00", nz + 1), ("FFTW_REDFT00", nz + 1), ("FFTW_RODFT00", nz - 1)):
        a = pyfftw.empty_aligned((nx, nx, n), "float64")
        b = pyfftw.empty_aligned((nx, nx, n), "float64")
        c = pyfftw.empty_aligned((nx, nx // 2 + 1, n), "complex128")
        z_f = pyfftw.FFTW(a, b, axes=(2,), direction=[kind], threads=1, flags=FLAGS)
        z_b = pyfftw.FFTW(b, a, axes=(2,), direction=[kind], threads=1, flags=FLAGS)
        xy_f = pyfftw.FFTW(b, c, axes=(0, 1), threads=1, flags=FLAGS)
        xy_b = pyfftw.FFTW(c, b, axes=(0, 1), threads=1, direction="FFTW_BACKWARD", flags=FLAGS)
        a[...] = np.random.default_rng(1).random(a.shape)
        plans.append((z_f, xy_f, xy_b, z_b))

    def run():
        for z_f, xy_f, xy_b, z_b in plans:
            z_f()
            xy_f()
            xy_b()
            z_b()

    return run


def film_step(nx, nz):
    """Seconds of one Stokes solve of a film's tracers (spread, transforms, gather) through
    fcm.walls, and of its transforms alone (SpectralStokes on the doubled grid)."""
    from squirmsim.fcm.engine import FCM
    from squirmsim.fcm.walls import MirrorWalls

    L, H = 115.0, 115.0 * nz / nx
    rng = np.random.default_rng(2)
    n = 1255
    Y = rng.random((n, 3)) * [L, L, H - 2.2] + [0, 0, 1.1]

    def inner(box2, radii2, rigid2, rotation2, _s, velocity):
        return FCM(
            box2, (nx, nx, 2 * nz), 1.0, radii2, rigid=rigid2, rotation=rotation2, velocity=velocity, planning="measure"
        )

    e = MirrorWalls([L, L, H], np.ones(n), inner)
    e.set_positions(Y)
    F = rng.normal(size=(n, 3))
    e.solve(F=F)
    st = e.inner.stokes

    def solve():
        e.set_positions(Y)
        e.solve(F=F)

    def transforms():
        st.forward()
        st.backward()

    return solve, transforms


def median_time(fn, repeats):
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return statistics.median(out)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("nx", nargs="?", type=int, default=192)
    ap.add_argument("nz", nargs="?", type=int, default=25)
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("-o", default=str(Path(__file__).parent / "results" / "film_transforms.json"))
    a = ap.parse_args()
    doubled, r2r = doubled_pair(a.nx, a.nz), r2r_pair(a.nx, a.nz)
    solve, transforms = film_step(a.nx, a.nz)
    td, tr, ts, tt = [], [], [], []
    for _ in range(a.repeats):  # alternately, so drifts of a shared machine fall on both
        td.append(median_time(doubled, 1))
        tr.append(median_time(r2r, 1))
        ts.append(median_time(solve, 1))
        tt.append(median_time(transforms, 1))
    res = {
        "grid_film": [a.nx, a.nx, a.nz],
        "grid_doubled": [a.nx, a.nx, 2 * a.nz],
        "repeats": a.repeats,
        "doubled_fft_s": statistics.median(td),
        "r2r_s": statistics.median(tr),
        "r2r_over_doubled": statistics.median(tr) / statistics.median(td),
        "film_solve_1255_tracers_s": statistics.median(ts),
        "film_solve_transforms_s": statistics.median(tt),
        "transform_share_of_solve": statistics.median(tt) / statistics.median(ts),
        "command": f"python benchmarks/film_transforms.py {a.nx} {a.nz} --repeats {a.repeats}",
    }
    Path(a.o).parent.mkdir(parents=True, exist_ok=True)
    Path(a.o).write_text(json.dumps(res, indent=1) + "\n")
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
