"""The paper-size reproduction report: analyses, numbers, tables and one figure per paper figure.

    python configs/paper/paper_size_report.py runs/paper_size docs/reproduction

RUNS holds one `squirmsim sweep` folder per scene and method, <method>_<scene> (method
"fast" or "fcm", scene a configs/paper stem), as configs/paper/paper_size.sh makes them.
Only runs whose sweep.json status is "done" are used, so the report can be made while
the sweep goes on; it says how many seeds each scene has.

1. Per scene and method: `squirmsim analyze all FILES --species tracer --lags
   0.06,0.12,0.3,2 -o RUNS/analysis/<method>_<scene>` (`--errors seeds` once 2 seeds are
   done, else the tracer-block errors), and `squirmsim analyze kurtosis ... --lags 0.12`
   into its kurtosis_0p12/ (the kurtosis at 0.12 s, off the default lags). An analysis
   whose inputs and options have not changed since it last ran is not redone.
2. The dilute law D_eff = D0 + alpha phi_v over phi_v <= 2.2 % (the weighted fit of
   `squirmsim analyze sweep`), over the phi_* scenes (fast; fcm phi_0).
3. DOCS/paper_size.json (issue 11's schema, plus a few keys per scene),
   DOCS/paper_size_tables.md, and figures in DOCS/paper_size/ (Figs 2a, 3-8, 9a, 9b, 10,
   and the fcm-against-fast spot checks as a table).

--no-figures writes the analyses' tables and the JSON and markdown only.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # compare.py, summarize.py beside this file

import click  # noqa: E402
import numpy as np  # noqa: E402
from compare import read as read_csv  # noqa: E402
from summarize import lag_entry  # noqa: E402

from squirmsim.analysis import reference  # noqa: E402
from squirmsim.analysis.cli import analyze  # noqa: E402
from squirmsim.analysis.read import AnalysisError, TrajectoryFile, default_tracer_species  # noqa: E402
from squirmsim.analysis.concentration import fit_dilute_law, group_runs, read_sweep_dir  # noqa: E402

LAGS = (0.06, 0.12, 0.3, 2.0)
KURTOSIS_LAG = 0.12
METHODS = ("fast", "fcm")
MARKER = "report_inputs.json"  # what an analysis folder was made from (the up-to-date check)

# The paper's figures: which scenes each one shows.
DILUTE = ("phi_0", "phi_0.4", "phi_0.8", "phi_1.6", "phi_2.2")
ALL_PHI = (*DILUTE, "phi_5", "phi_10", "phi_15")
CASES = (("case_i_passive_2.2", "(i) passive spheres"), ("case_ii_noflow_2.2", "(ii) no flow"),
         ("phi_2.2", "(iii) full model"))
GAITS = {  # beta-bar: (steady, time-dependent); phi_2.2 is the steady beta = 0.5 scene
    0.12: ("steady_beta_0.12_2.2", "chlamy_beta_0.12_2.2"),
    0.5: ("phi_2.2", "chlamy_beta_0.5_2.2"),
}
SEMIDILUTE = ("phi_5", "phi_10", "phi_15")
GR_SCENES = ("phi_2.2", "phi_10", "phi_15")
GR_SHOWN = 30.0  # µm: the part of g(r, θ) Fig. 10 draws


def tag(lag: float) -> str:
    return f"{lag:g}".replace(".", "p")  # the CSV names of `squirmsim analyze` (pdf_lag_0p12.csv)


# ---------------------------------------------------------------- the runs
@dataclass
class Scene:
    method: str
    scene: str
    folder: Path
    files: list = field(default_factory=list)  # complete runs, in sweep.json's order
    seeds: list = field(default_factory=list)
    left_out: list = field(default_factory=list)  # names of runs not complete
    summary: dict | None = None
    kurtosis: dict | None = None  # at KURTOSIS_LAG: {"kurtosis", "kurtosis_se"}
    facts: dict | None = None  # read from the files: box, tracers, squirmers, duration
    out: Path | None = None  # its analysis folder
    kurtosis_max_lag: float | None = None  # the longest lag of kurtosis.csv

    @property
    def key(self) -> str:
        return f"{self.method}_{self.scene}"


def discover(root: Path) -> list[Scene]:
    """Every <method>_<scene>/sweep.json under root, with its complete runs."""
    scenes = []
    for folder in sorted(p for p in root.iterdir() if (p / "sweep.json").is_file()):
        method, _, name = folder.name.partition("_")
        if method not in METHODS or not name:
            continue
        try:
            _, runs = read_sweep_dir(folder)
        except AnalysisError as exc:
            print(f"report: {folder}: {exc}", file=sys.stderr)
            continue
        groups, missing = group_runs(runs)
        sc = Scene(method, name, folder, left_out=[r.get("name", r["path"]) for r in missing])
        if len(groups) > 1:
            print(f"report: {folder}: runs of {len(groups)} different values; one scene expected", file=sys.stderr)
            continue
        if groups:
            _, sc.files, sc.seeds = groups[0]
        scenes.append(sc)
    return scenes


def tracer_species(path) -> str:
    with TrajectoryFile(path) as t:
        return "tracer" if "tracer" in t.species else default_tracer_species(t)[0]


def read_facts(sc: Scene) -> dict:
    """box, tracers, squirmers (the large species) and duration per seed, from the files."""
    boxes, durations, counts = set(), [], None
    for f in sc.files:
        with TrajectoryFile(f) as t:
            tracer = "tracer" if "tracer" in t.species else default_tracer_species(t)[0]
            info = t.info(tracer)
            boxes.add(tuple(float(x) for x in info.box))
            times = t.times(tracer)
            durations.append(float(times[-1] - times[0]))
            c = (info.count, sum(t.info(s).count for s in t.species if s != tracer))
        if counts not in (None, c):
            raise AnalysisError(f"{f}: tracer/squirmer counts differ from the other seeds of {sc.key}")
        counts = c
    if len(boxes) != 1:
        raise AnalysisError(f"{sc.key}: the seeds' boxes differ")
    box = boxes.pop()
    return {
        "box": box[0] if len(set(box)) == 1 else list(box),
        "tracers": counts[0],
        "squirmers": counts[1],
        "duration": min(durations),  # equal for complete runs of one scene
    }


# ---------------------------------------------------------------- the analyses
def _cli(args: list[str]) -> bool:
    """`squirmsim analyze ARGS` in this process; False (said why) if it refused."""
    print("  squirmsim analyze " + " ".join(args), flush=True)
    try:
        analyze.main(args, prog_name="squirmsim analyze", standalone_mode=False)
    except click.ClickException as exc:
        print(f"  failed: {exc.format_message()}", file=sys.stderr)
        return False
    return True


def _up_to_date(out: Path, args: list[str], files: list[str]) -> bool:
    marker = out / MARKER
    if not marker.is_file():
        return False
    try:
        if json.loads(marker.read_text()) != {"args": args}:
            return False
    except (OSError, ValueError):
        return False
    made = marker.stat().st_mtime
    return all(os.stat(f).st_mtime < made for f in files)


def run_analysis(out: Path, args: list[str], files: list[str]) -> bool:
    """One analysis into out, unless it is newer than its inputs and made with the same arguments."""
    if _up_to_date(out, args, files):
        print(f"  up to date: {out}")
        return True
    (out / MARKER).unlink(missing_ok=True)
    ok = _cli(args)
    if ok:
        (out / MARKER).write_text(json.dumps({"args": args}) + "\n")
    return ok


def analyze_scene(sc: Scene, analysis_root: Path, lags=LAGS, figures=True, skip=0.0) -> None:
    out = sc.out = analysis_root / sc.key
    species = tracer_species(sc.files[0])
    common = ["--species", species] + (["--errors", "seeds"] if len(sc.files) >= 2 else [])
    if skip > 0:
        common += ["--skip", f"{skip:g}"]
    print(f"{sc.key}: {len(sc.files)} seed(s)" + (f", left out (not complete): {', '.join(sc.left_out)}"
                                                  if sc.left_out else ""))
    args = ["all", *sc.files, *common, "--lags", ",".join(f"{x:g}" for x in lags), "-o", str(out)]
    if not figures:
        args.append("--no-figures")
    if not run_analysis(out, args, sc.files):
        return
    sc.summary = json.loads((out / "summary.json").read_text())
    sc.kurtosis_max_lag = round(max(read_csv(out / "kurtosis.csv")["lag"]), 9)
    kout = out / f"kurtosis_{tag(KURTOSIS_LAG)}"
    kargs = ["kurtosis", *sc.files, *common, "--lags", f"{KURTOSIS_LAG:g}", "--no-figures", "-o", str(kout)]
    if run_analysis(kout, kargs, sc.files):
        k = read_csv(kout / "kurtosis.csv")
        sc.kurtosis = {"kurtosis": k["kurtosis"][0], "kurtosis_se": k["kurtosis_se"][0]}
    sc.facts = read_facts(sc)


# ---------------------------------------------------------------- numbers
def _finite(x):
    return x if isinstance(x, (int, float)) and math.isfinite(x) else None


def tail_at(summary: dict, lag: float):
    e = lag_entry(summary.get("tails", {}).get("lags", []), lag)
    p = e and e.get("power_law")
    return (p["exponent"], p["se_jackknife"]) if p else (None, None)


MSD_LAGS = (0.12, 0.3, 2.0)  # where <Δx²>/(2Δt) is reported beside the fitted D_eff


def msd_rates(out: Path) -> dict:
    """<Δx²>/(2Δt) and its error at MSD_LAGS, from the analysis' msd.csv. The fit form
    2 D_eff Δt [1 - exp(-Δt/τ)] rises monotonically to D_eff; these say where the data do not."""
    c = read_csv(out / "msd.csv")
    res = {}
    for lag in MSD_LAGS:
        i = min(range(len(c["lag"])), key=lambda j: abs(c["lag"][j] - lag))
        if abs(c["lag"][i] - lag) > 1e-6 or c["lag"][i] <= 0:
            continue
        res[f"{lag:g}"] = (c["msd"][i] / (2 * lag), _finite(c["msd_se"][i] / (2 * lag)))
    return res


def scene_entry(sc: Scene) -> dict:
    s, m, k = sc.summary, sc.summary["msd"], sc.summary.get("kurtosis", {})
    nu, nu_se = tail_at(s, 0.12)
    kt = sc.kurtosis or {}
    return {
        "scene": sc.scene,
        **{key: sc.facts[key] for key in ("box", "tracers", "squirmers")},
        "method": sc.method,
        "seeds": len(sc.files),
        "duration": sc.facts["duration"],
        "D_eff": m["d_eff"],
        "D_eff_err": _finite(m["d_eff_se"]),
        # extra keys
        "seed_ids": sc.seeds,
        "errors": s["inputs"]["errors"],
        "phi_v": s["inputs"]["phi_v"],
        "tau": m["tau"],
        "fit_max_lag": m["fit_max_lag"],
        "msd_trusted": m["trusted"],
        "tail_exponent_0.12": _finite(nu),
        "tail_exponent_0.12_err": _finite(nu_se),
        "kurtosis_0.12": _finite(kt.get("kurtosis")),
        "kurtosis_0.12_err": _finite(kt.get("kurtosis_se")),
        "gaussian_time": k.get("gaussian_time"),
        "gaussian_time_status": k.get("gaussian_time_status"),
        "reference_gaussian_time": k.get("reference_gaussian_time"),
        "kurtosis_max_lag": sc.kurtosis_max_lag,
        "msd_over_2dt": {k: {"value": v, "err": e} for k, (v, e) in msd_rates(sc.out).items()},
    }


def phi_points(entries: dict) -> list[dict]:
    """The D_eff(phi_v) points: the phi_* scenes, fast where run, else fcm (phi_0)."""
    out = []
    for name in ALL_PHI:
        e = entries.get(("fast", name)) or entries.get(("fcm", name))
        if e:
            out.append(e)
    return out


def nominal_phi(scene: str) -> float:
    """phi_X -> X / 100: the scene's nominal phi_v. Whole swimmers make the measured one a
    little off it (64 squirmers at "2.2 %" are 2.2034 %), so the dilute range is chosen by it."""
    return float(scene.removeprefix("phi_")) / 100


def dilute_points(points: list[dict], phi_max: float) -> list[dict]:
    return [p for p in points if nominal_phi(p["scene"]) <= phi_max * (1 + 1e-9)]


def dilute_fit(points: list[dict], phi_max: float):
    """`squirmsim analyze sweep`'s weighted fit over the scenes of nominal phi_v <= phi_max."""
    use = dilute_points(points, phi_max)
    try:
        return fit_dilute_law(
            [p["phi_v"] for p in use],
            [p["D_eff"] for p in use],
            [p["D_eff_err"] if p["D_eff_err"] is not None else math.nan for p in use],
            max([p["phi_v"] for p in use], default=phi_max),
        )
    except AnalysisError as exc:
        print(f"report: no dilute fit: {exc}", file=sys.stderr)
        return None


def alpha_err(law) -> float:
    """The fit's alpha error, scaled up by sqrt(chi^2/dof) where the points scatter more than
    their errors say (single-seed scenes' block errors leave out the swimmers' configuration)."""
    chi2 = law.chi2_per_dof
    return law.alpha_se * (math.sqrt(chi2) if math.isfinite(chi2) and chi2 > 1 else 1.0)


def write_json(path: Path, entries: dict, law) -> dict:
    doc = {
        "alpha": law.alpha if law else None,
        "alpha_err": _finite(alpha_err(law)) if law else None,
        "dilute_fit": law.to_dict() if law else None,  # its alpha_se before the scatter's scaling
        "scenes": list(entries.values()),
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=2) + "\n")
    return doc


# ---------------------------------------------------------------- tables
def _pm(x, se, fmt=".3f"):
    if x is None:
        return "–"
    return f"{x:{fmt}}" + (f" ± {se:{fmt}}" if se is not None else "")


def _z(a, sa, b, sb):
    if None in (a, sa, b, sb) or sa**2 + sb**2 == 0:
        return "–"
    return f"{(a - b) / math.sqrt(sa**2 + sb**2):+.1f}"


def spot_checks(entries: dict) -> list[tuple]:
    rows = []
    for (method, name), fcm in entries.items():
        fast = entries.get(("fast", name))
        if method != "fcm" or not fast:
            continue
        for what, key, fmt in (("D_eff (µm²/s)", "D_eff", ".3f"), ("tail exponent 0.12 s", "tail_exponent_0.12", ".2f"),
                               ("kurtosis 0.12 s", "kurtosis_0.12", ".2f")):
            a, sa, b, sb = fcm[key], fcm[key + "_err"], fast[key], fast[key + "_err"]
            diff = "–" if None in (a, b) else f"{a - b:+{fmt}}"
            rows.append((name, what, _pm(a, sa, fmt), _pm(b, sb, fmt), diff, _z(a, sa, b, sb)))
    return rows


def write_tables(
    path: Path, entries: dict, law, scenes: list[Scene], phi_max: float, command: str, skip: float = 0.0
) -> None:
    lines = [
        "<!-- written by configs/paper/paper_size_report.py; do not edit by hand -->",
        f"Made by `{command}` from the runs complete at {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}.",
        f"Every analysis leaves out the first {skip:g} s of each run (burn-in from the uniform start).",
        "Errors: across seeds where a scene has 2 or more, else from 8 tracer blocks of the one run",
        "(which leave out what the tracers of one run share: the swimmers' configuration).",
        "",
        "| scene | method | seeds | φ_v % | D_eff (µm²/s) | tail exponent 0.12 s | kurtosis 0.12 s "
        "| Gaussian after (s) | Thiffeault (s) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for e in entries.values():
        gt = e["gaussian_time"]
        longest = f"> {e['kurtosis_max_lag']:g} (not reached)" if e["kurtosis_max_lag"] else "not reached"
        gts = f"{gt:.2f}" if gt is not None else {"not reached": longest}.get(
            e["gaussian_time_status"], e["gaussian_time_status"] or "–")
        ref = e["reference_gaussian_time"]
        lines.append(
            f"| {e['scene']} | {e['method']} | {e['seeds']} | {100 * e['phi_v']:.2f} "
            f"| {_pm(e['D_eff'], e['D_eff_err'])} "
            f"| {_pm(e['tail_exponent_0.12'], e['tail_exponent_0.12_err'], '.2f')} "
            f"| {_pm(e['kurtosis_0.12'], e['kurtosis_0.12_err'], '.2f')} | {gts} | {'–' if ref is None else ref} |"
        )
    left = [f"{sc.key} ({', '.join(sc.left_out)})" for sc in scenes if sc.left_out]
    if left:
        lines += ["", "Runs not complete, left out: " + "; ".join(left) + "."]
    lep = reference.load()["leptos2009_dilute_law"]
    lines += ["", f"Dilute law D_eff = D0 + α φ_v, weighted fit over φ_v ≤ {100 * phi_max:g} % "
              "(nominal; D0 fitted; the phi_* scenes, fast, and fcm phi_0; the error on α is scaled by "
              "√(χ²/dof) where that exceeds 1):", ""]
    if law:
        used = ", ".join(f"{p['method']} {p['scene']}" for p in dilute_points(phi_points(entries), phi_max))
        lines += [
            "| α (µm²/s) | D0 (µm²/s) | scenes | χ²/dof | Leptos et al. α |",
            "|---|---|---|---|---|",
            f"| {_pm(law.alpha, _finite(alpha_err(law)), '.1f')} | {_pm(law.d0, _finite(law.d0_se))} "
            f"| {law.n_scenes}: {used} | {law.chi2_per_dof:.2f} | {lep['alpha']} |",
        ]
    else:
        lines.append("(too few dilute scenes complete for the fit)")
    lines += ["", "D_eff (the MSD fit up to the lag given) beside ⟨Δx²⟩/(2Δt) at fixed lags, µm²/s; the fit's "
              "form rises to D_eff, the data peak near 0.3 s and fall after it:", "",
              "| scene | method | D_eff (fit to) | " + " | ".join(f"⟨Δx²⟩/(2Δt) at {x:g} s" for x in MSD_LAGS) + " |",
              "|---|---|---|" + "---|" * len(MSD_LAGS)]
    for e in entries.values():
        r = e.get("msd_over_2dt", {})
        cells = [_pm(r[f"{x:g}"]["value"], r[f"{x:g}"]["err"]) if f"{x:g}" in r else "–" for x in MSD_LAGS]
        lines.append(f"| {e['scene']} | {e['method']} | {_pm(e['D_eff'], e['D_eff_err'])} ({e['fit_max_lag']:.2f} s) | "
                     + " | ".join(cells) + " |")
    rows = spot_checks(entries)
    lines += ["", "Spot checks, full model (fcm) against the fast method; z = difference / combined standard error:",
              ""]
    if rows:
        lines += ["| scene | quantity | fcm | fast | fcm − fast | z |", "|---|---|---|---|---|---|"]
        lines += ["| " + " | ".join(r) + " |" for r in rows]
    else:
        lines.append("(no scene has complete fcm and fast runs yet)")
    path.write_text("\n".join(lines) + "\n")


# ---------------------------------------------------------------- figures
def positive_density(path: Path, xkey: str):
    """(columns, x, density, density > 0) of a PDF or tail table, for log axes."""
    import numpy as np

    c = read_csv(path)
    x, y = np.asarray(c[xkey]), np.asarray(c["density"])
    return c, x, y, y > 0


def make_figures(fig_dir: Path, scenes: dict, entries: dict, law, phi_max: float = 0.022) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig_dir.mkdir(parents=True, exist_ok=True)
    made = []
    lep = reference.load()["leptos2009_dilute_law"]

    def pick(name, method=None):
        """(key, Scene) of a scene: fast first (the study), else fcm."""
        for m in (method,) if method else METHODS:
            sc = scenes.get((m, name))
            if sc is not None and sc.summary is not None:
                return sc
        return None

    def runs_text(sc):
        return f"{sc.method}, {len(sc.files)} seed{'s' if len(sc.files) > 1 else ''}"

    def label(sc, extra=""):
        phi = 100 * sc.summary["inputs"]["phi_v"]
        return f"{extra or f'φ_v = {phi:.1f} %'} ({runs_text(sc)})"

    def pdf(ax, sc, lag, text, style="-", gauss=False):
        f = sc.out / f"pdf_lag_{tag(lag)}.csv"
        if not f.is_file():
            return
        c, x, y, ok = positive_density(f, "x")
        (line,) = ax.semilogy(x[ok], y[ok], style, lw=1.2, label=text)
        if gauss:
            g = np.asarray(c["gaussian_same_variance"])
            ax.semilogy(x[ok], g[ok], ":", lw=0.8, color=line.get_color())

    def finish(fig, ax_list, name, title):
        for ax in ax_list:
            ax.grid(alpha=0.3)
            if ax.get_legend_handles_labels()[0]:
                ax.legend(fontsize=7)
        fig.suptitle(title, fontsize=9)
        fig.tight_layout()
        fig.savefig(fig_dir / name, dpi=90)
        plt.close(fig)
        made.append(name)

    def pdf_panel(ax, names, lag, labels=None, gauss=False):
        found = False
        for i, n in enumerate(names):
            sc = pick(n)
            if sc:
                pdf(ax, sc, lag, label(sc, labels[i] if labels else ""), gauss=gauss)
                found = True
        ax.set_xlabel("Δx (µm)")
        ax.set_ylabel(f"P(Δx, Δt = {lag:g} s) (1/µm)")
        if not found:
            ax.text(0.5, 0.5, "no complete run yet", transform=ax.transAxes, ha="center")
        return found

    # Fig 2a: PDFs at 0.12 s, phi_v = 0 ... 2.2 %
    fig, ax = plt.subplots(figsize=(5.5, 4.2))
    pdf_panel(ax, DILUTE, 0.12)
    ax.set_ylim(bottom=1e-5)
    finish(fig, [ax], "fig2a_pdfs_0p12.png", "Fig. 2a: tracer displacement PDFs at Δt = 0.12 s")

    # Fig 3: tails at 2.2 %, with the fitted power laws
    sc = pick("phi_2.2")
    if sc:
        fig, ax = plt.subplots(figsize=(5.5, 4.2))
        for lag in LAGS:
            f = sc.out / f"tails_lag_{tag(lag)}.csv"
            if not f.is_file():
                continue
            c, x, y, ok = positive_density(f, "absx")
            (line,) = ax.loglog(x[ok], y[ok], "o", ms=3, label=f"Δt = {lag:g} s")
            e = lag_entry(sc.summary["tails"]["lags"], lag)
            p = e and e.get("power_law")
            if p:
                xf = np.geomspace(p["x_from"], p["x_to"], 20)
                ax.loglog(xf, p["prefactor"] * xf ** -p["exponent"], "-", color=line.get_color(), lw=1.5,
                          label=f"  ν = {p['exponent']:.2f} ± {p['se_jackknife']:.2f}")
        xg = np.geomspace(3, 12, 10)
        ax.loglog(xg, 0.3 * xg**-4.0, "k--", lw=1, label="|Δx|⁻⁴ (Delmotte et al.)")
        ax.set_xlabel("|Δx| (µm)")
        ax.set_ylabel("P(|Δx|) (1/µm)")
        finish(fig, [ax], "fig3_tails_2p2.png", f"Fig. 3: PDF tails at φ_v = 2.2 % ({runs_text(sc)})")

    # D_eff(phi) points, for Figs 4b and 9a
    pts = phi_points(entries)
    phi = np.array([p["phi_v"] for p in pts])
    d = np.array([p["D_eff"] for p in pts])
    se = np.array([p["D_eff_err"] if p["D_eff_err"] is not None else 0.0 for p in pts])

    def deff_panel(ax, top):
        use = np.array([nominal_phi(p["scene"]) <= top * (1 + 1e-9) for p in pts], dtype=bool)
        for m, mk in (("fast", "ko"), ("fcm", "bs")):
            sel = use & np.array([p["method"] == m for p in pts])
            if sel.any():
                ax.errorbar(100 * phi[sel], d[sel], yerr=se[sel], fmt=mk, capsize=3, ms=4, label=f"this work ({m})")
        spots = [entries[("fcm", n)] for n in ALL_PHI if ("fcm", n) in entries and ("fast", n) in entries]
        spots = [e for e in spots if nominal_phi(e["scene"]) <= top * (1 + 1e-9)]
        if spots:
            ax.errorbar([100 * e["phi_v"] for e in spots], [e["D_eff"] for e in spots],
                        yerr=[e["D_eff_err"] or 0.0 for e in spots], fmt="bs", mfc="none", capsize=3, ms=6,
                        label="full model (fcm) spot checks")
        xs = np.linspace(0, top, 50)
        ax.plot(100 * xs, lep["D0"] + lep["alpha"] * xs, "m--", lw=1, label=f"Leptos et al.: α = {lep['alpha']} µm²/s")
        if law:
            ax.plot(100 * xs, law.d0 + law.alpha * xs, "k-", lw=1,
                    label=f"dilute fit (φ_v ≤ {100 * phi_max:g} %): α = {law.alpha:.1f} ± {alpha_err(law):.1f}")
        ax.set_xlabel("φ_v (%)")
        ax.set_ylabel("D_eff (µm²/s)")

    # Fig 4: MSD at 2.2 % and D_eff against phi (dilute)
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 3.8))
    if sc:
        c = read_csv(sc.out / "msd.csv")
        lag, msd, fit = (np.asarray(c[k]) for k in ("lag", "msd", "fit"))
        ok = lag > 0
        a1.loglog(lag[ok], msd[ok], "k-", label=label(sc, "φ_v = 2.2 %"))
        m = sc.summary["msd"]
        a1.loglog(lag[ok], fit[ok], "r--", lw=1,
                  label=f"2D_eff Δt [1 − e^(−Δt/τ)]: D_eff = {m['d_eff']:.2f}, τ = {m['tau']:.3f} s")
        a1.loglog(lag[ok], 2 * 0.34 * lag[ok], "b:", lw=1, label="2 D0 Δt (D0 = 0.34 µm²/s)")
        a1.set_xlabel("Δt (s)")
        a1.set_ylabel("⟨Δx²⟩ (µm²)")
    deff_panel(a2, 0.022)
    finish(fig, [a1, a2], "fig4_msd_deff.png", "Fig. 4: tracer MSD at φ_v = 2.2 %, and D_eff in the dilute regime")

    # Fig 5: kurtosis against lag, Gaussianity times marked
    fig, ax = plt.subplots(figsize=(5.5, 4.2))
    for n in ALL_PHI:
        s = pick(n)
        if not s:
            continue
        c = read_csv(s.out / "kurtosis.csv")
        (line,) = ax.semilogx(c["lag"], c["kurtosis"], "-", lw=1.2, label=label(s))
        k = s.summary["kurtosis"]
        if k.get("gaussian_time"):
            ax.plot([k["gaussian_time"]], [k["threshold"]], "v", ms=8, color=line.get_color())
        if k.get("reference_gaussian_time"):
            ax.axvline(k["reference_gaussian_time"], ls="--", lw=0.8, color=line.get_color())
    ax.axhline(0.1, color="grey", lw=0.8)
    ax.set_yscale("log")  # kappa <= 0 (phi_v = 0, noise) falls off the bottom
    ax.set_ylim(bottom=0.03)
    ax.set_xlabel("Δt (s)")
    ax.set_ylabel("excess kurtosis of Δx")
    finish(fig, [ax], "fig5_kurtosis.png", "Fig. 5: kurtosis against Δt; dashed: Thiffeault's Gaussianity times,\n"
           "▼: |κ| < 0.1 (grey line) here")

    # Fig 6: the three cases at 0.12 s
    fig, ax = plt.subplots(figsize=(5.5, 4.2))
    pdf_panel(ax, [c[0] for c in CASES], 0.12, [c[1] for c in CASES])
    ax.set_ylim(bottom=1e-5)
    finish(fig, [ax], "fig6_cases_0p12.png",
           "Fig. 6: steric against hydrodynamic interactions, φ_v = 2.2 %, Δt = 0.12 s")

    # Fig 7: steady against time-dependent gaits
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.8), sharey=True)
    for ax, (beta, (steady, chlamy)) in zip(axes, GAITS.items()):
        pdf_panel(ax, [steady, chlamy], 0.12, ["steady", "C. reinhardtii"])
        ax.set_title(f"β̄ = {beta:g}", fontsize=9)
        ax.set_ylim(bottom=1e-5)
    finish(fig, list(axes), "fig7_gaits_0p12.png", "Fig. 7: steady against time-dependent squirmers, φ_v = 2.2 %, "
           "Δt = 0.12 s")

    # Fig 8: semi-dilute PDFs at 0.3 s and 2 s (dotted: the Gaussian of the same variance)
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.8))
    for ax, lag in zip(axes, (0.3, 2.0)):
        pdf_panel(ax, SEMIDILUTE, lag, gauss=True)
        ax.set_ylim(bottom=1e-5)
    finish(fig, list(axes), "fig8_semidilute.png", "Fig. 8: semi-dilute PDFs at Δt = 0.3 s and 2 s "
           "(dotted: Gaussian of equal variance)")

    # Fig 9a: D_eff over all phi_v, with the dilute slope
    fig, ax = plt.subplots(figsize=(5.5, 4.2))
    deff_panel(ax, 0.15)
    finish(fig, [ax], "fig9a_deff_phi.png", "Fig. 9a: D_eff against φ_v")

    # Fig 9b: swimmer MSD
    fig, (ax, a2) = plt.subplots(1, 2, figsize=(9, 3.8))
    for n in ALL_PHI[1:]:
        s = pick(n)
        if s and (s.out / "swimmer_msd.csv").is_file():
            c = read_csv(s.out / "swimmer_msd.csv")
            lag, msd, slope = (np.asarray(c[k]) for k in ("lag", "msd", "local_slope"))
            ok = lag > 0
            ax.loglog(lag[ok], msd[ok], "-", lw=1.2, label=label(s))
            a2.semilogx(lag[ok], slope[ok], "-", lw=1.2)
    t = np.geomspace(0.01, 4, 10)
    ax.loglog(t, (100 * t) ** 2 / 3, "k--", lw=0.8, label="(U Δt)²/3, U = 100 µm/s (ballistic)")
    ax.set_xlabel("Δt (s)")
    ax.set_ylabel("swimmer ⟨Δx²⟩ per direction (µm²)")
    a2.axhline(2, color="k", ls="--", lw=0.8)
    a2.set_xlabel("Δt (s)")
    a2.set_ylabel("local slope d ln⟨Δx²⟩ / d ln Δt")
    finish(fig, [ax, a2], "fig9b_swimmer_msd.png", "Fig. 9b: squirmer MSD and its local slope (2: ballistic)")

    # Fig 10: g(r, theta), swimming direction up, mirrored
    found = [s for s in (pick(n) for n in GR_SCENES) if s and (s.out / "pair_distribution.csv").is_file()]
    if found:
        panels = [(label(s), s.out / "pair_distribution.csv", s.summary["gr"]["exclusion_radius"]) for s in found]
        draw_gr(panels, fig_dir / "fig10_gr.png")
        made.append("fig10_gr.png")
    return made


def gr_peak(s) -> float:
    """The largest g(r, θ) of a scene within the 30 µm the figure shows."""
    return gr_peak_of(s.out / "pair_distribution.csv")


def gr_peak_of(csv_path) -> float:
    c = read_csv(csv_path)
    r, g = np.asarray(c["r"]), np.asarray(c["g"])
    return float(np.max(g[r < GR_SHOWN], initial=1.0))


def draw_gr(panels, path, title="Fig. 10: squirmer–tracer g(r, θ), swimming direction up"):
    """g(r, θ) maps side by side, mirrored about the swimming direction (up), r < GR_SHOWN.
    panels: (label, pair_distribution.csv, exclusion radius) each. One colour scale for
    every panel, up to the largest g shown (a scale clipped at 2 hid the front shell the
    text describes); the colour bar marks g = 1 (uniform)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(panels), figsize=(3.3 * len(panels) + 0.8, 3.4), squeeze=False,
                             sharey=True, layout="constrained")
    gmax = max(gr_peak_of(csv) for _, csv, _ in panels)
    for i, (ax, (text, csv, exclusion)) in enumerate(zip(axes[0], panels)):
        c = read_csv(csv)
        r, th, g = (np.asarray(c[k]) for k in ("r", "theta", "g"))
        rc, tc = np.unique(r), np.unique(th)
        G = g.reshape(len(rc), len(tc))
        dr, dt = rc[1] - rc[0], tc[1] - tc[0]
        re = np.concatenate([rc - dr / 2, [rc[-1] + dr / 2]])
        te = np.concatenate([tc - dt / 2, [tc[-1] + dt / 2]])
        keep = re[:-1] < GR_SHOWN
        R, T = np.meshgrid(re[: keep.sum() + 1], te, indexing="ij")
        inside = (re[1 : keep.sum() + 1] <= exclusion)[:, None]
        Gm = np.ma.masked_where(inside & (G[keep] == 0), G[keep])  # no tracer there by construction
        for sign in (1, -1):
            mesh = ax.pcolormesh(sign * R * np.sin(T), R * np.cos(T), Gm, cmap="viridis", vmin=0, vmax=gmax,
                                 shading="flat")
        ax.set_aspect("equal")
        ax.set_title(text, fontsize=8)
        ax.set_xlabel("across p (µm)")
        if i == 0:
            ax.set_ylabel("along p (µm)")
    bar = fig.colorbar(mesh, ax=list(axes[0]), shrink=0.8, label=f"g(r, θ) (0 … {gmax:.2g})")
    bar.ax.axhline(1.0, color="w", lw=1)
    fig.suptitle(title, fontsize=9)
    fig.savefig(path, dpi=90)
    plt.close(fig)


# ---------------------------------------------------------------- main
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", type=Path, help="folder of <method>_<scene> sweep folders (runs/paper_size)")
    ap.add_argument("docs", type=Path, help="where paper_size.json, paper_size_tables.md, paper_size/ go")
    ap.add_argument("--lags", default=",".join(f"{x:g}" for x in LAGS), help="PDF/tail lags (s)")
    ap.add_argument("--phi-max", type=float, default=0.022, help="largest phi_v of the dilute fit (fraction)")
    ap.add_argument("--no-figures", action="store_true", help="analyses' tables, JSON and markdown only")
    ap.add_argument(
        "--skip",
        type=float,
        default=0.5,
        help="burn-in (s) left out of every analysis: the runs start from uniform positions and "
        "orientations, and the tracers' arrangement around the swimmers (g(r, θ)) forms over a few "
        "tenths of a second",
    )
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    lags = tuple(float(x) for x in a.lags.split(","))
    scenes = discover(a.runs)
    entries = {}
    for sc in scenes:
        if not sc.files:
            print(f"{sc.key}: no complete run yet" + (f" ({', '.join(sc.left_out)})" if sc.left_out else ""))
            continue
        try:
            analyze_scene(sc, a.runs / "analysis", lags, figures=not a.no_figures, skip=a.skip)
        except (AnalysisError, OSError, KeyError, ValueError) as exc:  # one scene's trouble leaves the others
            print(f"report: {sc.key} left out: {exc}", file=sys.stderr)
            continue
        if sc.summary is not None and sc.facts is not None:
            entries[(sc.method, sc.scene)] = scene_entry(sc)
    law = dilute_fit(phi_points(entries), a.phi_max)
    write_json(a.docs / "paper_size.json", entries, law)
    command = "python configs/paper/paper_size_report.py " + " ".join(
        str(x) for x in (argv if argv is not None else sys.argv[1:]))
    write_tables(a.docs / "paper_size_tables.md", entries, law, scenes, a.phi_max, command, a.skip)
    made = [] if a.no_figures else make_figures(a.docs / "paper_size", {(s.method, s.scene): s for s in scenes},
                                                entries, law, a.phi_max)
    if law:
        print(f"alpha = {law.alpha:.2f} ± {alpha_err(law):.2f} um^2/s over {law.n_scenes} scenes "
              f"(Leptos et al.: {reference.load()['leptos2009_dilute_law']['alpha']})")
    print(f"report: {len(entries)} scene(s) -> {a.docs / 'paper_size.json'}, {a.docs / 'paper_size_tables.md'}"
          + (f", {len(made)} figures in {a.docs / 'paper_size'}" if made else "")
          + f" in {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
