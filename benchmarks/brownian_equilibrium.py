"""Equilibrium of two rigid Brownian spheres with only the steric barrier (model.md §4-5).

    python benchmarks/brownian_equilibrium.py [--steps 450000] [--quick] \
        [--out benchmarks/results/brownian_equilibrium.txt]

With hydrodynamic interactions the stationary distribution is still Boltzmann if, and
only if, the integrator supplies the thermal drift kT ∇·M. For two spheres in a periodic
cube the minimum-image separation x is then distributed as exp(-U(|x|)/kT) uniformly over
the cube [-L/2, L/2]^3, so the pair distance r has the density

    p(r) ∝ A(r) exp(-U(r)/kT),   A(r) = 4 pi r^2 x (fraction of the sphere of radius r
                                  inside the cube)  (= 4 pi r^2 for r < L/2),

with U the barrier potential: integrating F = F_ref q^4 r/S (q = (R^2 - r^2)/(R^2 - S^2),
S = a_i + a_j, R = range S) from r to R gives U(r) = F_ref (R^2 - S^2) q^5 / (10 S).
U is also obtained here by integrating the engine's own barrier forces (Barrier.forces),
and the two must agree.

Two independent drifter-corrector runs (seeds s and s+1) go in parallel, one core each,
and are pooled; --with-em replaces the second by Euler-Maruyama, which misses the drift.
Its stationary bias is small for FCM spheres (soft near field, no lubrication): the 1-D
estimate ln p_EM - ln p = -∫ (∇·M)_r / M_rr dr from the engine's rigid pair mobility,
printed in the last column, is a few per cent near contact, so telling EM from DC needs
per-bin errors of ~1 %, i.e. ~10x the default run; the default run checks the
drifter-corrector against Boltzmann at the few-per-cent level. Standard errors per bin
come from block averages (40 blocks per run, each much longer than the pair's
decorrelation time of ~700 steps).

Choices: a small box (L = 4.5 a, just above twice the barrier range 2.2 a) so that the
pair meets often; a barrier of F_ref = 10 kT/a (U(contact) = 0.42 kT, 2.8 kT at 1.9 a,
10.5 kT at 1.8 a); an rms step of 0.015 a per component, so that the barrier drift per
step (<= 0.01 a where U < 5 kT) stays well below the potential's length scale kT/F.
"""

from __future__ import annotations

import argparse
import math
import os
import shlex
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context

import numpy as np
from scipy import integrate, stats

A = 1.0
ETA = 1.0
KT = 1.0
# the first bin holds every r < 1.9 a; r never exceeds L sqrt(3)/2 = 3.897 a in the default box
EDGES = np.array([0.0, 1.9, 1.95, 2.0, 2.05, 2.1, 2.15, 2.2, 2.3, 2.4, 2.5, 2.7, 2.9, 3.1, 3.3, 3.9])


def scene_text(L, grid, dt, steps, seed, strength, integrator, Y):
    pos = ", ".join(f"[{x:.17g}, {y:.17g}, {z:.17g}]" for x, y, z in Y)
    return f"""
[domain]
box = {L!r}
grid = {grid}
[fluid]
viscosity = {ETA!r}
[thermal]
kT = {KT!r}
[[species]]
name = "bead"
radius = {A!r}
count = 2
rigid = true
positions = [{pos}]
[steric]
enabled = true
strength = {strength!r}
range = 1.1
overlap_stop = 0.7
[time]
dt = {dt!r}
steps = {steps}
seed = {seed}
integrator = "{integrator}"
[solver]
tolerance = 1e-4
threads = 1
"""


def self_mobility(L):
    x = A / L
    return (1 - 2.837297 * x + 4 * x ** 3) / (6 * math.pi * ETA * A)


def simulate(args):
    """One trajectory; returns the pair distance after every step (float32) and timing."""
    integrator, L, grid, ell, steps, seed, strength = args
    from squirmsim.integrate import INTEGRATORS
    from squirmsim.model import Model
    from squirmsim.scene import parse_scene

    dt = ell ** 2 / (2 * KT * self_mobility(L))
    Y = np.array([[1.0, 1.0, 1.0], [3.2, 1.1, 1.3]])
    model = Model(parse_scene(scene_text(L, grid, dt, steps, seed, strength, integrator, Y)))
    step = INTEGRATORS[integrator]
    p = np.tile([0.0, 0.0, 1.0], (2, 1))
    r = np.empty(steps, np.float32)
    t0 = time.perf_counter()
    for s in range(steps):
        Y, p, _ = step(model, Y, p, s, dt)
        d = Y[1] - Y[0]
        d -= L * np.round(d / L)
        r[s] = math.sqrt(float(d @ d))
    return integrator, r, time.perf_counter() - t0, dt, tuple(model.grid)


def barrier_potential(L, strength, rs):
    """U(r)/kT from the engine's barrier forces (trapezoid on a fine grid) and the closed form."""
    from squirmsim.physics.steric import Barrier

    b = Barrier(np.array([A, A]), np.array([L, L, L]), strength, 1.1, 0.01)
    S, R = 2 * A, 1.1 * 2 * A
    grid = np.linspace(1.5, R, 4001)
    F = []
    for r in grid:
        f = b.forces(np.array([[0.5, 0.5, 0.5], [0.5 + r, 0.5, 0.5]]))
        F.append(-f[0, 0])  # force on particle 1 along +x (pushes it away from particle 0)
    F = np.array(F)
    U_num = -integrate.cumulative_trapezoid(F[::-1], grid[::-1], initial=0.0)[::-1]  # U(R) = 0
    U_num = np.interp(rs, grid, U_num, right=0.0)
    q = np.clip((R ** 2 - rs ** 2) / (R ** 2 - S ** 2), 0.0, None)
    U_cf = strength * (R ** 2 - S ** 2) * q ** 5 / (10 * S)
    return U_num / KT, U_cf / KT


def sphere_in_cube_fraction(rs, L, n=400_000):
    """Fraction of the sphere of radius r (centre at the cube's centre) inside the cube of
    edge L, from a Fibonacci lattice on the unit sphere (error ~ 1/n)."""
    k = np.arange(n) + 0.5
    z = 1 - 2 * k / n
    phi = math.pi * (1 + 5 ** 0.5) * k
    u = np.stack([np.sqrt(1 - z ** 2) * np.cos(phi), np.sqrt(1 - z ** 2) * np.sin(phi), z], axis=1)
    m = np.abs(u).max(axis=1)
    return np.array([np.mean(m * r <= L / 2) for r in rs])


def reference_bins(L, strength, edges):
    # below 1.5 a, U > 100 kT: the density is zero there to double precision
    rs = np.linspace(max(edges[0], 1.5), edges[-1], 20001)
    U_num, U_cf = barrier_potential(L, strength, rs)
    w = 4 * math.pi * rs ** 2 * sphere_in_cube_fraction(rs, L) * np.exp(-U_num)
    cum = integrate.cumulative_trapezoid(w, rs, initial=0.0)
    P = np.diff(np.interp(edges, rs, cum, left=0.0))
    return P / P.sum(), float(np.max(np.abs(U_num - U_cf))), rs, w


def em_bias_1d(L, grid, edges, ref_rs, ref_w):
    """Euler-Maruyama's stationary bias in the 1-D radial reduction:
    ln p_EM = ln p - ∫ (∇·M)_r / M_rr dr, from the engine's rigid pair mobility (finite
    differences) along one direction. Indicative only: the periodic box is not isotropic."""
    from squirmsim.fcm.engine import FCM

    e = FCM((L,) * 3, (grid,) * 3, ETA, np.array([A, A]), rigid=np.array([True, True]), tolerance=1e-4)
    e.cg_tolerance = 1e-11
    xh = np.array([1.0, 0.3, 0.2]) / np.linalg.norm([1.0, 0.3, 0.2])
    Y0 = np.array([1.0, 1.1, 1.2])

    def col(Y, j):
        e.set_positions(Y)
        F = np.zeros((2, 3))
        F.flat[j] = 1.0
        return e.solve(F=F).V.ravel()

    rr = np.linspace(1.75, 3.3, 16)  # (below 1.75 a the density is negligible)
    ratio = []
    h = 1e-3
    for r in rr:
        Y = np.array([Y0, Y0 + r * xh])
        div = np.zeros(6)
        for j in range(6):
            Yp, Ym = Y.copy(), Y.copy()
            Yp.flat[j] += h
            Ym.flat[j] -= h
            div += (col(Yp, j) - col(Ym, j)) / (2 * h)
        M = np.column_stack([col(Y, j) for j in range(6)])
        Mrel = M[3:, 3:] - M[3:, :3] - M[:3, 3:] + M[:3, :3]
        ratio.append(float(xh @ (div[3:] - div[:3])) / float(xh @ Mrel @ xh))
    ratio = np.interp(ref_rs, rr, ratio)
    lnb = -integrate.cumulative_trapezoid(ratio, ref_rs, initial=0.0)
    w = ref_w * np.exp(lnb)
    cum = integrate.cumulative_trapezoid(w, ref_rs, initial=0.0)
    P = np.diff(np.interp(edges, ref_rs, cum, left=0.0))
    return P / P.sum()


def block_histogram(r, edges, blocks):
    inside = (r >= edges[0]) & (r < edges[-1])
    B = len(r) // blocks
    H = np.array([np.histogram(r[b * B:(b + 1) * B][inside[b * B:(b + 1) * B]], edges)[0] for b in range(blocks)],
                 float)
    frac = H / H.sum(axis=1, keepdims=True)
    P = H.sum(0) / H.sum()
    se = frac.std(0, ddof=1) / math.sqrt(blocks)
    return P, se, inside.mean()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=300_000, help="steps per run")
    ap.add_argument("--ell", type=float, default=0.015, help="rms step per component, units of a")
    ap.add_argument("--box", type=float, default=4.5)
    ap.add_argument("--grid", type=int, default=10)
    ap.add_argument("--strength", type=float, default=10.0, help="F_ref in kT/a")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--blocks", type=int, default=40)
    ap.add_argument("--quick", action="store_true", help="20000 steps (smoke test)")
    ap.add_argument("--with-em", action="store_true", help="second run with Euler-Maruyama instead of a second DC seed")
    ap.add_argument("--out", default=None, help="also write the report here")
    a = ap.parse_args(argv)
    steps = 20_000 if a.quick else a.steps
    lines = []

    def out(s=""):
        print(s, flush=True)
        lines.append(s)

    out("# " + " ".join(["python"] + [shlex.quote(x) for x in [sys.argv[0]] + (argv if argv is not None else sys.argv[1:])]))
    out(f"# two rigid spheres a = {A}, box {a.box} a, grid {a.grid}^3, barrier F_ref = {a.strength} kT/a "
        f"(range 1.1), rms step {a.ell} a per component, {steps} steps per integrator, seed {a.seed}")
    t0 = time.perf_counter()
    second = ("euler-maruyama", a.seed) if a.with_em else ("drifter-corrector", a.seed + 1)
    jobs = [(name, a.box, a.grid, a.ell, steps, seed, a.strength * KT / A)
            for name, seed in (("drifter-corrector", a.seed), second)]
    # one core each (the scenes set solver.threads = 1)
    with ProcessPoolExecutor(max_workers=2, mp_context=get_context("spawn")) as ex:
        runs = list(ex.map(simulate, jobs))
    t_sim = time.perf_counter() - t0
    results = {}
    for name, r, wall, dt, grid in runs:
        if name in results:  # pool the two DC seeds (each block lies within one run)
            r0, w0, _, _ = results[name]
            results[name] = (np.concatenate([r0, r]), w0 + wall, dt, grid)
        else:
            results[name] = (r, wall, dt, grid)

    P_ref, dU, ref_rs, ref_w = reference_bins(a.box, a.strength * KT / A, EDGES)
    P_em1d = em_bias_1d(a.box, a.grid, EDGES, ref_rs, ref_w)
    dt = results["drifter-corrector"][2]
    out(f"# dt = {dt:.6g}; simulation wall time {t_sim:.0f} s; "
        + ", ".join(f"{k}: {len(v[0])} steps, {v[1]:.0f} s of process time ({1e3 * v[1] / len(v[0]):.2f} ms/step)"
                    for k, v in results.items()) + f"; grid {results['drifter-corrector'][3]}")
    U_show = barrier_potential(a.box, a.strength * KT / A, np.array([1.8, 1.9, 2.0, 2.1]))[0]
    out(f"# barrier potential: engine forces integrated vs closed form F_ref (R^2-S^2) q^5/(10 S): "
        f"max |dU| = {dU:.2e} kT; U(1.8, 1.9, 2.0, 2.1 a) = {np.round(U_show, 3).tolist()} kT")
    out(f"# reference p(r) ∝ A(r) exp(-U/kT) over [{EDGES[0]}, {EDGES[-1]}] a (conditional on that range); "
        f"SE from {a.blocks} blocks")
    out()
    summary = {}
    header = f"{'r_lo':>5} {'r_hi':>5} {'P_ref':>8} | " + " | ".join(
        f"{'P_' + k[:2]:>8} {'SE':>7} {'dev/SE':>7} {'rel':>7}" for k in results) + f" | {'P_EM,1D':>8}"
    out(header)
    rows = []
    for name, (r, wall, _, _) in results.items():
        P, se, frac_in = block_histogram(r, EDGES, a.blocks * len(r) // steps)
        z = (P - P_ref) / se
        chi2 = float(np.sum(z ** 2))
        dof = len(P) - 1
        summary[name] = dict(P=P, se=se, z=z, chi2=chi2, dof=dof, p=float(stats.chi2.sf(chi2, dof)),
                             maxdev=float(np.max(np.abs(P / P_ref - 1))), maxz=float(np.max(np.abs(z))),
                             frac=frac_in, rmin=float(r.min()))
        rows.append((P, se, z))
    for i in range(len(P_ref)):
        cells = " | ".join(f"{P[i]:8.5f} {se[i]:7.5f} {z[i]:7.2f} {P[i] / P_ref[i] - 1:7.3f}" for P, se, z in rows)
        out(f"{EDGES[i]:5.2f} {EDGES[i + 1]:5.2f} {P_ref[i]:8.5f} | {cells} | {P_em1d[i]:8.5f}")
    out()
    near = EDGES[:-1] < 2.09
    for name, s in summary.items():
        cr = s["P"][near].sum() / P_ref[near].sum()
        cr_se = math.sqrt(np.sum(s["se"][near] ** 2)) / P_ref[near].sum()
        out(f"{name:>18}: chi2 = {s['chi2']:.1f} for {s['dof']} dof (p = {s['p']:.3g}), "
            f"max |P/P_ref - 1| = {s['maxdev']:.3f}, max |dev|/SE = {s['maxz']:.2f}, "
            f"P(r < 2.1 a)/ref = {cr:.3f} +- {cr_se:.3f}; min r = {s['rmin']:.3f} a, "
            f"time in range {s['frac']:.2f}")
    em1 = P_em1d[near].sum() / P_ref[near].sum()
    out(f"{'1-D EM estimate':>18}: P(r < 2.1 a)/ref = {em1:.3f}")
    if a.out:
        os.makedirs(os.path.dirname(a.out) or ".", exist_ok=True)
        with open(a.out, "w") as f:
            f.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
