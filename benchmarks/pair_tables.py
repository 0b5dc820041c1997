"""The forced tracers' pair corrections from the radial tables against the closed form.

    PYTHONPATH=. python benchmarks/pair_tables.py 12550 39700 > benchmarks/results/pair_tables.txt

benchmarks/pair_cutoffs.py's scene (the paper box, 64 squirmers, N tracers at random, a
third of them forced): fcm.fast_pairs.pair_corrections with each target's own cut-off,
the velocities from the tables (tabulated=True, the default) against the closed form at
every pair, alternated 5 times in one process, medians; and how far apart their
velocities are (relative to the largest).
"""

import sys
import time

import numpy as np

from benchmarks.pair_cutoffs import forced_scene
from squirmsim.fcm.fast_pairs import pair_corrections


def _corrections(e, Fs, forced, tabulated):
    V, M = np.zeros((e.N, 3)), np.zeros((e.N, 3, 3))
    q = np.flatnonzero(forced)
    src = e.isml[q]
    pair_corrections(
        e.positions, e.box, src, np.ascontiguousarray(Fs[q]), e.sigD[src], e.csmall[q], e.Sigma**2,
        e.sigD, e.sigT, e.needM, e.pair_cutoffs, e.eta, V, M, tabulated=tabulated,
    )  # fmt: skip
    return V


def main():
    print(f"# PYTHONPATH=. python benchmarks/pair_tables.py {' '.join(sys.argv[1:])}   ({time.strftime('%c')})")
    for n_t in map(int, sys.argv[1:] or ["12550"]):
        e, Fs, forced = forced_scene(n_t)
        out = {t: _corrections(e, Fs, forced, t) for t in (True, False)}
        ts = {True: [], False: []}
        for _ in range(5):
            for t in (True, False):
                t0 = time.perf_counter()
                _corrections(e, Fs, forced, t)
                ts[t].append(time.perf_counter() - t0)
        dv = np.abs(out[True] - out[False]).max() / np.abs(out[False]).max()
        tab, closed = float(np.median(ts[True])), float(np.median(ts[False]))
        print(
            f"{n_t} tracers, {int(forced.sum())} forced: tables {tab:.4f} s, closed form {closed:.4f} s "
            f"({closed / tab:.2f}x); max |dV| / max |V| {dv:.2e}",
            flush=True,
        )


if __name__ == "__main__":
    main()
