"""Step time and peak memory against the work: swimmers (box) and tracers, both methods.

    PYTHONPATH=. python benchmarks/cost_vs_work.py [--threads 2] [--steps 3] \
        [--only box|tracers] [--skip-fcm-above GiB] > benchmarks/results/cost_vs_work.txt

Two series from configs/paper/phi_2.2.toml, each point in its own process (so that its
peak resident memory is its own, ru_maxrss):

* box: L = 115, 230, 460 um at phi_v = 2.2 % and the paper's tracer density: 64 / 512 /
  4096 squirmers, 1255 / 10 040 / 80 320 tracers, the full model's grid 192 / 384 / 768
  per axis (the paper's spacing), the fast grid its own;
* tracers: L = 115 um with 1255 ... 125 500 tracers (above ~30 % by volume they sit on
  a lattice clear of the squirmers, as in fast_speed.py).

Each point: one step to compile and warm, then --steps drifter-corrector steps, their
median. The full model is skipped where `squirmsim validate`'s memory estimate exceeds
--skip-fcm-above (default 16 GiB of the machine's 24). A JSON line per point goes to
stdout after the table, and a log-log figure to benchmarks/results/cost_vs_work.png
(--plot FILE: from such a file, no runs).
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time

import numpy as np

SCENE = "configs/paper/phi_2.2.toml"
BOX = [(115.0, 192, 1255), (230.0, 384, 10040), (460.0, 768, 80320)]
TRACERS = [1255, 3970, 12550, 39700, 125500]


def point(method, box, grid, tracers, threads, steps):
    """Measure one configuration in this process: a dict."""
    sys.path.insert(0, "benchmarks")
    from fast_speed import lattice_tracers

    from squirmsim.scene import load_scene
    from squirmsim.simulation import Simulation

    over = [
        "output.path=/tmp/cost_vs_work.h5",
        f'solver.method="{method}"',
        f"domain.box={box}",
        f"domain.grid={grid}",
        f"species.tracer.count={tracers}",
    ]
    if tracers * 4 / 3 * np.pi * 1.1**3 > 0.3 * box**3:
        over.append(f'species.tracer.positions="{lattice_tracers(SCENE, tracers)}"')
    t0 = time.perf_counter()
    sim = Simulation(load_scene(SCENE, over), threads=threads)
    setup = time.perf_counter() - t0
    sim.step(1)
    ts = []
    for _ in range(steps):
        t0 = time.perf_counter()
        sim.step(1)
        ts.append(time.perf_counter() - t0)
    m = sim.model
    return {
        "method": method,
        "box": box,
        "grid": list(m.grid),
        "squirmers": int((m.swims | m.rigid).sum()),
        "tracers": tracers,
        "N": int(m.N),
        "step_s": float(np.median(ts)),
        "steps_s": [round(t, 4) for t in ts],
        "setup_s": round(setup, 1),
        "model_bytes": int(m.memory_bytes()),
        "peak_rss_bytes": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
        "threads": threads,
    }


def estimate_bytes(method, box, grid, tracers):
    from squirmsim.preflight import memory_needed
    from squirmsim.scene import load_scene

    over = [f'solver.method="{method}"', f"domain.box={box}", f"domain.grid={grid}", "species.tracer.count=1"]
    return memory_needed(load_scene(SCENE, over))[0]


def plot(rows, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, series, xkey, xlabel in (
        (axes[0], "box", "squirmers", "squirmers (phi_v = 2.2 %, L = 115, 230, 460 um)"),
        (axes[1], "tracers", "tracers", "tracers (L = 115 um, 64 squirmers)"),
    ):
        for method, mk in (("fast", "o-"), ("fcm", "s--")):
            r = sorted((x for x in rows if x["series"] == series and x["method"] == method), key=lambda x: x[xkey])
            if not r:
                continue
            xs = np.array([x[xkey] for x in r], float)
            ax.loglog(xs, [x["step_s"] for x in r], mk, label=f"{method} step (s)")
            ax.loglog(xs, [x["peak_rss_bytes"] / 2**30 for x in r], mk, alpha=0.4, label=f"{method} peak memory (GiB)")
        r = sorted((x for x in rows if x["series"] == series and x["method"] == "fast"), key=lambda x: x[xkey])
        if r:
            x0, t0 = r[0][xkey], r[0]["step_s"]
            xs = np.array([x[xkey] for x in r], float)
            ax.loglog(xs, t0 * xs / x0, ":", color="grey", label="linear from the first fast point")
        ax.set_xlabel(xlabel)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    axes[0].set_ylabel("step time (s) / peak memory (GiB)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--steps", type=int, default=3)
    ap.add_argument("--only", choices=("box", "tracers"))
    ap.add_argument("--skip-fcm-above", type=float, default=16.0, help="GiB")
    ap.add_argument("--figure", default="benchmarks/results/cost_vs_work.png")
    ap.add_argument("--plot", help="draw the figure from this output file's JSON lines")
    ap.add_argument("--point", help=argparse.SUPPRESS)  # internal: one measurement, JSON out
    a = ap.parse_args()
    if a.point:
        method, box, grid, tracers = a.point.split(",")
        print(json.dumps(point(method, float(box), int(grid), int(tracers), a.threads, a.steps)))
        return
    if a.plot:
        rows = [json.loads(x) for x in open(a.plot) if x.startswith("{")]
        plot(rows, a.figure)
        return
    todo = []
    if a.only in (None, "box"):
        todo += [("box", m, L, g, t) for L, g, t in BOX for m in ("fast", "fcm")]
    if a.only in (None, "tracers"):
        todo += [("tracers", m, 115.0, 192, t) for t in TRACERS for m in ("fast", "fcm")]
    load = open("/proc/loadavg").read().strip()
    print(f"# PYTHONPATH=. python {' '.join(sys.argv)}   ({time.strftime('%c')}, load {load})")
    head = ("series", "method", "box", "squirmers", "tracers", "grid", "step_s", "us/particle", "peak_GiB")
    print("# " + " ".join(f"{h:>{w}s}" for h, w in zip(head, (8, 6, 6, 9, 7, 5, 8, 11, 8))))
    rows = []
    for series, method, L, g, t in todo:
        if method == "fcm":
            est = estimate_bytes(method, L, g, t) / 2**30
            if est > a.skip_fcm_above:
                print(f"# {series:8s} {method:6s} {L:6.0f} skipped: the memory estimate is {est:.1f} GiB", flush=True)
                continue
        cmd = [sys.executable, __file__, "--point", f"{method},{L},{g},{t}"]
        cmd += ["--threads", str(a.threads), "--steps", str(a.steps)]
        out = subprocess.run(cmd, capture_output=True, text=True)
        if out.returncode != 0:
            print(f"# {series:8s} {method:6s} {L:6.0f} {t} failed: {out.stderr.strip().splitlines()[-1:]}", flush=True)
            continue
        r = json.loads(out.stdout.strip().splitlines()[-1])
        r["series"] = series
        rows.append(r)
        print(
            f"  {series:8s} {method:6s} {L:6.0f} {r['squirmers']:9d} {t:7d} {r['grid'][0]:5d} {r['step_s']:8.3f} "
            f"{1e6 * r['step_s'] / r['N']:11.1f} {r['peak_rss_bytes'] / 2**30:8.2f}",
            flush=True,
        )
    for r in rows:
        print(json.dumps(r))
    if rows:
        plot(rows, a.figure)


if __name__ == "__main__":
    main()
