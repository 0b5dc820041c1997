"""Equilibrium of two rigid Brownian spheres with only the steric barrier (model.md §4-5).

    python benchmarks/brownian_equilibrium.py [--steps 300000] [--quick] [--with-em] \
        [--out benchmarks/results/brownian_equilibrium.txt]

About 9 minutes on 2 idle cores (1.7-1.9 ms per drifter-corrector step and core).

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

Two drifter-corrector runs (seeds s and s+1, one started near contact, one near the
cube's corner) go in parallel, one core each, and are pooled. Two comparisons are
printed: (1) inside the inscribed ball r < L/2, conditional on it, against r^2
exp(-U/kT): the barrier region, well sampled; (2) over the whole cube. The corners of
the cube (r > L/sqrt(2)) are visited in rare bursts and mix over ~10^5 steps, so their
bins have large, poorly estimated errors at this run length; the per-run corner
occupancy is printed to show it.

--with-em replaces the second run by Euler-Maruyama, which misses the drift. Its
stationary bias is small for FCM spheres (soft near field, no lubrication): the 1-D
estimate ln p_EM - ln p = -∫ (∇·M)_r / M_rr dr from the engine's rigid pair mobility,
printed in the last column, is a few per cent near contact, so telling EM from DC this
way needs per-bin errors of ~1 %, i.e. ~10x the default run (tests/test_brownian.py
tells them apart directly, from the one-step drift). The default run checks the
drifter-corrector against Boltzmann at the few-per-cent level.

Standard errors per bin come from block averages over each run (ratio estimator), the
largest of 10, 20 and 40 blocks per run.

Choices: a small box (L = 5 a) so that the pair meets often (in a box of 4.5 a, just
above twice the barrier range, the face-centre "necks" at r = L/2 = 2.25 a nearly close
off the corners of the minimum-image cube); a barrier of F_ref = 10 kT/a (U(contact) =
0.42 kT, 2.8 kT at 1.9 a, 10.5 kT at 1.8 a); an rms step of 0.015 a per component, so
that the barrier drift per step (<= 0.01 a where U < 5 kT) stays well below the
potential's length scale kT/F.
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


def scene_text(L, grid, dt, steps, seed, strength, integrator, Y, rigid=True):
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
rigid = {"true" if rigid else "false"}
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
    return (1 - 2.837297 * x + 4 * x**3) / (6 * math.pi * ETA * A)


def simulate(args):
    """One trajectory; returns the pair distance after every step (float32) and timing."""
    integrator, L, grid, ell, steps, seed, strength, rigid, cg, start = args
    from squirmsim import Simulation
    from squirmsim.scene import parse_scene

    dt = ell**2 / (2 * KT * self_mobility(L))
    # start near contact (r = 2.22 a) or near the cube's corner, the farthest configuration
    rel = np.array([2.2, 0.1, 0.3]) if start == "contact" else 0.45 * L * np.array([1.0, 0.98, 1.02])
    Y = np.array([[1.0, 1.0, 1.0], [1.0, 1.0, 1.0] + rel])
    sim = Simulation(parse_scene(scene_text(L, grid, dt, steps, seed, strength, integrator, Y, rigid)))
    assert sim.integrator == integrator
    if cg is not None:
        sim.model.engine.cg_tolerance = cg
    r = np.empty(steps, np.float32)

    def record(sim):
        Y = sim.positions()
        d = Y[1] - Y[0]
        d -= L * np.round(d / L)
        r[sim.step_index - 1] = math.sqrt(float(d @ d))

    sim.observe(record)
    t0 = time.perf_counter()
    sim.step(steps)
    return integrator, r, time.perf_counter() - t0, dt, tuple(sim.model.grid)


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
    q = np.clip((R**2 - rs**2) / (R**2 - S**2), 0.0, None)
    U_cf = strength * (R**2 - S**2) * q**5 / (10 * S)
    return U_num / KT, U_cf / KT


def sphere_in_cube_fraction(rs, L, n=400_000):
    """Fraction of the sphere of radius r (centre at the cube's centre) inside the cube of
    edge L, from a Fibonacci lattice on the unit sphere (error ~ 1/n)."""
    k = np.arange(n) + 0.5
    z = 1 - 2 * k / n
    phi = math.pi * (1 + 5**0.5) * k
    u = np.stack([np.sqrt(1 - z**2) * np.cos(phi), np.sqrt(1 - z**2) * np.sin(phi), z], axis=1)
    m = np.abs(u).max(axis=1)
    return np.array([np.mean(m * r <= L / 2) for r in rs])


def reference_bins(L, strength, edges):
    # below 1.5 a, U > 100 kT: the density is zero there to double precision
    rs = np.linspace(max(edges[0], 1.5), edges[-1], 20001)
    U_num, U_cf = barrier_potential(L, strength, rs)
    w = 4 * math.pi * rs**2 * sphere_in_cube_fraction(rs, L) * np.exp(-U_num)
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


def block_histogram(runs, edges, blocks_per_run):
    """Pooled bin probabilities of the runs and their standard errors from block averages
    (`blocks_per_run` equal blocks in each run)."""
    H = []
    for r in runs:
        B = len(r) // blocks_per_run
        H += [
            np.histogram(x[np.isfinite(x)], edges)[0] for x in (r[b * B : (b + 1) * B] for b in range(blocks_per_run))
        ]
    H = np.array(H, float)
    N = H.sum(axis=1, keepdims=True)  # samples in range per block (may be 0 for sub-ranges)
    P = H.sum(0) / N.sum()
    # ratio estimator over blocks: SE^2 = B/(B-1) sum_b (H_b - P N_b)^2 / (sum_b N_b)^2
    se = np.sqrt(len(H) / (len(H) - 1) * np.sum((H - P * N) ** 2, axis=0)) / N.sum()
    inside = np.mean([np.mean((r >= edges[0]) & (r < edges[-1])) for r in runs])  # NaN compares False
    return P, se, inside


def blocked_se(runs, edges, blocks):
    """Bin probabilities with a conservative SE: the largest over blockings of 10, 20 and 40
    blocks per run (the visits to the cube's corners, r > L/sqrt(2), come in bursts and
    decorrelate over ~10^5 steps, far slower than r itself, so short blocks underestimate
    their error)."""
    out = [block_histogram(runs, edges, b) for b in sorted({10, 20, blocks})]
    P, _, inside = out[0]
    se = np.max([o[1] for o in out], axis=0)
    return P, se, inside, {b: o[1] for b, o in zip(sorted({10, 20, blocks}), out)}


def bin_edges(L):
    """Fine bins near contact up to L/2 (inside the inscribed ball p ∝ r^2 exp(-U/kT)),
    then six equal bins to the cube's corner L sqrt(3)/2; the first bin holds all r < 1.9 a."""
    near = [e for e in (1.9, 1.95, 2.0, 2.05, 2.1, 2.15, 2.2, 2.3, 2.4) if e < L / 2 - 0.05]
    return np.r_[0.0, near, np.linspace(L / 2, L * math.sqrt(3) / 2 * (1 + 1e-9), 7)]


def table(out, results, edges, P_ref, P_em1d, sel, blocks):
    """Per-bin comparison on the bins `sel` (probabilities renormalised over them), chi-square."""
    idx = np.flatnonzero(sel)
    ref = P_ref[idx] / P_ref[idx].sum()
    em1 = P_em1d[idx] / P_em1d[idx].sum()
    sub = np.r_[edges[idx], edges[idx[-1] + 1]]
    out(
        f"{'r_lo':>5} {'r_hi':>5} {'P_ref':>8} | "
        + " | ".join(f"{'P_' + k[:2]:>8} {'SE':>7} {'dev/SE':>7} {'rel':>7}" for k in results)
        + f" | {'P_EM,1D':>8}"
    )
    rows, summary = [], {}
    for name, (r, _, _, _) in results.items():
        rr = [x[(x >= sub[0]) & (x < sub[-1])] for x in r]
        # blocks by time: keep the time order, mask out-of-range samples with NaN
        masked = [np.where((x >= sub[0]) & (x < sub[-1]), x, np.nan) for x in r]
        P, se, _, bl = blocked_se(masked, sub, blocks)
        z = (P - ref) / se
        chi2 = float(np.sum(z**2))
        summary[name] = (
            chi2,
            len(P) - 1,
            float(np.max(np.abs(P / ref - 1))),
            float(np.max(np.abs(z))),
            sum(len(x) for x in rr) / sum(len(x) for x in r),
            bl,
        )
        rows.append((P, se, z))
    for i in range(len(ref)):
        cells = " | ".join(f"{P[i]:8.5f} {se[i]:7.5f} {z[i]:7.2f} {P[i] / ref[i] - 1:7.3f}" for P, se, z in rows)
        out(f"{sub[i]:5.2f} {sub[i + 1]:5.2f} {ref[i]:8.5f} | {cells} | {em1[i]:8.5f}")
    near = sub[:-1] < 2.09
    for name, (chi2, dof, maxdev, maxz, frac, bl) in summary.items():
        P, se, _ = rows[list(results).index(name)]
        cr = P[near].sum() / ref[near].sum()
        cr_se = math.sqrt(np.sum(se[near] ** 2)) / ref[near].sum()
        out(
            f"{name}: chi2 = {chi2:.1f} for {dof} dof (p = {stats.chi2.sf(chi2, dof):.3g}), "
            f"max |P/P_ref - 1| = {maxdev:.3f}, max |dev|/SE = {maxz:.2f}, "
            f"P(r < 2.1 a)/ref = {cr:.3f} +- {cr_se:.3f}; fraction of the time in these bins {frac:.2f}"
        )
        out(f"  SE(10 blocks/run) / SE({blocks} blocks/run) per bin: {np.round(bl[10] / bl[blocks], 2).tolist()}")
    out(f"1-D Euler-Maruyama estimate: P(r < 2.1 a)/ref = {em1[near].sum() / ref[near].sum():.3f}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=300_000, help="steps per run")
    ap.add_argument("--ell", type=float, default=0.015, help="rms step per component, units of a")
    ap.add_argument("--box", type=float, default=5.0)
    ap.add_argument("--grid", type=int, default=12)
    ap.add_argument("--strength", type=float, default=10.0, help="F_ref in kT/a")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--blocks", type=int, default=40)
    ap.add_argument("--burn", type=int, default=10_000, help="initial steps of each run left out")
    ap.add_argument("--quick", action="store_true", help="20000 steps (smoke test)")
    ap.add_argument("--with-em", action="store_true", help="second run with Euler-Maruyama instead of a second DC seed")
    ap.add_argument(
        "--cg-tolerance",
        type=float,
        default=None,
        help="relative residual of the rigidity CG (default: the engine's, from solver.tolerance)",
    )
    ap.add_argument(
        "--no-rigid",
        action="store_true",
        help="control: non-rigid spheres (their FCM mobility is divergence-free, so no drift is needed)",
    )
    ap.add_argument("--out", default=None, help="also write the report here")
    ap.add_argument("--save", default=None, help="save the pair-distance series (npz) here")
    ap.add_argument("--load", default=None, help="analyse a saved npz instead of simulating")
    a = ap.parse_args(argv)
    steps = 20_000 if a.quick else a.steps
    lines = []

    def out(s=""):
        print(s, flush=True)
        lines.append(s)

    args = argv if argv is not None else sys.argv[1:]
    out("# " + " ".join(["python"] + [shlex.quote(x) for x in [sys.argv[0]] + list(args)]))
    out(
        f"# two {'non-rigid' if a.no_rigid else 'rigid'} spheres a = {A}, box {a.box} a, grid {a.grid}^3, "
        f"barrier F_ref = {a.strength} kT/a "
        f"(range 1.1), rms step {a.ell} a per component, {steps} steps per run, runs: drifter-corrector "
        f"seed {a.seed} and "
        + (f"euler-maruyama seed {a.seed}" if a.with_em else f"drifter-corrector seed {a.seed + 1}")
    )
    t0 = time.perf_counter()
    second = ("euler-maruyama", a.seed) if a.with_em else ("drifter-corrector", a.seed + 1)
    jobs = [
        (name, a.box, a.grid, a.ell, steps, seed, a.strength * KT / A, not a.no_rigid, a.cg_tolerance, start)
        for (name, seed), start in zip(
            (("drifter-corrector", a.seed), second), ("contact", "contact" if a.with_em else "corner")
        )
    ]
    if a.load:
        z = np.load(a.load, allow_pickle=True)
        runs = [tuple(x) for x in z["runs"]]
    else:
        # one core each (the scenes set solver.threads = 1)
        with ProcessPoolExecutor(max_workers=2, mp_context=get_context("spawn")) as ex:
            runs = list(ex.map(simulate, jobs))
        if a.save:
            np.savez(a.save, runs=np.array(runs, dtype=object))
    t_sim = time.perf_counter() - t0
    results = {}
    for name, r, wall, dt, grid in runs:  # the two DC seeds are pooled (blocks stay within a run)
        rr, w0, _, _ = results.get(name, ([], 0.0, None, None))
        results[name] = (rr + [r[a.burn :]], w0 + wall, dt, grid)

    edges = bin_edges(a.box)
    P_ref, dU, ref_rs, ref_w = reference_bins(a.box, a.strength * KT / A, edges)
    P_em1d = em_bias_1d(a.box, a.grid, edges, ref_rs, ref_w)
    dt = results["drifter-corrector"][2]
    out(
        f"# dt = {dt:.6g}; simulation wall time {t_sim:.0f} s; "
        + ", ".join(
            f"{k}: {len(v[0])} x {len(v[0][0])} steps, {v[1]:.0f} s of process time "
            f"({1e3 * v[1] / (len(v[0]) * len(v[0][0])):.2f} ms/step)"
            for k, v in results.items()
        )
        + f"; grid {results['drifter-corrector'][3]}"
    )
    U_show = barrier_potential(a.box, a.strength * KT / A, np.array([1.8, 1.9, 2.0, 2.1]))[0]
    out(
        f"# barrier potential: engine forces integrated vs closed form F_ref (R^2-S^2) q^5/(10 S): "
        f"max |dU| = {dU:.2e} kT; U(1.8, 1.9, 2.0, 2.1 a) = {np.round(U_show, 3).tolist()} kT"
    )
    out(
        f"# reference p(r) ∝ A(r) exp(-U/kT); first {a.burn} steps of each run left out; SE per bin: "
        f"the largest of the block estimates with 10, 20, {a.blocks} blocks per run"
    )
    far = a.box / math.sqrt(2)  # beyond it the sphere of radius r meets the cube's edges
    P_far = float(np.sum(P_ref[edges[:-1] >= far - 1e-9]))
    for (name, r, *_), job in zip(runs, jobs):
        x = r[a.burn :]
        B = len(x) // 10
        r_far = edges[edges >= far - 1e-9][0]
        tenths = np.round([np.mean(x[i * B : (i + 1) * B] > r_far) for i in range(10)], 3).tolist()
        out(
            f"# run {name} seed {job[5]} (start near the {job[-1]}): fraction of time with r > "
            f"{r_far:.2f} a = {np.mean(x > r_far):.4f} (reference {P_far:.4f}); per tenth of the run {tenths}"
        )
    ball = edges[1:] <= a.box / 2 + 1e-12
    for title, sel in (
        (f"inscribed ball r < L/2 = {a.box / 2:g} a: p ∝ r^2 exp(-U/kT), conditional on r < L/2", ball),
        ("whole cube (r up to L sqrt(3)/2), conditional on nothing", np.ones_like(ball)),
    ):
        out()
        out("## " + title)
        table(out, results, edges, P_ref, P_em1d, sel, a.blocks)
    if a.out:
        os.makedirs(os.path.dirname(a.out) or ".", exist_ok=True)
        with open(a.out, "w") as f:
            f.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
