"""The film study's numbers (docs/film.md, issue 23): D_eff/D0 against concentration per
film height, its power law, and the in-plane PDFs' kurtosis.

    python configs/film/film_report.py runs/film docs/film

RUNS holds configs/film/film.sh's `squirmsim sweep` folders (film_<Lz>, passive_<Lz>);
only runs whose sweep.json status is "done" count, so the report can be made while the
study goes on. Everything is in the film's plane (x, y pooled: analysis.pool.SeedPool's
axes), after a 0.5 s burn-in; errors across the seeds (one seed: 8 tracer blocks, too
small). D0 of each film is kT <mu_par> of its own box (benchmarks/film_d0.py: the
passive runs sit 0.2-1.7 % below it, within the barrier's collisions); D_eff is the Langevin fit to
0.875 s, as in the bulk report, and <dx^2>/(2 dt) at fixed lags beside it. The power law
D_eff - D0 = A phi^n is a weighted fit of the logs, its error scaled by sqrt(chi^2/dof)
where that exceeds 1; with chi^2/dof >> 1 it is not a power law, and the local exponents
between neighbouring concentrations say how it bends.

Beside the films: the full model's spot checks (fcm_<Lz> folders, one seed) against the
fast method's runs of the same film and concentration, and, given the bulk study's
paper_size.json (--bulk), D_eff/D0 against film height at each concentration with the
bulk's beside it (its D0 the tracers alone in the periodic box, scene phi_0).

Writes DOCS/film_tables.md, DOCS/film.json and DOCS/msd_films.png (the in-plane MSD over
2Δt against the lag, a panel per film height).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from squirmsim.analysis.concentration import group_runs, read_sweep_dir
from squirmsim.analysis.diffusion import fit_msd
from squirmsim.analysis.kurtosis import kurtosis_vs_lag
from squirmsim.analysis.msd import scene_msd
from squirmsim.analysis.pool import SeedPool
from squirmsim.analysis.read import AnalysisError, TrajectoryFile
from squirmsim.analysis.transport import d_of_lag

SKIP = 0.5
FIT_MAX_LAG = 0.875
LAGS = (0.12, 0.3, 1.0, 2.0)
KURTOSIS_LAGS = (0.12, 0.5, 1.75)
D_UNBOUNDED = 0.34  # configs/film: kT matched to this unbounded D0 (um^2/s)
KURTULDU_EXPONENT = 1.5


def film_d0(box) -> float:
    """kT <mu_par> of the film (benchmarks/film_d0.py's band average, 12 Gauss nodes)."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
    from benchmarks.film_d0 import band_mean

    return D_UNBOUNDED * band_mean(float(box[0]), float(box[2]), 12)


def _pm(v, e, fmt=".3g"):
    return f"{v:{fmt}} ± {e:{fmt}}" if e is not None and math.isfinite(e) else f"{v:{fmt}}"


def analyse(files) -> dict:
    with SeedPool(files, "tracer", skip=SKIP, seed_errors=len(files) >= 2) as p:
        msd = scene_msd(p)
        fit = fit_msd(msd, FIT_MAX_LAG)
        t, d, se = d_of_lag(msd)
        ks = p.frame_lags([x for x in KURTOSIS_LAGS if x / p.frame_dt <= p.min_frames - 1])
        k = kurtosis_vs_lag(p, ks)
    with TrajectoryFile(files[0]) as tr:
        box = tr.info("tracer").box
        squirmers = sum(tr.info(s).count for s in tr.species if s != "tracer")
    # the curve at ~30 log-spaced lags, for the figure
    keep = np.unique(np.geomspace(1, len(d) - 1, 30).astype(int)) if len(d) > 1 else np.array([], int)
    curve = {"t": t[keep].tolist(), "d": d[keep].tolist(), "err": se[keep].tolist()}
    at = {}
    for lag in LAGS:
        i = int(round(lag / (t[1] - t[0])))
        if i < len(d):
            at[f"{lag:g}"] = {"value": float(d[i]), "err": float(se[i])}
    return {
        "box": [float(x) for x in box],
        "squirmers": int(squirmers),
        "seeds": len(files),
        "d_eff": float(fit.d_eff),
        "d_eff_err": float(fit.d_eff_se),
        "tau": float(fit.tau),
        "msd_over_2dt": at,
        "msd_curve": curve,
        "kurtosis": {
            f"{lag:.3g}": {"value": float(v), "err": float(e)} for lag, v, e in zip(k.lags, k.kurtosis, k.kurtosis_se)
        },
    }


def power_law(phis, values, errs, d0) -> dict | None:
    """D - D0 = A phi^n: weighted least squares of the logs; local exponents beside it."""
    phis, values, errs = (np.asarray(x, float) for x in (phis, values, errs))
    y, sy, x = np.log(values - d0), errs / (values - d0), np.log(phis)
    out = {
        "local": [
            {
                "from": float(phis[i]),
                "to": float(phis[i + 1]),
                "n": float((y[i + 1] - y[i]) / (x[i + 1] - x[i])),
                "err": float(math.hypot(sy[i], sy[i + 1]) / (x[i + 1] - x[i])),
            }
            for i in range(len(x) - 1)
        ]
    }
    if len(x) < 3:
        return out
    A = np.column_stack([np.ones_like(x), x])
    W = np.diag(1.0 / sy**2)
    cov = np.linalg.inv(A.T @ W @ A)
    b = cov @ A.T @ W @ y
    chi2 = float(((y - A @ b) ** 2 / sy**2).sum() / (len(x) - 2))
    out.update({"n": float(b[1]), "n_err": float(math.sqrt(cov[1, 1] * max(1.0, chi2))), "chi2_dof": chi2})
    return out


def collect(root: Path) -> dict:
    films = {}
    for folder in sorted(root.glob("film_*")):
        try:
            _, runs = read_sweep_dir(folder)
        except AnalysisError:
            continue
        groups, _ = group_runs(runs)
        rows = []
        for values, files, _seeds in groups:
            phi = float(values.get("species.squirmer.volume_fraction", math.nan))
            print(f"{folder.name} phi_v = {phi:g}: {len(files)} run(s)", file=sys.stderr)
            rows.append({"phi_v": phi, **analyse(files)})
        if not rows:
            continue
        rows.sort(key=lambda r: r["phi_v"])
        d0 = film_d0(rows[0]["box"])
        for r in rows:
            r["d_eff_over_d0"] = r["d_eff"] / d0
            r["area_fraction"] = r["phi_v"] * 3.0 * r["box"][2] / (4.0 * 5.0)
        fit = power_law([r["phi_v"] for r in rows], [r["d_eff"] for r in rows], [r["d_eff_err"] for r in rows], d0)
        films[folder.name] = {"d0": d0, "rows": rows, "power_law": fit}
    return films


def _phi_v(files) -> float:
    """The squirmers' volume fraction of a run, from its file (spot checks vary nothing)."""
    with TrajectoryFile(files[0]) as tr:
        box = tr.info("tracer").box
        vol = sum(tr.info(s).count * 4.0 / 3.0 * math.pi * tr.info(s).radius ** 3 for s in tr.species if s != "tracer")
    return vol / float(np.prod(box))


def _same(a, b, rel=0.05) -> bool:
    return abs(a - b) <= rel * max(abs(a), abs(b))


def spot_checks(root: Path, films: dict) -> list:
    """Each fcm_<Lz> run against the fast runs of its film and concentration: D_eff of each
    (one seed: tracer-block errors) and the fast seeds' mean, the difference in units of one
    seed's scatter about that mean (the fast seeds' SD, times sqrt(1 + 1/n) for the mean's
    own error)."""
    out = []
    for folder in sorted(root.glob("fcm_*")):
        try:
            _, runs = read_sweep_dir(folder)
        except AnalysisError:
            continue
        film = films.get("film_" + folder.name[len("fcm_") :])
        for _values, files, seeds in group_runs(runs)[0]:
            phi = _phi_v(files)
            row = next((r for r in film["rows"] if _same(r["phi_v"], phi)), None) if film else None
            for f, seed in zip(files, seeds):
                fcm = analyse([f])
                check = {"folder": folder.name, "phi_v": phi, "seed": seed, "fcm": fcm}
                if row is not None:
                    sd = row["d_eff_err"] * math.sqrt(row["seeds"])
                    check["fast_mean"] = {"d_eff": row["d_eff"], "d_eff_err": row["d_eff_err"], "seeds": row["seeds"]}
                    check["z"] = (fcm["d_eff"] - row["d_eff"]) / (sd * math.sqrt(1.0 + 1.0 / row["seeds"]))
                out.append(check)
    return out


def towards_bulk(films: dict, bulk: dict) -> list:
    """Per concentration of the bulk study's fast scenes phi_<x>: D_eff/D0 in each film
    (its own D0) and in the bulk (D0 from scene phi_0, the tracers alone)."""
    scenes = bulk["scenes"]
    d0 = next(s["D_eff"] for s in scenes if s["scene"] == "phi_0")
    rows = []
    for s in sorted(scenes, key=lambda s: s["phi_v"]):
        if s["method"] != "fast" or not s["scene"].startswith("phi_"):
            continue
        row = {"phi_v": s["phi_v"], "bulk": s["D_eff"] / d0, "bulk_err": s["D_eff_err"] / d0, "films": {}}
        for f in films.values():
            r = next((r for r in f["rows"] if _same(r["phi_v"], s["phi_v"])), None)
            if r is not None:
                row["films"][f"{r['box'][2]:g}"] = {"value": r["d_eff_over_d0"], "err": r["d_eff_err"] / f["d0"]}
        if row["films"]:
            rows.append(row)
    return rows


def _bulk_table(rows) -> list:
    heights = sorted({h for r in rows for h in r["films"]}, key=float)
    out = [
        "## Towards the bulk: D_eff/D0 against film height",
        "",
        "| φ_v | " + " | ".join(f"Lz = {h} µm" for h in heights) + " | bulk (L = 115 µm) |",
        "|---|" + "---|" * (len(heights) + 1),
    ]
    for r in rows:
        cells = [_pm(r["films"][h]["value"], r["films"][h]["err"]) if h in r["films"] else "–" for h in heights]
        out.append(f"| {100 * r['phi_v']:.2g} % | " + " | ".join(cells) + f" | {_pm(r['bulk'], r['bulk_err'])} |")
    return out + [""]


def _spot_table(checks) -> list:
    out = [
        "## The full model's spot checks (one seed, tracer-block errors)",
        "",
        "| film, φ_v, seed | D_eff fcm | D_eff fast, mean of seeds | (fcm − fast mean) / one seed's SD |",
        "|---|---|---|---|",
    ]
    for c in checks:
        fast = c.get("fast_mean")
        mean = f"{_pm(fast['d_eff'], fast['d_eff_err'])} ({fast['seeds']})" if fast else "–"
        z = f"{c['z']:+.2f}" if "z" in c else "–"
        out.append(
            f"| {c['folder']}, {100 * c['phi_v']:.2g} %, {c['seed']} | {_pm(c['fcm']['d_eff'], c['fcm']['d_eff_err'])} "
            f"| {mean} | {z} |"
        )
    return out + [""]


def tables(films: dict, checks=(), bulk_rows=()) -> str:
    out = ["# Film study: tables", "", "Made by `python configs/film/film_report.py RUNS DOCS`.", ""]
    for name, f in films.items():
        box = f["rows"][0]["box"]
        out += [f"## {name}: {box[0]:g} × {box[1]:g} × {box[2]:g} µm, D0 = kT ⟨μ∥⟩ = {f['d0']:.4f} µm²/s", ""]
        head = (
            "| φ_v (area fraction) | squirmers | seeds | D_eff (fit), τ | D_eff/D0 | "
            + " | ".join(f"⟨Δx²⟩/(2Δt) at {x:g} s" for x in LAGS)
            + " | κ at "
            + " / ".join(f"{x:g}" for x in KURTOSIS_LAGS)
            + " s |"
        )
        out += [
            head,
            "|" + "---|" * (6 + len(LAGS)),
        ]
        for r in f["rows"]:
            lags = " | ".join(
                _pm(r["msd_over_2dt"][f"{x:g}"]["value"], r["msd_over_2dt"][f"{x:g}"]["err"])
                if f"{x:g}" in r["msd_over_2dt"]
                else "–"
                for x in LAGS
            )
            kurt = " / ".join(_pm(v["value"], v["err"], ".2g") for v in r["kurtosis"].values())
            out.append(
                f"| {100 * r['phi_v']:g} % ({100 * r['area_fraction']:.3g} %) | {r['squirmers']} | {r['seeds']} | "
                f"{_pm(r['d_eff'], r['d_eff_err'])}, {r['tau']:.2g} s | {r['d_eff_over_d0']:.3g} | {lags} | {kurt} |"
            )
        pl = f["power_law"]
        local = "; ".join(f"{x['from']:g} → {x['to']:g}: {x['n']:.2f} ± {x['err']:.2f}" for x in pl["local"])
        line = f"Local exponents of D_eff − D0: {local}."
        if "n" in pl:
            line += (
                f" One power law: n = {pl['n']:.2f} ± {pl['n_err']:.2f}, χ²/dof = {pl['chi2_dof']:.2g}"
                f" (Kurtuldu et al.: {KURTULDU_EXPONENT})."
            )
        out += ["", line, ""]
    if bulk_rows:
        out += _bulk_table(bulk_rows)
    if checks:
        out += _spot_table(checks)
    return "\n".join(out) + "\n"


def msd_figure(films: dict, path: Path) -> None:
    """⟨Δx²⟩/(2Δt)/D0 in the plane against the lag, a panel per film height, a curve per
    concentration with its seeds' error band (as the bulk report's fig4)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = sorted(films, key=lambda n: films[n]["rows"][0]["box"][2])
    phis = sorted({r["phi_v"] for f in films.values() for r in f["rows"]})  # one colour each
    fig, axes = plt.subplots(1, len(names), figsize=(3.2 * len(names), 3.2), sharey=True, squeeze=False)
    for ax, name in zip(axes[0], names):
        film = films[name]
        for r in film["rows"]:
            c = r["msd_curve"]
            t, d, e = (np.asarray(c[k]) for k in ("t", "d", "err"))
            colour = f"C{phis.index(r['phi_v'])}"
            ax.plot(t, d / film["d0"], color=colour, label=f"{100 * r['phi_v']:.3g} %")
            ax.fill_between(t, (d - e) / film["d0"], (d + e) / film["d0"], color=colour, alpha=0.25)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("lag (s)")
        ax.set_title(f"Lz = {film['rows'][0]['box'][2]:g} µm")
    axes[0][0].set_ylabel("⟨Δx²⟩/(2Δt) / D0, in the plane")
    fullest = max(range(len(names)), key=lambda i: len(films[names[i]]["rows"]))
    axes[0][fullest].legend(title="φ_v", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", type=Path)
    ap.add_argument("docs", type=Path)
    ap.add_argument("--bulk", type=Path, help="the bulk study's paper_size.json (configs/paper/paper_size_report.py)")
    a = ap.parse_args(argv)
    films = collect(a.runs)
    checks = spot_checks(a.runs, films)
    bulk_rows = towards_bulk(films, json.loads(a.bulk.read_text())) if a.bulk else []
    a.docs.mkdir(parents=True, exist_ok=True)
    report = {**films, "spot_checks": checks, "towards_bulk": bulk_rows}
    (a.docs / "film.json").write_text(json.dumps(report, indent=1) + "\n")
    (a.docs / "film_tables.md").write_text(tables(films, checks, bulk_rows))
    if films:
        msd_figure(films, a.docs / "msd_films.png")
    print(f"report: {a.docs / 'film_tables.md'}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
