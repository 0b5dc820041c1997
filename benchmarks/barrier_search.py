"""The barrier's pair search (fcm.neighbours.pairs_within_radii) on one step's positions:
this tree's against another revision's, the same arguments replayed; with --advance, the
contact sub-steps (steric.ContactSubsteps.advance) with the big clusters sub-stepped in
parallel against every cluster on one thread.

    PYTHONPATH=. python benchmarks/barrier_search.py configs/paper/phi_2.2.toml --rev 590aeea \\
        --set species.tracer.count=12550

The arguments of the step's last search (the contact sub-steps' candidates, after --steps
steps) are kept and replayed; whether both versions list the same arrays is printed, and
the medians of --repeat (7) alternated rounds of 10 calls, 2 threads, with the median of
the rounds' ratios. --tracers-on-lattice N: N tracers on a lattice clear of the squirmers
(benchmarks/fast_speed.py: too dense for random placement).

    PYTHONPATH=. python benchmarks/barrier_search.py configs/paper/phi_2.2.toml --advance \
        --tracers-on-lattice 125500 --steps 1 --repeat 3
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from benchmarks.revisions import captured_call, module_at
from squirmsim.fcm import neighbours
from squirmsim.physics import steric


def advance_ab(scene_path, sets, steps, repeat) -> int:
    cs, *args = captured_call(steric.ContactSubsteps, "advance", scene_path, sets, steps, "/tmp/barrier_search.h5")
    ways = {"big clusters in parallel": steric.BIG_CLUSTER_PAIRS, "every cluster on one thread": 2**62}
    outs, times = {}, {k: [] for k in ways}
    for k, big in ways.items():
        cs.big_cluster_pairs = big
        outs[k] = cs.advance(*args)[0]
    for _ in range(repeat):
        for k, big in ways.items():
            cs.big_cluster_pairs = big
            t0 = time.perf_counter()
            cs.advance(*args)
            times[k].append(time.perf_counter() - t0)
    same = np.array_equal(*outs.values())
    print(f"# {scene_path} {' '.join(sets)}: {args[0].shape[0]} particles, {cs.substeps} sub-steps; same bits: {same}")
    for k, ts in times.items():
        print(f"{k:28s} median {np.median(ts):.3f} s an advance  rounds {[round(t, 3) for t in ts]}")
    a, b = (np.array(t) for t in times.values())
    print(f"parallel / one thread each: {np.median(a / b):.2f} (median of the rounds' ratios), 2 threads")
    return 0 if same else 1


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scene")
    ap.add_argument("--rev", default="HEAD")
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--tracers-on-lattice", type=int, default=None)
    ap.add_argument("--advance", action="store_true", help="time the contact sub-steps instead")
    a = ap.parse_args()
    sets = list(a.set)
    if a.tracers_on_lattice:
        from benchmarks.fast_speed import lattice_tracers

        n = a.tracers_on_lattice
        sets += [f"species.tracer.count={n}", f'species.tracer.positions="{lattice_tracers(a.scene, n)}"']
    if a.advance:
        return advance_ab(a.scene, sets, a.steps, a.repeat)
    args = captured_call(steric, "pairs_within_radii", a.scene, sets, a.steps, "/tmp/barrier_search.h5")
    Y, radii, margin = args[0], args[2], args[4] if len(args) > 4 else 0.0
    versions = {"this tree": neighbours, a.rev: module_at(a.rev, "squirmsim/fcm/neighbours.py")}
    out = {k: m.pairs_within_radii(*args) for k, m in versions.items()}
    (I0, J0), (I1, J1) = out.values()
    same = np.array_equal(I0, I1) and np.array_equal(J0, J1)
    print(f"# {a.scene} {' '.join(sets)}: {Y.shape[0]} particles, margin {margin:.3g}, {I0.size} pairs")
    print(f"same arrays: {same}")
    times = {k: [] for k in versions}
    for _ in range(a.repeat):
        for k, m in versions.items():
            ts = []
            for _ in range(10):
                t0 = time.perf_counter()
                m.pairs_within_radii(*args)
                ts.append(time.perf_counter() - t0)
            times[k].append(1e3 * float(np.median(ts)))
    for k, ts in times.items():
        print(f"{k:10s} median {np.median(ts):.2f} ms a search  rounds {[round(t, 2) for t in ts]}")
    ratio = np.median(np.array(times["this tree"]) / np.array(times[a.rev]))
    kinds = sorted(set(np.round(radii, 6).tolist()))
    print(f"this tree / {a.rev}: {ratio:.2f} (median of the rounds' ratios); radii {kinds}")
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
