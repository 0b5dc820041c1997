"""Each analysis as one call: compute, write its CSV tables and figures, merge its summary.

The click layer (cli.py) only parses options and calls these, so they can be
used from Python as well.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from . import figures, reference
from .concentration import sweep, sweep_dir
from .diffusion import fit_msd, langevin_msd
from .kurtosis import default_frame_lags, kurtosis_vs_lag
from .msd import local_slope, msd_problems, scene_msd
from .pair import pair_distribution
from .pdf import displacement_pdfs, gaussian_density
from .polar import pooled_polar_order
from .pool import SeedPool
from .read import AnalysisError, TrajectoryFile
from .tables import merge_summary, write_csv
from .tails import fit_mixture, fit_power_law_tail, tail_fit_problem


def _pooled_names(axes) -> str:
    """'x, y, z', or 'x, y' in a film (read.diffusion_axes)."""
    return ", ".join("xyz"[a] for a in axes)


def _tag(lag: float) -> str:
    return f"{lag:.6g}".replace(".", "p")


def inputs_section(scene: SeedPool) -> dict:
    return {
        "files": scene.paths,
        "species": scene.species,
        "count": scene.counts,
        "n_frames": scene.n_frames,
        "frame_interval": scene.frame_dt,
        "box": scene.info.box.tolist(),
        "phi_v": scene.phi_v(),
        "n_blocks": scene.n_blocks,
        "skip": scene.skip,
        "until": getattr(scene, "until", None),
        "errors": "seeds" if scene.seed_errors else "tracer blocks",
        "units": {"length": scene.units.length, "time": scene.units.time},
        "off_cadence_frames_left_out": scene.dropped,
    }


def input_notes(scene: SeedPool) -> list[str]:
    """What the user should know about the inputs (printed by the CLI)."""
    out = []
    for path, n in zip(scene.paths, scene.dropped):
        if n:
            out.append(
                f"{path}: the last frame is off the output cadence (the run's steps are not "
                f"a multiple of output.every); the {scene.n_frames[scene.paths.index(path)]} "
                f"evenly spaced frames before it are used"
            )
    return out


# ---------------------------------------------------------------- MSD
def run_msd(
    scene: SeedPool, out: Path, max_lag=None, fit_max_lag=None, figures_on=True, full=None, drift_removed=False
):
    """(msd, fit, problems); not enough data for a fit is an AnalysisError (nothing written).
    ``full``: the scene's MSD if already computed (``drift_removed``: with each file's drift taken out)."""
    full = scene_msd(scene) if full is None else full
    fit = fit_msd(full, fit_max_lag)  # fitted range independent of the table's
    if not fit.finite:
        raise AnalysisError(
            f"not enough data for the MSD fit of {scene.species!r}: "
            f"{scene.min_frames} frames (the fit needs lags up to a quarter of the run; "
            f"at least 9 frames)"
        )
    problems = msd_problems(scene, full, fit, drift_removed)
    msd = full if max_lag is None else full.truncated(int(round(max_lag / scene.frame_dt)))
    slope = local_slope(msd.lags, msd.pooled)
    n_blocks = len(msd.block_counts)
    per_block = msd.block_pooled()
    block_mean = per_block[:, :-1] / per_block[:, -1:]
    se = block_mean.std(axis=0, ddof=1) / math.sqrt(n_blocks) if n_blocks > 1 else np.full(len(msd.lags), np.nan)
    pd = msd.per_direction
    write_csv(
        out / "msd.csv",
        {
            "lag": msd.lags,
            "msd_x": pd[:, 0],
            "msd_y": pd[:, 1],
            "msd_z": pd[:, 2],
            "msd": msd.pooled,
            "msd_se": se,
            "local_slope": slope,
            "fit": langevin_msd(msd.lags, fit.d_eff, fit.tau),
        },
        f"msd = <dx^2> per direction averaged over {_pooled_names(msd.axes)}; "
        f"msd_se from {'seeds' if scene.seed_errors else 'tracer blocks'}"
        + ("; each file's mean drift removed (x - v t)" if drift_removed else ""),
    )
    files = ["msd.csv"]
    if figures_on:
        files += figures.plot_msd(msd, fit, out, scene.phi_v(), units=scene.units, problems=problems)
    section = {
        **fit.to_dict(),
        "slope_first_lag": slope[1] if len(slope) > 1 else None,
        "slope_last_lag": slope[-1],
        "max_lag": msd.lags[-1],
        "trusted": not problems,
        "warnings": problems,
        "files": files,
    }
    merge_summary(out, "msd", section)
    return msd, fit, problems


# ---------------------------------------------------------------- PDFs and tails
def default_pdf_frame_lags(n_frames: int) -> np.ndarray:
    top = max(1, (n_frames - 1) // 4)
    return np.unique(np.round(np.geomspace(1, top, 3)).astype(np.int64))


def compute_pdfs(scene: SeedPool, frame_lags, bins_per_std=8.0):
    return displacement_pdfs(scene, frame_lags, bins_per_std=bins_per_std)


def run_pdf(scene: SeedPool, out: Path, pdfs, d_eff=None, mixtures=None, figures_on=True):
    files = []
    per_lag = []
    for p in pdfs:
        name = f"pdf_lag_{_tag(p.lag)}.csv"
        cols = {
            "x_lo": p.bins.edges[:-1],
            "x_hi": p.bins.edges[1:],
            "x": p.bins.centers,
            "count": p.pooled_counts,
            "density": p.density,
            "density_err": p.density_err,
            "gaussian_same_variance": gaussian_density(p.bins.centers, p.std**2),
        }
        if d_eff is not None and d_eff > 0:
            u, y, e = p.rescaled(d_eff)
            cols.update({"x_rescaled": u, "density_rescaled": y, "density_rescaled_err": e})
        pooled = _pooled_names(scene.axes)
        write_csv(out / name, cols, f"lag {p.lag:g} ({p.frame_lag} frames), {p.n} displacements, {pooled} pooled")
        files.append(name)
        per_lag.append(
            {
                "lag": p.lag,
                "frame_lag": p.frame_lag,
                "n": p.n,
                "mean": p.mean,
                "std": p.std,
                "drift_removed": p.drift.tolist(),
                "variance_over_2dt": p.std**2 / (2 * p.lag),
                "csv": name,
            }
        )
    if figures_on:
        files += figures.plot_pdfs(pdfs, out, d_eff, mixtures, units=scene.units)
    merge_summary(out, "pdf", {"lags": per_lag, "d_eff_rescaling": d_eff, "files": files})


def run_tails(scene: SeedPool, out: Path, pdfs, from_std=3.0, min_count=10, figures_on=True):
    fits, mixtures, per_lag, files, problems = [], [], [], [], []
    ref = reference.load()
    for p in pdfs:
        fit = fit_power_law_tail(p, from_std, min_count)
        mix = fit_mixture(p)
        fits.append(fit)
        problems.append(None if fit else tail_fit_problem(p, from_std, min_count))
        mixtures.append(mix)
        name = f"tails_lag_{_tag(p.lag)}.csv"
        counts = p.tail_counts.sum(axis=0)
        write_csv(
            out / name,
            {
                "absx_lo": p.tail_bins.edges[:-1],
                "absx_hi": p.tail_bins.edges[1:],
                "absx": p.tail_bins.centers,
                "count": counts,
                "density": p.tail_density(),
                "density_err": p.tail_density(np.sqrt(counts)),
            },
            f"lag {p.lag:g}: P(dx) at |dx|, both signs pooled",
        )
        files.append(name)
        per_lag.append(
            {
                "lag": p.lag,
                "power_law": fit.to_dict() if fit else None,
                "power_law_problem": problems[-1],
                "mixture": mix.to_dict(),
                "csv": name,
            }
        )
    if figures_on:
        files += figures.plot_tails(pdfs, fits, out, guide_from_std=from_std, units=scene.units, problems=problems)
    merge_summary(
        out,
        "tails",
        {
            "from_std": from_std,
            "min_count": min_count,
            "lags": per_lag,
            "files": files,
            "reference_exponent": ref["delmotte_tails"]["exponent"],
            "reference_source": reference.cite(ref["delmotte_tails"]),
        },
    )
    return fits, mixtures, problems


# ---------------------------------------------------------------- kurtosis
def run_kurtosis(scene: SeedPool, out: Path, frame_lags=None, threshold=0.1, figures_on=True):
    ks = default_frame_lags(scene.min_frames) if frame_lags is None else frame_lags
    res = kurtosis_vs_lag(scene, ks)
    write_csv(
        out / "kurtosis.csv",
        {
            "lag": res.lags,
            "frame_lag": res.frame_lags,
            "kurtosis": res.kurtosis,
            "kurtosis_se": res.kurtosis_se,
            "msd": res.msd,
            "n": res.n_samples,
        },
        f"excess kurtosis of dx (each direction centred, {_pooled_names(scene.axes)} pooled); se: block jackknife",
    )
    files = ["kurtosis.csv"]
    if figures_on:
        files += figures.plot_kurtosis(res, threshold, out, scene.phi_v(), units=scene.units)
    ref_t = reference.gaussian_time_for(scene.phi_v())
    t_g, status = res.gaussian_time_and_status(threshold)
    merge_summary(
        out,
        "kurtosis",
        {
            "threshold": threshold,
            "gaussian_time": t_g,
            "gaussian_time_status": status,
            "gaussian_time_definition": "first lag after the kurtosis peak with |kappa| < threshold",
            "reference_gaussian_time": ref_t,
            "reference_source": reference.cite(reference.load()["thiffeault2014_gaussian_time"]) if ref_t else None,
            "files": files,
        },
    )
    return res


# ---------------------------------------------------------------- swimmers
def run_pair(paths, out: Path, swimmers: str, tracers: str, figures_on=True, skip=0.0, **kw):
    SeedPool(paths, tracers, skip=skip).close()  # refuses files of different scenes, as the other analyses do
    pair = pair_distribution(paths, swimmers, tracers, skip=skip, **kw)
    r = np.repeat(0.5 * (pair.r_edges[:-1] + pair.r_edges[1:]), len(pair.theta_edges) - 1)
    th = np.tile(0.5 * (pair.theta_edges[:-1] + pair.theta_edges[1:]), len(pair.r_edges) - 1)
    write_csv(
        out / "pair_distribution.csv",
        {"r": r, "theta": th, "count": pair.counts.ravel(), "g": pair.g.ravel(), "g_err": pair.g_err.ravel()},
        "theta in radians from the swimmer's orientation; g normalised by the uniform tracer density",
    )
    files = ["pair_distribution.csv"]
    if figures_on:
        with TrajectoryFile(paths[0]) as t:
            files += figures.plot_pair(pair, out, units=t.units)
    outside = pair.r_edges[:-1] >= pair.exclusion_radius
    merge_summary(
        out,
        "gr",
        {
            "swimmers": swimmers,
            "tracers": tracers,
            "n_frames": pair.n_frames,
            "r_max": pair.r_edges[-1],
            "exclusion_radius": pair.exclusion_radius,
            "swimmer_radius": pair.swimmer_radius,
            "g_mean_outside_exclusion": float(pair.counts[outside].sum() / pair.expected[outside].sum())
            if outside.any()
            else None,
            "files": files,
        },
    )
    return pair


def run_swimmers(paths, out: Path, swimmers: str, blocks_per_file=8, figures_on=True, skip=0.0, seed_errors=False):
    with SeedPool(paths, swimmers, blocks_per_file, skip, seed_errors) as scene:
        msd = scene_msd(scene)
        n_swimmers = scene.info.count
        units = scene.units
    slope = local_slope(msd.lags, msd.pooled)
    write_csv(out / "swimmer_msd.csv", {"lag": msd.lags, "msd": msd.pooled, "local_slope": slope})
    times, order, se, _ = pooled_polar_order(paths, swimmers, skip)
    write_csv(out / "polar_order.csv", {"time": times, "polar_order": order, "polar_order_se": se})
    files = ["swimmer_msd.csv", "polar_order.csv"]
    if figures_on:
        files += figures.plot_swimmer_msd(msd, slope, out, units=units)
        files += figures.plot_polar_order(times, order, se, out, n_swimmers, units=units)
    half = slope[len(slope) // 2 :]
    merge_summary(
        out,
        "swimmers",
        {
            "species": swimmers,
            "count": n_swimmers,
            "skip": skip,
            "msd_slope_median_second_half": float(np.nanmedian(half)) if np.any(np.isfinite(half)) else None,
            "polar_order_initial": order[0],
            "polar_order_final": order[-1],
            "polar_order_mean": order.mean(),
            "random_orientation_level": 1 / math.sqrt(n_swimmers),
            "reference": reference.load()["delmotte_swimmers"]["note"],
            "files": files,
        },
    )


# ---------------------------------------------------------------- sweep
_TRUST_NOTE = (
    "trusted = False: D_eff is not a diffusivity here (the reasons in warnings, separated by |, as analyze msd "
    "gives them); the dilute fit leaves such scenes out"
)


def _trust_columns(points) -> dict:
    return {
        "trusted": [p.trusted for p in points],
        "warnings": [" | ".join(p.problems) for p in points],
    }


def analyze_sweep_files(
    paths,
    out: Path,
    species="tracer",
    phi_max=0.022,
    d0=None,
    fit_max_lag=None,
    blocks_per_file=8,
    figures_on=True,
    skip=0.0,
    seed_errors=False,
):
    points, law = sweep(paths, species, fit_max_lag, blocks_per_file, phi_max, d0, skip, seed_errors)
    write_csv(
        out / "sweep.csv",
        {
            "phi_v": [p.phi_v for p in points],
            "n_files": [len(p.files) for p in points],
            "d_eff": [p.fit.d_eff for p in points],
            "d_eff_se": [p.fit.d_eff_se for p in points],
            "tau": [p.fit.tau for p in points],
            "tau_se": [p.fit.tau_se for p in points],
            **_trust_columns(points),
        },
        _TRUST_NOTE,
    )
    files = ["sweep.csv"]
    if figures_on:
        with TrajectoryFile(paths[0]) as t:
            files += figures.plot_sweep(points, law, out, units=t.units)
    lep = reference.load()["leptos2009_dilute_law"]
    merge_summary(
        out,
        "sweep",
        {
            "species": species,
            "scenes": [p.to_dict() for p in points],
            "skip": skip,
            "errors": "seeds" if seed_errors else "tracer blocks",
            "dilute_fit": law.to_dict() if law else None,
            "reference_alpha": lep["alpha"],
            "reference_D0": lep["D0"],
            "reference_source": reference.cite(lep),
            "files": files,
        },
    )
    return points, law


def analyze_sweep_dir(
    folder,
    out: Path,
    species="tracer",
    phi_max=0.022,
    d0=None,
    fit_max_lag=None,
    blocks_per_file=8,
    figures_on=True,
    skip=0.0,
    seed_errors=False,
):
    """D_eff of every scene of a `squirmsim sweep` folder (seeds pooled), the dilute law
    within each family of scenes that differ only in the keys that change phi_v."""
    points, fits, record, missing = sweep_dir(
        folder, species, fit_max_lag, blocks_per_file, phi_max, d0, skip, seed_errors
    )
    keys = list(record.get("vary", {})) or sorted({k for p in points for k in p.values})
    cols = {k: [str(p.values.get(k)) for p in points] for k in keys}
    cols.update(
        {
            "phi_v": [p.phi_v for p in points],
            "n_seeds": [len(p.files) for p in points],
            "d_eff": [p.fit.d_eff for p in points],
            "d_eff_se": [p.fit.d_eff_se for p in points],
            "tau": [p.fit.tau for p in points],
            "tau_se": [p.fit.tau_se for p in points],
            **_trust_columns(points),
        }
    )
    write_csv(
        out / "sweep.csv",
        cols,
        f"runs of {folder}: seeds pooled; errors from "
        + ("seeds" if seed_errors else "tracer blocks")
        + (f"; frames before {skip:g} skipped" if skip else "")
        + "; "
        + _TRUST_NOTE,
    )
    files = ["sweep.csv"]
    if figures_on and len(fits) == 1:
        files += figures.plot_sweep(fits[0][1], fits[0][2], out)
    lep = reference.load()["leptos2009_dilute_law"]
    merge_summary(
        out,
        "sweep",
        {
            "species": species,
            "folder": str(folder),
            "vary": record.get("vary", {}),
            "skip": skip,
            "errors": "seeds" if seed_errors else "tracer blocks",
            "scenes": [p.to_dict() for p in points],
            "dilute_fits": [
                {"shared_values": fixed, "phi_v": [p.phi_v for p in fam], "fit": law.to_dict() if law else None}
                for fixed, fam, law in fits
            ],
            "dilute_fit": fits[0][2].to_dict() if len(fits) == 1 and fits[0][2] else None,
            "runs_not_complete": [r.get("name", r["path"]) for r in missing],
            "reference_alpha": lep["alpha"],
            "reference_D0": lep["D0"],
            "reference_source": reference.cite(lep),
            "files": files,
        },
    )
    return points, fits, missing
