"""Error report (b), analysis: fcm vs fast statistics from benchmarks/fast_error_statistical.sh.

    PYTHONPATH=. python benchmarks/fast_error_compare.py runs/fast_stat [docs/fast_method]

For each scene and method, `squirmsim analyze all` pools the seeds (8 tracer blocks per
file: standard errors from the blocks of all seeds). Reported at Δt = 0.12 s: D_eff (MSD
fit), the tail exponent (power law beyond 3 std), the excess kurtosis, each fast - fcm
difference in units of the combined standard error sqrt(se_fast² + se_fcm²); the PDFs
are overlaid in <figdir>/pdfs_0p12.png. Writes the markdown table to stdout.
"""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np

LAG = 0.12


def analyse(files, out):
    if not (out / "summary.json").exists():
        subprocess.run(
            [
                sys.executable,
                "-m",
                "squirmsim.cli",
                "analyze",
                "all",
                *map(str, files),
                "--lags",
                f"{LAG:g}",
                "-o",
                str(out),
                "--no-figures",
            ],
            check=True,
        )
    return json.loads((out / "summary.json").read_text())


def complete(path):
    """A finished run: not open for writing, frames up to the scene's last step."""
    import tomli

    from squirmsim.io.h5md import open_trajectory

    try:
        with open_trajectory(path) as t:
            s = t.summary()
            steps = int(tomli.loads(t.scene_toml)["time"]["steps"])
    except (OSError, KeyError, ValueError):
        return False
    last = max((sp["last_step"] or -1) for sp in s["species"])
    return not s.get("open_for_write") and last >= steps


def read_csv(path):
    with open(path) as f:
        rows = [r for r in f if not r.startswith("#")]
    return list(csv.DictReader(rows))


def stats(d, out):
    m = d["msd"]
    res = {"D_eff": (m["d_eff"], m["d_eff_se"])}
    tl = [t for t in d.get("tails", {}).get("lags", []) if abs(t["lag"] - LAG) < 1e-6]
    pl = tl[0].get("power_law") if tl else None
    res["tail exponent"] = (pl["exponent"], pl["se_jackknife"]) if pl else (math.nan, math.nan)
    k = read_csv(out / "kurtosis.csv")
    row = min(k, key=lambda r: abs(float(r["lag"]) - LAG))
    res["kurtosis"] = (float(row["kurtosis"]), float(row["kurtosis_se"]))
    return res


def main():
    root = Path(sys.argv[1])
    figdir = Path(sys.argv[2]) if len(sys.argv) > 2 else Path("docs/fast_method")
    figdir.mkdir(parents=True, exist_ok=True)
    table = [
        "| scene | quantity (Δt = 0.12 s) | fcm | fast | fast − fcm | in combined SE |",
        "|---|---|---|---|---|---|",
    ]
    pdfs = {}
    for scene in ("phi_2.2", "phi_10"):
        got = {}
        for method in ("fcm", "fast"):
            files = sorted(root.glob(f"{scene}_{method}_s*.h5"))
            files = [f for f in files if complete(f)]
            if not files:
                continue
            out = root / "analysis" / f"{scene}_{method}"
            d = analyse(files, out)
            got[method] = (stats(d, out), len(files))
            pdf = out / (f"pdf_lag_{LAG:g}".replace(".", "p") + ".csv")
            pdfs[(scene, method)] = read_csv(pdf) if pdf.exists() else None
        if len(got) < 2:
            continue
        (a, na), (b, nb) = got["fcm"], got["fast"]
        for q in a:
            (va, sa), (vb, sb) = a[q], b[q]
            z = (vb - va) / math.hypot(sa, sb) if math.hypot(sa, sb) > 0 else math.nan
            table.append(
                f"| {scene} ({na} + {nb} seeds) | {q} | {va:.4g} ± {sa:.2g} | {vb:.4g} ± {sb:.2g} | "
                f"{vb - va:+.3g} | {z:+.2f} |"
            )
    print("\n".join(table))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenes = [s for s in ("phi_2.2", "phi_10") if any(k[0] == s for k in pdfs)]
    fig, axes = plt.subplots(1, len(scenes), figsize=(5.5 * len(scenes), 4.2), squeeze=False)
    for ax, scene in zip(axes[0], scenes):
        for method, style in (
            ("fcm", {"color": "k", "marker": "o", "ms": 3, "lw": 0}),
            ("fast", {"color": "C3", "lw": 1.5}),
        ):
            rows = pdfs.get((scene, method))
            if not rows:
                continue
            x = np.array([float(r["x"]) for r in rows])
            p = np.array([float(r["density"]) for r in rows])
            e = np.array([float(r["density_err"]) for r in rows])
            keep = p > 0
            if method == "fcm":
                ax.errorbar(x[keep], p[keep], yerr=e[keep], label=method, **style, elinewidth=0.6)
            else:
                ax.plot(x[keep], p[keep], label=method, **style)
        ax.set_yscale("log")
        ax.set_xlabel("Δx (µm), Δt = 0.12 s")
        ax.set_ylabel("P(Δx)")
        ax.set_title(f"{scene}, half box: fcm vs fast")
        ax.legend()
    fig.tight_layout()
    fig.savefig(figdir / "pdfs_0p12.png", dpi=120)


if __name__ == "__main__":
    main()
