"""Time-step convergence of the paper's statistics at the half-box 2.2 % scene.

    nice -n 5 python benchmarks/dt_convergence.py [--dts 5e-4,1e-3,2e-3,4e-3] [--duration 2] \
        [--work runs/dt_convergence] > benchmarks/results/dt_convergence.txt

The scene is configs/paper/phi_2.2.toml at half the box edge (L = 57.5 um, 96^3, 8
squirmers, 157 tracers: docs/reproduction.md), the same seed (same initial state) for
every dt, frames every 0.02 s (a multiple of every dt). Each run is analysed by
`squirmsim analyze all --lags 0.12`; the table lists, per dt, the tracers' D_eff (MSD
fit), the power-law tail exponent (SE: jackknife) and the excess kurtosis of displacements at
Δt = 0.12 s, each with its standard error (tracer blocks / jackknife), the wall time and
simulated seconds per wall-clock hour. A dt is supported when its values agree with
dt = 5e-4 within their combined standard errors (|difference| < 2 SE).
"""

import argparse
import json
import math
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
HALF = ["domain.box=57.5", "domain.grid=96", "species.tracer.count=157"]


def run_one(dt, duration, work, threads, scene="phi_2.2", extra=()):
    out = work / f"dt_{dt:g}.h5"
    every = int(round(0.02 / dt))
    sets = HALF + [
        f"time.dt={dt!r}",
        f"time.duration={duration!r}",
        f"output.every={every}",
        "output.checkpoint_every=0",
        f"solver.threads={threads}",
        'solver.fft_planning="measure"',
        'solver.precision="single"',
        *extra,
    ]
    wall = None
    if not out.exists():
        cmd = [sys.executable, "-m", "squirmsim.cli", "run", str(ROOT / f"configs/paper/{scene}.toml"), "-o", str(out)]
        for s in sets:
            cmd += ["--set", s]
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
        wall = time.perf_counter() - t0
        (work / f"dt_{dt:g}.wall").write_text(f"{wall}\n")
    elif (work / f"dt_{dt:g}.wall").exists():
        wall = float((work / f"dt_{dt:g}.wall").read_text())
    ana = work / f"analysis_{dt:g}"
    if not (ana / "summary.json").exists():
        subprocess.run(
            [
                sys.executable,
                "-m",
                "squirmsim.cli",
                "analyze",
                "all",
                str(out),
                "--lags",
                "0.12",
                "--no-figures",
                "-o",
                str(ana),
            ],
            check=True,
            stdout=subprocess.DEVNULL,
        )
    return json.loads((ana / "summary.json").read_text()), ana, wall


def kurtosis_at(ana, lag):
    import csv

    with open(ana / "kurtosis.csv") as f:
        rows = [r for r in csv.DictReader(line for line in f if not line.startswith("#"))]
    best = min(rows, key=lambda r: abs(float(r["lag"]) - lag))
    return float(best["kurtosis"]), float(best["kurtosis_se"]), float(best["lag"])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--dts", default="5e-4,1e-3,2e-3,4e-3")
    ap.add_argument("--duration", type=float, default=2.0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--work", default="runs/dt_convergence")
    ap.add_argument("--scene", default="phi_2.2", help="a configs/paper stem, at half the box edge")
    ap.add_argument("--set", dest="sets", action="append", default=[], help="more overrides (e.g. the method)")
    a = ap.parse_args()
    work = Path(a.work)
    work.mkdir(parents=True, exist_ok=True)
    print(
        f"# nice -n 5 python benchmarks/dt_convergence.py --dts {a.dts} --duration {a.duration:g} --threads {a.threads}"
        f" --scene {a.scene}" + "".join(f" --set '{x}'" for x in a.sets)
    )
    print(f"# half-box {a.scene} (L = 57.5, 96^3, 157 tracers), seed 1, frames every 0.02 s")
    print(
        f"{'dt':>8} {'D_eff':>8} {'±SE':>7} {'tail_exp':>8} {'±SE':>6} {'kurt(0.12)':>10} {'±SE':>6} "
        f"{'wall_s':>7} {'sim_s/h':>8}"
    )
    rows = []
    for dt in (float(x) for x in a.dts.split(",")):
        try:
            summ, ana, wall = run_one(dt, a.duration, work, a.threads, a.scene, a.sets)
        except subprocess.CalledProcessError as e:
            print(f"{dt:8.1e} failed: {e}", flush=True)
            continue
        msd = summ["msd"]
        tl = summ["tails"]["lags"][0]["power_law"] or {}
        k, kse, _ = kurtosis_at(ana, 0.12)
        row = (
            dt,
            msd["d_eff"],
            msd.get("d_eff_se", math.nan),
            tl.get("exponent", math.nan),
            tl.get("se_jackknife", tl.get("se_fit", math.nan)),
            k,
            kse,
            wall,
        )
        rows.append(row)
        sph = 3600.0 * a.duration / wall if wall else math.nan
        print(
            f"{dt:8.1e} {row[1]:8.4f} {row[2]:7.4f} {row[3]:8.3f} {row[4]:6.3f} {k:10.3f} {kse:6.3f} "
            f"{(wall or math.nan):7.0f} {sph:8.2f}",
            flush=True,
        )
    ref = rows[0]
    print(f"# agreement with dt = {ref[0]:g} (|difference| / combined SE):")
    for r in rows[1:]:
        z = [abs(r[i] - ref[i]) / math.hypot(r[i + 1], ref[i + 1]) for i in (1, 3, 5)]
        print(f"#   dt = {r[0]:g}: D_eff {z[0]:.2f}, tail exponent {z[1]:.2f}, kurtosis {z[2]:.2f}")


if __name__ == "__main__":
    main()
