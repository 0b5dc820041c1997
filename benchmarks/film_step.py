"""A film step against the bulk's, measured alternately in one process.

The paper's bulk scene at phi_v = 5 % (configs/paper/phi_5.toml, L = 115 um, full model)
against the film of configs/film/film.toml (the same squirmers and tracers, phi_v = 5 %,
Lx = Ly = 115 um) at the heights given: each step is a drifter-corrector step of the
full model; steps alternate between the scenes so that a shared machine's drift falls on
all of them. Medians of the repeats, and each film's ratio to the bulk.

    python benchmarks/film_step.py [--lz 15 60] [--repeats 7] [--threads 1]
    -> benchmarks/results/film_step.json
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

from squirmsim.simulation import Simulation

HERE = Path(__file__).resolve().parent.parent


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lz", type=float, nargs="+", default=[15.0, 60.0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("-o", default=str(HERE / "benchmarks" / "results" / "film_step.json"))
    a = ap.parse_args()
    common = [f"solver.threads={a.threads}"]
    sims = {"bulk": Simulation(str(HERE / "configs/paper/phi_5.toml"), overrides=common)}
    for lz in a.lz:
        sims[f"film_{lz:g}"] = Simulation(
            str(HERE / "configs/film/film.toml"), overrides=common + [f"domain.box=[115.0, 115.0, {lz}]"]
        )
    times = {k: [] for k in sims}
    for s in sims.values():  # plans, Numba, the first solve's one-time work
        s.step(2)
    for _ in range(a.repeats):
        for k, s in sims.items():
            t0 = time.perf_counter()
            s.step(1)
            times[k].append(time.perf_counter() - t0)
    med = {k: statistics.median(v) for k, v in times.items()}
    res = {
        "step_s": med,
        "over_bulk": {k: med[k] / med["bulk"] for k in med},
        "grids": {k: list(s.model.grid) for k, s in sims.items()},
        "particles": {k: int(s.model.N) for k, s in sims.items()},
        "threads": a.threads,
        "repeats": a.repeats,
        "command": "python benchmarks/film_step.py --lz "
        + " ".join(f"{x:g}" for x in a.lz)
        + f" --repeats {a.repeats} --threads {a.threads}",
    }
    Path(a.o).parent.mkdir(parents=True, exist_ok=True)
    Path(a.o).write_text(json.dumps(res, indent=1) + "\n")
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
