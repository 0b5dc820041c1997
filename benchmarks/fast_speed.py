"""Fast method against the full model on a paper scene: agreement and step time, one run.

    PYTHONPATH=. python benchmarks/fast_speed.py configs/paper/phi_2.2.toml [--tracers N] [--repeat R] [--warm W]

Both models are built from the same scene (solver.method = fcm | fast), 2 threads.
Agreement: deterministic velocities (kT = 0 solve, no random flow) at the scene's
initial state with every tenth tracer moved into barrier contact with a squirmer, so
forced tracers, contacts and rigid squirmers are all exercised. Timing: each
model's drifter-corrector steps and the floor the issue states (9 float64 FFTW_MEASURE
r2c transforms of the paper grid) are timed alternately in this process, so that a load
change on a shared machine moves both; the ratio reported is the median of the per-round
ratios (step / the floor measured next to it), with the medians of each.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import pyfftw

from squirmsim.run import initial_state
from squirmsim.scene import load_scene
from squirmsim.simulation import Simulation


def median_time(fn, repeat):
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts)), ts


def fft_floor(grid, threads):
    """A callable running the floor: 9 float64 r2c transforms of `grid` (planned, warmed)."""
    a = pyfftw.empty_aligned(grid, dtype="float64")
    b = pyfftw.empty_aligned(grid[:2] + (grid[2] // 2 + 1,), dtype="complex128")
    plan = pyfftw.FFTW(a, b, axes=(0, 1, 2), threads=threads, flags=("FFTW_MEASURE",))
    a[...] = np.random.default_rng(0).normal(size=grid)

    def nine():
        for _ in range(9):
            plan()

    nine()
    return nine


CONTACTS_MAX = 2000  # each placement checks every particle: O(N) each, so capped (125 500 tracers)


def contact_state(scene, model, Y):
    """Every tenth tracer (at most CONTACTS_MAX) put at 1.05 (a_s + a_t) from a squirmer:
    barrier forces on."""
    Y = Y.copy()
    sq = [s for s in scene.species if s.swims or s.rigid]
    tr = [s for s in scene.species if not (s.swims or s.rigid)]
    if not sq or not tr:
        return Y
    isq = np.arange(model.slices[sq[0].name].start, model.slices[sq[0].name].stop)
    itr = np.arange(model.slices[tr[0].name].start, model.slices[tr[0].name].stop)
    rng = np.random.default_rng(5)
    box = model.box
    for k, i in enumerate(itr[::10][:CONTACTS_MAX]):
        j = isq[k % isq.size]
        for _ in range(100):
            d = rng.normal(size=3)
            y = Y[j] + 1.05 * (sq[0].radius + tr[0].radius) * d / np.linalg.norm(d)
            x = Y - y
            x -= box * np.round(x / box)
            r = np.linalg.norm(x, axis=1) / (model.radii + tr[0].radius)
            r[[i, j]] = np.inf
            if r.min() > 1.0:
                Y[i] = y
                break
    return Y


def lattice_tracers(scene_path, n, path="/tmp/fast_speed_tracers.npy"):
    """n tracer centres on the coarsest cubic lattice of the box that has n points clear of
    the scene's squirmers (placed from its seed) by the barrier's range, a random subset of
    them (seed 0); saved as .npy for species.tracer.positions."""
    sc = load_scene(scene_path, ["species.tracer.count=1"])
    box = np.asarray(sc.domain.box, float)
    big = [s for s in sc.species if s.swims or s.rigid]
    X = np.concatenate([s.positions for s in big])
    reach = np.concatenate([np.full(s.count, 1.1 * (s.radius + 1.0)) for s in big])
    m = int(np.ceil(n ** (1 / 3)))
    while True:
        g = (np.arange(m) + 0.5) / m
        pts = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3) * box
        ok = np.ones(len(pts), bool)
        for x, r in zip(X, reach):
            d = pts - x
            d -= box * np.round(d / box)
            ok &= (d * d).sum(axis=1) > r * r
        if ok.sum() >= n:
            break
        m += 1
    pick = np.random.default_rng(0).choice(np.flatnonzero(ok), n, replace=False)
    np.save(path, pts[pick])
    return path


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("scene")
    ap.add_argument("--tracers", type=int, default=None, help="override the tracer count")
    ap.add_argument("--repeat", type=int, default=5)
    # untimed steps first: one compiles; more fill the rigidity warm start's history
    # (fcm.predictor.NOISY_HISTORY points), which the scene's later steps have
    ap.add_argument("--warm", type=int, default=1)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--skip-fcm", action="store_true", help="no full model (too large a box)")
    a = ap.parse_args()
    over = ["output.path=/tmp/fast_speed.h5"]
    if a.tracers:
        over.append(f"species.tracer.count={a.tracers}")
        if a.tracers * 4 / 3 * np.pi * 1.1**3 > 0.3 * np.prod(load_scene(a.scene).domain.box):
            # too dense for random placement (125 500 tracers of 1 um in the paper's box are 37 %
            # by volume): a lattice clear of the squirmers instead
            over.append(f'species.tracer.positions="{lattice_tracers(a.scene, a.tracers)}"')
    scenes = {m: load_scene(a.scene, over + [f'solver.method="{m}"']) for m in ("fcm", "fast")}
    # the floor is timed with FFTW_MEASURE plans: the fast engine with the same planning too
    # (the scenes' default "estimate" is the bit-reproducible choice)
    scenes["fast-measure"] = load_scene(a.scene, over + ['solver.method="fast"', 'solver.fft_planning="measure"'])
    sims = {m: Simulation(s, threads=a.threads) for m, s in scenes.items() if not (a.skip_fcm and m == "fcm")}
    models = {m: sim.model for m, sim in sims.items()}
    fast = models["fast"]
    e = fast.engine
    print(f"scene {a.scene}  N = {fast.N}  threads {fast.threads}")
    print(f"fast grid {e.grid}  Sigma {e.Sigma:.4g}  tau {e.tau:.4g}  pair cut-off {e.pair_cutoff:.4g}")
    Y, p = initial_state(scenes["fast"], fast)
    # tracers on a dense lattice have no room to be moved into contact: agreement at the start
    Yc = Y if a.tracers and "species.tracer.positions" in " ".join(over) else contact_state(scenes["fast"], fast, Y)
    t = 0.0
    Vf, Wf = fast.velocities(Yc, p, t)
    if "fcm" in models:
        full = models["fcm"]
        print(f"fcm grid {full.grid}")
        Vr, Wr = full.velocities(Yc, p, t)
        scale = np.abs(Vr).max()
        err = np.abs(Vf - Vr).max(axis=1) / scale
        large = fast.rigid | fast.swims
        print(
            f"deterministic velocities, fast vs fcm, max|dV|/max|V|: large {err[large].max():.3e}  "
            f"small {err[~large].max():.3e}  (tolerance {scenes['fast'].solver.tolerance:g})"
        )
        werr = np.abs(Wf - Wr)[fast.swims].max() / max(np.abs(Wr[fast.swims]).max(), 1e-300)
        print(f"swimmer rotation, max|dW|/max|W|: {werr:.3e}")
    grid = tuple(scenes["fcm"].domain.grid or (192,) * 3)
    nine = fft_floor(grid, a.threads)
    for sim in sims.values():
        sim.set_state(0, Y, p)
        sim.step(a.warm)  # compile / warm
    # rounds: the floor, then one step of each model (the full model every other round)
    floor, steps = [], {m: [] for m in sims}
    ratios = {m: [] for m in sims}
    for r in range(a.repeat):
        floor.append(median_time(nine, 1)[0])
        for m, sim in sims.items():
            if m == "fcm" and r % 2:
                continue
            t = median_time(lambda sim=sim: sim.step(1), 1)[0]
            steps[m].append(t)
            ratios[m].append(t / floor[-1])
    nfft = float(np.median(floor))
    print(f"9 x r2c FFTW_MEASURE {grid}: median {nfft:.4f} s  runs {[round(x, 4) for x in floor]}")
    res = {}
    for m in sims:
        res[m] = float(np.median(steps[m]))
        print(f"{m:12s} step (drifter-corrector): median {res[m]:.4f} s  runs {[round(x, 4) for x in steps[m]]}")
    for m in ("fast", "fast-measure"):
        print(f"{m} step / 9 FFTs: {float(np.median(ratios[m])):.3f} (median of per-round ratios)")
        if "fcm" in res:
            print(f"fcm step / {m} step: {res['fcm'] / res[m]:.1f}")
    tm = dict(e.timers)
    print("fast timers (s, cumulative):", {k: round(v, 3) for k, v in tm.items()})


if __name__ == "__main__":
    main()
