"""The fast method's pair corrections on one step's forced sources: this tree's
fcm/fast_pairs.py against another revision's, with the cell search and the direct one.

    PYTHONPATH=. python benchmarks/pair_search.py configs/paper/phi_15.toml --rev ee15e24
    PYTHONPATH=. python benchmarks/pair_search.py configs/paper/phi_2.2.toml --rev ee15e24 \\
        --set species.tracer.count=12550

The arguments of the step's last pair_corrections call (after --steps steps) are kept and
replayed; whether both versions give the same bits is printed (and else how far apart,
relative to the largest value: a summation order moves ~1e-16), their times are medians of
--repeat (7) alternated calls. --tracers-on-lattice N: N tracers on a lattice clear of the
squirmers (benchmarks/fast_speed.py: too dense for random placement).
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from benchmarks.revisions import captured_call, module_at
from squirmsim.fcm import fast, fast_pairs

DIRECT, CELLS = 10**12, 0  # direct_search_pairs: always the direct search / always the cells


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scene")
    ap.add_argument("--rev", default="HEAD")
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--steps", type=int, default=3)
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--searches", default="cells,direct")
    ap.add_argument("--tracers-on-lattice", type=int, default=None)
    a = ap.parse_args()
    sets = list(a.set)
    if a.tracers_on_lattice:
        from benchmarks.fast_speed import lattice_tracers

        n = a.tracers_on_lattice
        sets += [f"species.tracer.count={n}", f'species.tracer.positions="{lattice_tracers(a.scene, n)}"']
    args = captured_call(fast, "pair_corrections", a.scene, sets, a.steps, "/tmp/pair_search.h5")
    print(f"# {a.scene} {' '.join(sets)}: {len(args[2])} forced sources, {args[0].shape[0]} particles")
    versions = {"this tree": fast_pairs, a.rev: module_at(a.rev, "squirmsim/fcm/fast_pairs.py")}

    def call(mod, dsp):
        V, M = np.zeros_like(args[12]), np.zeros_like(args[13])
        mod.pair_corrections(*args[:12], V, M, *args[14:], direct_search_pairs=dsp)
        return V, M

    for mod in versions.values():  # compiled before any timing: one source
        V, M = np.zeros_like(args[12]), np.zeros_like(args[13])
        few = (args[2][:1], args[3][:1], args[4][:1], args[5][:1])
        mod.pair_corrections(args[0], args[1], *few, *args[6:12], V, M, *args[14:], direct_search_pairs=0)
    searches = [(d, lab) for d, lab in ((CELLS, "cells"), (DIRECT, "direct")) if lab in a.searches.split(",")]
    times: dict = {}
    for dsp, label in searches:  # the first calls, timed too where there is one round
        out = []
        for name, mod in versions.items():
            t0 = time.perf_counter()
            out.append(call(mod, dsp))
            times.setdefault((name, label), []).append(time.perf_counter() - t0)
        (Vn, Mn), (Vo, Mo) = out
        same = np.array_equal(Vn, Vo) and np.array_equal(Mn, Mo)
        dV = np.abs(Vn - Vo).max() / max(np.abs(Vo).max(), 1e-300)
        dM = np.abs(Mn - Mo).max() / max(np.abs(Mo).max(), 1e-300)
        print(f"  {label}: the same bits {same} (largest difference, of the largest: V {dV:.1e}, M {dM:.1e})")
    if a.repeat > 1:
        times = {}
    for _ in range(a.repeat if a.repeat > 1 else 0):
        for name, mod in versions.items():
            for dsp, label in searches:
                t0 = time.perf_counter()
                call(mod, dsp)
                times.setdefault((name, label), []).append(time.perf_counter() - t0)
    for (name, label), ts in times.items():
        print(f"  {name:10s} {label:6s} {1e3 * float(np.median(ts)):7.2f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
