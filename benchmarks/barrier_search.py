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
import importlib.util
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from squirmsim.fcm import neighbours
from squirmsim.physics import steric
from squirmsim.scene import load_scene
from squirmsim.simulation import Simulation


def _module_at(rev: str):
    """fcm/neighbours.py of git revision rev, importable beside this tree's."""
    text = subprocess.run(
        ["git", "show", f"{rev}:squirmsim/fcm/neighbours.py"], capture_output=True, text=True, check=True
    ).stdout
    text = text.replace("from .periodic import", "from squirmsim.fcm.periodic import")
    path = Path(tempfile.mkdtemp()) / "neighbours_rev.py"
    path.write_text(text)
    spec = importlib.util.spec_from_file_location("neighbours_rev", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _captured_search(scene_path, sets, steps):
    seen = {}
    real = steric.pairs_within_radii

    def spy(*a, **k):
        seen["args"] = a
        return real(*a, **k)

    steric.pairs_within_radii = spy
    sc = load_scene(scene_path, ["output.path=/tmp/barrier_search.h5", 'solver.method="fast"', *sets])
    Simulation(sc, threads=2).step(steps)
    steric.pairs_within_radii = real
    return seen["args"]


def _captured_advance(scene_path, sets, steps):
    seen = {}
    real = steric.ContactSubsteps.advance

    def spy(self, *a):
        seen["call"] = (self, a)
        return real(self, *a)

    steric.ContactSubsteps.advance = spy
    sc = load_scene(scene_path, ["output.path=/tmp/barrier_search.h5", 'solver.method="fast"', *sets])
    Simulation(sc, threads=2).step(steps)
    steric.ContactSubsteps.advance = real
    return seen["call"]


def advance_ab(scene_path, sets, steps, repeat) -> int:
    cs, args = _captured_advance(scene_path, sets, steps)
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
    args = _captured_search(a.scene, sets, a.steps)
    Y, radii, margin = args[0], args[2], args[4] if len(args) > 4 else 0.0
    versions = {"this tree": neighbours, a.rev: _module_at(a.rev)}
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
