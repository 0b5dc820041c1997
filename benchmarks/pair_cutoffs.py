"""The forced tracers' pair corrections with one cut-off per target class against one for all.

    PYTHONPATH=. python benchmarks/pair_cutoffs.py 12550 39700 > benchmarks/results/pair_cutoffs.txt

The paper box (L = 115 um) with 64 squirmers (a = 5) and N tracers (a = 1) at random,
a third of the tracers forced (normal forces, 0.1 pN): FastFCM's pair terms (fcm.fast_pairs)
with each target's own cut-off (tracers 12.3 um, squirmers 18.2 um at tolerance 2e-4)
against the largest for every target (the former rule), alternated 5 times in one
process, medians; and how far apart their velocities are (relative to the largest).
"""

import sys
import time

import numpy as np

from squirmsim.fcm.fast import FastFCM


def forced_scene(n_t, pair_cutoff=None):
    """(FastFCM placed, the small particles' forces, which are forced): 64 squirmers and
    n_t tracers at random in the paper box, a third of the tracers forced."""
    rng = np.random.default_rng(3)
    box = np.full(3, 115.0)
    radii = np.concatenate([np.full(64, 5.0), np.full(n_t, 1.0)])
    large = radii > 2
    Y = rng.uniform(0, 115.0, (radii.size, 3))
    e = FastFCM(box, 1e-3, radii, large, rigid=large, rotation=large, tolerance=2e-4, pair_cutoff=pair_cutoff)
    e.set_positions(Y)
    nf = n_t // 3
    Fs = np.zeros((n_t, 3))
    forced = np.zeros(n_t, bool)
    forced[rng.choice(n_t, nf, replace=False)] = True
    Fs[forced] = rng.normal(size=(nf, 3)) * 0.1
    return e, Fs, forced


def main():
    print(f"# PYTHONPATH=. python benchmarks/pair_cutoffs.py {' '.join(sys.argv[1:])}   ({time.strftime('%c')})")
    for n_t in map(int, sys.argv[1:] or ["12550"]):
        per, Fs, forced = forced_scene(n_t)
        one = forced_scene(n_t, pair_cutoff=per.pair_cutoff)[0]
        nf = int(forced.sum())
        out = {}
        for e in (per, one):
            out[id(e)] = e._pair_terms(Fs, forced)[0]
        ts = {"per target": [], "one for all": []}
        for _ in range(5):
            for name, e in (("per target", per), ("one for all", one)):
                t0 = time.perf_counter()
                e._pair_terms(Fs, forced)
                ts[name].append(time.perf_counter() - t0)
        dv = np.abs(out[id(per)] - out[id(one)]).max() / np.abs(out[id(one)]).max()
        med = {k: float(np.median(v)) for k, v in ts.items()}
        print(
            f"{n_t} tracers, {nf} forced: per target {med['per target']:.4f} s, one for all "
            f"{med['one for all']:.4f} s ({med['one for all'] / med['per target']:.2f}x); max |dV| / max |V| {dv:.2e}",
            flush=True,
        )


if __name__ == "__main__":
    main()
