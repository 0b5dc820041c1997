"""The transport diagnostics as one call each (compute, write CSV and figures, merge the
summary), as tasks.py does for the other analyses: `analyze vacf`, `analyze rescaled` and
what `analyze msd` adds (each run's drift, D(τ) against lag, the MSD's slope in a window)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from . import transport_figures
from .msd import scene_msd
from .pool import SeedPool
from .rescaled import KS_P_MIN, TAIL3_GAUSSIAN, TAIL_Z_MAX, rescaled_pdfs
from .tables import SUMMARY, merge_summary, write_csv
from .transport import d_of_lag, file_drifts, msd_slope
from .vacf import scene_vacf


def _tag(lag: float) -> str:
    return f"{lag:.6g}".replace(".", "p")


def _section(out: Path, name: str) -> dict:
    path = Path(out) / SUMMARY
    try:
        return json.loads(path.read_text(encoding="utf-8")).get(name, {}) if path.exists() else {}
    except json.JSONDecodeError:
        return {}


# ---------------------------------------------------------------- VACF
def run_vacf(scene: SeedPool, out: Path, max_lag=None, remove_drift=False, figures_on=True):
    """C(τ), C(τ)/C(0), D(τ) = (1/d)∫C and the MSD's local D beside it (d = 3, or 2 in a
    film's plane); returns (vacf, drifts)."""
    drifts = file_drifts(scene)
    v = [d.velocity for d in drifts] if remove_drift else None
    kmax = None if max_lag is None else int(round(max_lag / scene.frame_dt))
    if kmax is None:
        kmax = max(1, (scene.min_frames - 1) // 4)
    res = scene_vacf(scene, kmax, drifts=v)
    msd = scene_msd(scene, min(kmax + 1, scene.min_frames - 1), drifts=v)
    dims = len(msd.axes)
    m_all = dims * msd.pooled  # <|dr|^2> over the pooled directions
    d_msd = np.full(len(res.lags), np.nan)  # central difference [M(n+1) - M(n-1)] / (4 dims Δ)
    n = np.arange(1, min(len(res.lags), len(m_all) - 1))
    d_msd[n] = (m_all[n + 1] - m_all[n - 1]) / (4.0 * dims * scene.frame_dt)
    c, c_se = res.c()
    r, r_se = res.normalised()
    d, d_se = res.d_running()
    pd = res.per_direction
    write_csv(
        out / "vacf.csv",
        {
            "lag": res.lags,
            "c": c,
            "c_se": c_se,
            "c_x": pd[:, 0],
            "c_y": pd[:, 1],
            "c_z": pd[:, 2],
            "c_over_c0": r,
            "c_over_c0_se": r_se,
            "d_running": d,
            "d_running_se": d_se,
            "d_msd_local": d_msd,
        },
        f"c = <v(t).v(t+lag)> over {'/'.join('xyz'[a] for a in res.axes)}, v = frame-to-frame velocity; "
        f"d_running = (1/{dims}) trapezoid integral of c from 0 to lag; "
        f"d_msd_local = [<dr^2>(lag+dt) - <dr^2>(lag-dt)] / ({4 * dims} dt); se: block jackknife"
        + ("; each file's mean drift removed" if remove_drift else ""),
    )
    files = ["vacf.csv"]
    if figures_on:
        files += transport_figures.plot_vacf(res, d_msd, out, scene.units)
    i_min = int(np.argmin(c[1:])) + 1 if len(c) > 1 else 0
    merge_summary(
        out,
        "vacf",
        {
            "c0": c[0],
            "c0_se": c_se[0],
            "min_c": c[i_min],
            "min_c_se": c_se[i_min],
            "lag_of_min_c": res.lags[i_min],
            "d_running_peak": float(np.nanmax(d)),
            "lag_of_d_running_peak": float(res.lags[int(np.nanargmax(d))]),
            "d_running_last": d[-1],
            "d_running_last_se": d_se[-1],
            "max_lag": res.lags[-1],
            "drift_removed": bool(remove_drift),
            "drift_per_file": [x.to_dict() for x in drifts],
            "files": files,
        },
    )
    return res, drifts


# ---------------------------------------------------------------- MSD additions
def run_msd_transport(
    scene: SeedPool,
    out: Path,
    full,
    table,
    drifts,
    drift_removed=False,
    fit_min_lag=None,
    fit_max_lag=None,
    reference=None,
    figures_on=True,
):
    """Merged into the `msd` section: each file's drift, D(τ) against lag (table, figure) at
    the lags of ``table`` (the MSD of msd.csv), and the slope D of ``full`` (all lags) over
    [fit_min_lag, fit_max_lag] when fit_min_lag is given."""
    lags, d, d_se = d_of_lag(table)
    write_csv(
        out / "msd_d_of_lag.csv",
        {"lag": lags, "d": d, "d_se": d_se},
        f"d = <dx^2>/(2 lag) per direction, {'/'.join('xyz'[a] for a in table.axes)} pooled; se: block jackknife"
        + ("; each file's mean drift removed" if drift_removed else ""),
    )
    slope = None
    if fit_min_lag is not None:
        top = fit_max_lag if fit_max_lag is not None else max(1, (len(full.lags) - 1) // 4) * scene.frame_dt
        slope = msd_slope(full, fit_min_lag, top)
    files = ["msd_d_of_lag.csv"]
    if figures_on:
        files += transport_figures.plot_d_of_lag(lags, d, d_se, out, scene.units, slope, reference)
    section = _section(out, "msd")
    section.update(
        {
            "drift_removed": bool(drift_removed),
            "drift_per_file": [x.to_dict() for x in drifts],
            "slope_fit": slope.to_dict() if slope else None,
            "reference_d": {"value": reference[0], "label": reference[1]} if reference else None,
            "files": list(section.get("files", [])) + files,
        }
    )
    merge_summary(out, "msd", section)
    return slope


# ---------------------------------------------------------------- rescaled PDFs
def run_rescaled(scene: SeedPool, out: Path, frame_lags, d_eff: float, d_source: str, figures_on=True, notes=()):
    results = rescaled_pdfs(scene, frame_lags, d_eff)
    rows = [r.row() for r in results]
    cols = {k: [row[k] for row in rows] for k in rows[0] if k != "drift_removed"}
    write_csv(
        out / "rescaled.csv",
        cols,
        f"u = (dx - <dx>)/(2 D_eff lag)^(1/2), D_eff = {d_eff:.6g} ({d_source}), x/y/z pooled; Gaussian: "
        f"variance 1, tail3 = P(|u|>3) = {TAIL3_GAUSSIAN:.4f}; ks/l1: distances to the unit Gaussian with the "
        f"null (Gaussian-noise) mean, sd and p from a multiplier bootstrap over tracer blocks; gaussian = "
        f"ks_p >= {KS_P_MIN:g} and |tail3_z| <= {TAIL_Z_MAX:g}",
    )
    files = ["rescaled.csv"]
    for r in results:
        u, p, e = r.density()
        name = f"rescaled_pdf_lag_{_tag(r.lag)}.csv"
        write_csv(
            out / name,
            {"u_lo": r.edges[:-1], "u_hi": r.edges[1:], "u": u, "density": p, "density_err": e},
            f"lag {r.lag:g} ({r.frame_lag} frames), {r.n} displacements; {int(r.counts[:, 0].sum())} below "
            f"u = {r.edges[0]:g} and {int(r.counts[:, -1].sum())} above {r.edges[-1]:g} not binned",
        )
        files.append(name)
    if figures_on:
        files += transport_figures.plot_rescaled(results, out, scene.units, notes)
    merge_summary(
        out,
        "rescaled",
        {
            "d_eff": d_eff,
            "d_eff_source": d_source,
            "gaussian_tail3": TAIL3_GAUSSIAN,
            "criterion": f"Gaussian unless ks_p < {KS_P_MIN:g} or |tail3_z| > {TAIL_Z_MAX:g}",
            "lags": rows,
            "files": files,
        },
    )
    return results
