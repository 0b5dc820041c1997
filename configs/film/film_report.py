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

Writes DOCS/film_tables.md and DOCS/film.json.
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


def tables(films: dict) -> str:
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
    return "\n".join(out) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", type=Path)
    ap.add_argument("docs", type=Path)
    a = ap.parse_args(argv)
    films = collect(a.runs)
    a.docs.mkdir(parents=True, exist_ok=True)
    (a.docs / "film.json").write_text(json.dumps(films, indent=1) + "\n")
    (a.docs / "film_tables.md").write_text(tables(films))
    print(f"report: {a.docs / 'film_tables.md'}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
