"""The numbers behind docs/reproduction.md's "Where it differs": box size, long runs,
burn-in, drift, velocity autocorrelation and barrier sensitivity (issue 21).

    python configs/paper/differences_report.py runs/differences docs/reproduction

RUNS holds the `squirmsim sweep` folders of configs/paper/differences.sh. Only runs whose
sweep.json status is "done" count, so the report can be made while the study goes on.
Every figure is the tracers' ⟨Δx²⟩/(2Δt) (x, y, z pooled), after a 0.5 s burn-in unless
stated; errors are across seeds where a group has 2 or more, else from 8 tracer blocks
of the one run (too small: they leave out what one run's tracers share).

Writes DOCS/differences.json, DOCS/differences_tables.md and, in DOCS/differences/,
d_of_lag.png (⟨Δx²⟩/(2Δt) against lag at L = 115 and 230 µm with Leptos's line) and
vacf.png. It also merges `box_size_check` and `long_time` into DOCS/paper_size.json.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from squirmsim.analysis import reference
from squirmsim.analysis.concentration import group_runs, read_sweep_dir
from squirmsim.analysis.diffusion import fit_msd
from squirmsim.analysis.msd import scene_msd
from squirmsim.analysis.pool import SeedPool
from squirmsim.analysis.read import AnalysisError, TrajectoryFile
from squirmsim.analysis.transport import d_of_lag, file_drifts, msd_slope
from squirmsim.analysis.vacf import scene_vacf

SKIP = 0.5  # burn-in from the uniform start, as the paper-size study
WINDOW = 4.0  # the paper-size study's run length: its numbers, to compare like with like
SHORT_LAGS = (0.12, 0.3, 1.0, 2.0)  # within a 4 s window
LONG_LAGS = (0.12, 0.3, 1.0, 2.0, 5.0, 10.0)
LATE_WINDOWS = ((2.0, 5.0), (5.0, 10.0))  # straight-line MSD slopes: the long-time D
BURN_INS = (0.0, 0.5, 1.5)
FIT_MAX_LAG = 0.875  # the paper-size study's fit window (a quarter of the 3.5 s analysed)
STAGES = (
    "long_2.2",
    "box230_2.2",
    "long_10",
    "box230_10",
    "box230_5",
    "box230_15",
    "fcm_15",
    "barrier_range_10",
    "barrier_strength_10",
    "barrier_scaling_10",
    "barrier_range_2.2",
)


def _f(x):
    x = float(x)
    return x if math.isfinite(x) else None


def facts(files) -> dict:
    with TrajectoryFile(files[0]) as t:
        info = t.info("tracer")
        times = t.times("tracer")
        swimmers = sum(t.info(s).count for s in t.species if s != "tracer")
        box = float(info.box[0])
    return {"box": box, "tracers": int(info.count), "squirmers": int(swimmers), "duration": float(times[-1] - times[0])}


def pool(files, skip=SKIP, until=None) -> SeedPool:
    return SeedPool(files, "tracer", skip=skip, until=until, seed_errors=len(files) >= 2)


def d_at(files, lags, skip=SKIP, until=None, drifts=False) -> dict:
    """⟨Δx²⟩/(2Δt) at the lags, {lag: (value, error)}; drifts: each run's mean drift removed."""
    with pool(files, skip, until) as p:
        top = int(round(max(lags) / p.frame_dt))
        if top > p.min_frames - 1:
            lags = [x for x in lags if x / p.frame_dt <= p.min_frames - 1]
            top = int(round(max(lags) / p.frame_dt))
        v = [d.velocity for d in file_drifts(p)] if drifts else None
        msd = scene_msd(p, top, drifts=v)
        t, d, se = d_of_lag(msd)
    out = {}
    for lag in lags:
        i = int(round(lag / (t[1] - t[0])))
        out[f"{lag:g}"] = {"value": _f(d[i]), "err": _f(se[i])}
    return out


def d_curve(files, skip=SKIP, until=None, drifts=False, max_lag=10.0, points=60) -> dict:
    """⟨Δx²⟩/(2Δt) on ~`points` log-spaced frame lags up to max_lag, for the figure."""
    with pool(files, skip, until) as p:
        top = min(int(round(max_lag / p.frame_dt)), p.min_frames - 1)
        v = [d.velocity for d in file_drifts(p)] if drifts else None
        t, d, se = d_of_lag(scene_msd(p, top, drifts=v))
    idx = np.unique(np.geomspace(1, top, points).astype(int))
    return {"lags": t[idx].tolist(), "value": d[idx].tolist(), "err": se[idx].tolist()}


def window_fit(files, until) -> dict:
    """The paper-size study's D_eff: the Langevin fit of the MSD to 0.875 s, 0.5 .. until s."""
    with pool(files, SKIP, until) as p:
        fit = fit_msd(scene_msd(p), FIT_MAX_LAG)
    return {"value": _f(fit.d_eff), "err": _f(fit.d_eff_se), "fit_max_lag": fit.fit_max_lag}


def late_slopes(files, drift_removed=False) -> dict:
    with pool(files) as p:
        v = [d.velocity for d in file_drifts(p)] if drift_removed else None
        msd = scene_msd(p, int(round(max(b for _, b in LATE_WINDOWS) / p.frame_dt)), drifts=v)
    out = {}
    for a, b in LATE_WINDOWS:
        if b > msd.lags[-1] + 1e-9:
            continue
        s = msd_slope(msd, a, b)
        out[f"{a:g}-{b:g}"] = {"value": _f(s.d), "err": _f(s.d_se), "intercept": _f(s.intercept)}
    return out


def swimmer_flux(path, skip=SKIP) -> dict | None:
    """φ_v U ⟨p⟩ over the run after the burn-in (⟨p⟩ the swimmers' mean orientation, averaged
    over frames): the swimmers' volume flux. With û(0) = 0 the box's mean velocity is zero,
    so the fluid, and the tracers in it, flow back against it: the tracer drift
    expected of a finite suspension whose orientations do not cancel (|⟨p⟩| ~ N^-1/2)."""
    with TrajectoryFile(path, skip) as t:
        sw = [s for s in t.species if t.info(s).swimming]
        if not sw:
            return None
        info = t.info(sw[0])
        p = t.orientation(sw[0]).mean(axis=(0, 1))
        phi = info.count * 4.0 / 3.0 * math.pi * info.radius**3 / info.volume
        return {
            "phi_v": phi,
            "swim_speed": float(info.swim_speed),
            "mean_orientation": p.tolist(),
            "flux": (phi * float(info.swim_speed) * p).tolist(),
            "polar_order": float(np.linalg.norm(p)),
        }


def drifts(files) -> list[dict]:
    with pool(files) as p:
        out = []
        for path, d in zip(files, file_drifts(p)):
            e = {"file": Path(d.path).name, "velocity": d.velocity.tolist(), "velocity_se": d.velocity_se.tolist()}
            flux = swimmer_flux(path)
            if flux is not None:
                e["swimmer_flux"] = flux
                q = np.asarray(flux["flux"])
                # the backflow's share: v = -c q, c by least squares over x, y, z
                e["backflow_factor"] = float(-(d.velocity @ q) / (q @ q)) if q @ q > 0 else None
            out.append(e)
        return out


def vacf_summary(files, max_lag=3.0) -> dict:
    """C(τ)/C(frame) beyond the Brownian lag-0 spike: where it first turns negative, its
    least value, and D(τ) = (1/3)∫C (the MSD's local slope) at the peak and at 2 s."""
    with pool(files) as p:
        k = int(round(max_lag / p.frame_dt))
        v = scene_vacf(p, k)
        c, c_se = v.c()
        d, d_se = v.d_running()
        lags = v.lags
    neg = np.flatnonzero(c[1:] < 0)
    first_neg = float(lags[1 + neg[0]]) if neg.size else None
    i_min = int(np.argmin(c[1:])) + 1
    i_pk = int(np.argmax(d[1:])) + 1
    i2 = int(round(2.0 / (lags[1] - lags[0])))
    return {
        "lags": lags.tolist(),
        "c": c.tolist(),
        "c_err": c_se.tolist(),
        "first_negative_lag": first_neg,
        "least_c": {"lag": float(lags[i_min]), "value": _f(c[i_min]), "err": _f(c_se[i_min])},
        "running_d_peak": {"lag": float(lags[i_pk]), "value": _f(d[i_pk]), "err": _f(d_se[i_pk])},
        "running_d_2s": {"value": _f(d[i2]), "err": _f(d_se[i2])} if i2 < len(d) else None,
    }


def analyse_group(files, seeds, values, long=False) -> dict:
    fa = facts(files)
    until = min(WINDOW, fa["duration"])
    e = {**fa, "values": values, "seeds": seeds, "errors": "seeds" if len(files) >= 2 else "tracer blocks"}
    e["window"] = {"skip": SKIP, "until": until}
    e["d_window"] = d_at(files, SHORT_LAGS, SKIP, until)
    e["curve_window"] = d_curve(files, SKIP, until, max_lag=0.5 * (until - SKIP))
    e["d_eff_window_fit"] = window_fit(files, until)
    if long or fa["duration"] > WINDOW + 1e-6:
        e["d_long"] = d_at(files, LONG_LAGS)
        e["d_long_drift_removed"] = d_at(files, LONG_LAGS, drifts=True)
        e["curve_long"] = d_curve(files)
        e["curve_long_drift_removed"] = d_curve(files, drifts=True)
        e["late_slopes"] = late_slopes(files)
        half = 0.5 * (SKIP + fa["duration"])
        e["late_slopes_drift_removed"] = late_slopes(files, drift_removed=True)
        e["halves"] = {  # each half's own drift removed (it may change as the polar order does)
            "first": {"from": SKIP, "to": half, "d": d_at(files, (0.3, 2.0, 5.0), SKIP, half, drifts=True)},
            "second": {"from": half, "to": fa["duration"], "d": d_at(files, (0.3, 2.0, 5.0), half, drifts=True)},
        }
    e["burn_in"] = {f"{s:g}": d_at(files, (0.3, 2.0), s, until) for s in BURN_INS}
    e["drifts"] = drifts(files)
    e["vacf"] = vacf_summary(files)
    return e


def collect(root: Path) -> dict:
    out = {}
    for stage in STAGES:
        folder = root / stage
        if not (folder / "sweep.json").is_file():
            continue
        try:
            _, runs = read_sweep_dir(folder)
        except AnalysisError as exc:
            print(f"report: {exc}", file=sys.stderr)
            continue
        groups, missing = group_runs(runs)
        entries = []
        for values, files, seeds in groups:
            print(f"{stage} {values or ''}: {len(files)} run(s)", flush=True)
            entries.append(analyse_group(files, seeds, values, long=stage.startswith("long")))
        out[stage] = {"groups": entries, "not_complete": [r["name"] for r in missing]}
    return out


def _pm(d, fmt=".3f"):
    if d is None or d.get("value") is None:
        return "–"
    v, e = d["value"], d.get("err")
    return f"{v:{fmt}} ± {e:{fmt}}" if e is not None else f"{v:{fmt}}"


def _label(stage, g):
    vals = ", ".join(f"{k} = {v}" for k, v in g["values"].items())
    return f"{stage}" + (f" ({vals})" if vals else "")


def _head(caption: str, *columns: str) -> list[str]:
    """A table's caption, header and separator lines."""
    return ["", caption, "", "| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]


def tables(res: dict) -> str:
    lines = ["# Differences study: tables", "", "Made by `python configs/paper/differences_report.py RUNS DOCS`.", ""]
    lines += _head(
        "⟨Δx²⟩/(2Δt) (µm²/s) in the paper-size study's window (0.5–4 s), and its D_eff fit to 0.875 s:",
        "runs",
        "L (µm)",
        "squirmers",
        "tracers",
        "seeds",
        "D_eff fit",
        "0.12 s",
        "0.3 s",
        "1 s",
        "2 s",
    )
    for stage, s in res.items():
        for g in s["groups"]:
            d = g["d_window"]
            lines.append(
                f"| {_label(stage, g)} | {g['box']:g} | {g['squirmers']} | {g['tracers']} | {len(g['seeds'])} | "
                f"{_pm(g['d_eff_window_fit'])} | {_pm(d.get('0.12'))} | {_pm(d.get('0.3'))} | {_pm(d.get('1'))} | "
                f"{_pm(d.get('2'))} |"
            )
    longs = [(st, g) for st, s in res.items() for g in s["groups"] if "d_long" in g]
    if longs:
        lines += _head(
            "Long runs: ⟨Δx²⟩/(2Δt) over the whole run after 0.5 s, with each run's drift removed below it,"
            " and the MSD's straight-line slope D over late lag windows:",
            "runs",
            "duration (s)",
            "0.3 s",
            "2 s",
            "5 s",
            "10 s",
            "slope 2–5 s",
            "slope 5–10 s",
        )
        for st, g in longs:
            for key, tag in (("d_long", ""), ("d_long_drift_removed", " drift removed")):
                d = g[key]
                sl = g["late_slopes"] if key == "d_long" else g.get("late_slopes_drift_removed", {})
                lines.append(
                    f"| {st}{tag} | {g['duration']:g} | {_pm(d.get('0.3'))} | {_pm(d.get('2'))} | {_pm(d.get('5'))} | "
                    f"{_pm(d.get('10'))} | {_pm(sl.get('2-5'))} | {_pm(sl.get('5-10'))} |"
                )
        lines += _head(
            "Halves of the long runs (⟨Δx²⟩/(2Δt), each half's drift removed):",
            "runs",
            "half",
            "0.3 s",
            "2 s",
            "5 s",
        )
        for st, g in longs:
            for h in ("first", "second"):
                hh = g["halves"][h]
                d = hh["d"]
                lines.append(
                    f"| {st} | {hh['from']:g}–{hh['to']:g} s | {_pm(d.get('0.3'))} | {_pm(d.get('2'))} | "
                    f"{_pm(d.get('5'))} |"
                )
    lines += _head(
        "Burn-in (⟨Δx²⟩/(2Δt) in the window skip–4 s):",
        "runs",
        "skip (s)",
        "0.3 s",
        "2 s",
    )
    for stage, s in res.items():
        for g in s["groups"]:
            for sk, d in g["burn_in"].items():
                lines.append(f"| {_label(stage, g)} | {sk} | {_pm(d.get('0.3'))} | {_pm(d.get('2'))} |")
    lines += _head(
        "Each run's mean tracer drift v (µm/s, x y z, ± from 8 tracer groups), the swimmers' volume flux"
        " q = φ_v U ⟨p⟩ (µm/s) and c in v = -c q (least squares over x, y, z):",
        "runs",
        "file",
        "drift v",
        "flux q",
        "polar order",
        "c",
    )
    for stage, s in res.items():
        for g in s["groups"]:
            for dr in g["drifts"]:
                v = " ".join(f"{a:+.3f}±{b:.3f}" for a, b in zip(dr["velocity"], dr["velocity_se"]))
                fl = dr.get("swimmer_flux")
                q = " ".join(f"{a:+.3f}" for a in fl["flux"]) if fl else "–"
                po = f"{fl['polar_order']:.3f}" if fl else "–"
                c = f"{dr['backflow_factor']:.2f}" if dr.get("backflow_factor") is not None else "–"
                lines.append(f"| {_label(stage, g)} | {dr['file']} | {v} | {q} | {po} | {c} |")
    lines += _head(
        "Velocity autocorrelation C(τ) = ⟨v(t)·v(t+τ)⟩ of frame velocities (µm²/s²), after the lag-0 "
        "Brownian spike, and D(τ) = (1/3)∫₀^τ C:",
        "runs",
        "C first < 0 at (s)",
        "least C (lag)",
        "peak of D(τ) (lag)",
        "D(2 s)",
    )
    for stage, s in res.items():
        for g in s["groups"]:
            v = g["vacf"]
            fn = f"{v['first_negative_lag']:g}" if v["first_negative_lag"] is not None else "never"
            lines.append(
                f"| {_label(stage, g)} | {fn} | {_pm(v['least_c'], '.2f')} ({v['least_c']['lag']:g} s) | "
                f"{_pm(v['running_d_peak'])} ({v['running_d_peak']['lag']:g} s) | {_pm(v['running_d_2s'])} |"
            )
    return "\n".join(lines) + "\n"


def figures(res: dict, fig_dir: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig_dir.mkdir(parents=True, exist_ok=True)
    made = []
    fig, axes = plt.subplots(1, 2, figsize=(11.0, 4.4), layout="constrained")
    panels = ((axes[0], 0.022, ("long_2.2", "box230_2.2")), (axes[1], 0.10, ("long_10", "box230_10")))
    colours = {"long_2.2": "C0", "box230_2.2": "C1", "long_10": "C0", "box230_10": "C1"}
    for ax, phi, stages in panels:
        for stage in stages:
            for g in res.get(stage, {}).get("groups", []):
                lab = f"L = {g['box']:g} µm, {len(g['seeds'])} seed(s)"
                for key, ls, tag in (
                    ("curve_window", "-", f"0.5–{g['window']['until']:g} s"),
                    ("curve_long", "--", f"0.5–{g['duration']:g} s"),
                    ("curve_long_drift_removed", ":", f"0.5–{g['duration']:g} s, drift removed"),
                ):
                    if key not in g:
                        continue
                    c = g[key]
                    x, y, e = (np.asarray(c[k]) for k in ("lags", "value", "err"))
                    ax.plot(x, y, ls, color=colours[stage], label=f"{lab}, {tag}")
                    ax.fill_between(x, y - e, y + e, color=colours[stage], alpha=0.2, lw=0)
        if phi < 0.05:
            ax.axhline(
                reference.leptos_line(phi),
                color="k",
                ls="-.",
                lw=1,
                label="Leptos et al.: D0 + 81.3 φ_v (their D0 0.28)",
            )
        else:
            ax.axhline(22 * 0.34, color="k", ls="-.", lw=1, label="the paper's D_eff/D0 = 22 (10 %), D0 = 0.34")
        ax.set_xscale("log")
        ax.set_xlabel("Δt (s)")
        ax.set_ylabel("⟨Δx²⟩/(2Δt) (µm²/s)")
        ax.set_title(f"φ_v = {100 * phi:g} %", fontsize=9)
        ax.legend(fontsize=6)
    fig.savefig(fig_dir / "d_of_lag.png", dpi=120)
    plt.close(fig)
    made.append("d_of_lag.png")
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    vcol = {"long_2.2": "C0", "box230_2.2": "C1", "long_10": "C2", "box230_10": "C3"}
    for stage, colour in vcol.items():
        for g in res.get(stage, {}).get("groups", []):
            v = g["vacf"]
            lags = np.asarray(v["lags"])
            c = np.asarray(v["c"])
            ax.plot(lags[1:], c[1:], color=colour, label=f"{stage}: L = {g['box']:g} µm")
    ax.axhline(0.0, color="k", lw=0.6)
    ax.set_xscale("log")
    ax.set_xlabel("τ (s)")
    ax.set_ylabel("C(τ) = ⟨v(t)·v(t+τ)⟩ (µm²/s²)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(fig_dir / "vacf.png", dpi=120)
    plt.close(fig)
    made.append("vacf.png")
    return made


def paper_size_keys(res: dict) -> dict:
    """`box_size_check` and `long_time` for docs/reproduction/paper_size.json."""

    def brief(stage, g, key):
        return {
            "scene": stage,
            "box": g["box"],
            "squirmers": g["squirmers"],
            "tracers": g["tracers"],
            "seeds": len(g["seeds"]),
            "duration": g["duration"],
            "skip": SKIP,
            "errors": g["errors"],
            "msd_over_2dt": g[key],
        }

    box = [
        brief(st, g, "d_window")
        for st in ("long_2.2", "box230_2.2", "long_10", "box230_10", "box230_5", "box230_15")
        for g in res.get(st, {}).get("groups", [])
    ]
    long = []
    for st in ("long_2.2", "long_10"):
        for g in res.get(st, {}).get("groups", []):
            b = brief(st, g, "d_long")
            b["msd_over_2dt_drift_removed"] = g["d_long_drift_removed"]
            b["long_time_slope"] = g["late_slopes"]
            b["long_time_slope_drift_removed"] = g["late_slopes_drift_removed"]
            long.append(b)
    return {"box_size_check": box, "long_time": long}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", type=Path)
    ap.add_argument("docs", type=Path)
    ap.add_argument("--no-figures", action="store_true")
    a = ap.parse_args(argv)
    res = collect(a.runs)
    if not res:
        print(f"report: no complete runs under {a.runs}", file=sys.stderr)
        return 2
    a.docs.mkdir(parents=True, exist_ok=True)
    (a.docs / "differences.json").write_text(json.dumps(res, indent=1) + "\n")
    (a.docs / "differences_tables.md").write_text(tables(res))
    ps = a.docs / "paper_size.json"
    if ps.is_file():
        doc = json.loads(ps.read_text())
        doc.update(paper_size_keys(res))
        ps.write_text(json.dumps(doc, indent=2) + "\n")
    if not a.no_figures:
        figures(res, a.docs / "differences")
    print(f"report: {a.docs / 'differences_tables.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
