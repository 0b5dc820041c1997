"""`squirmsim analyze ...`: click group over squirmsim.analysis.tasks.

Mounted by the main CLI as `squirmsim analyze`; also runnable alone
(`python -m squirmsim.analysis.cli`). Several TRAJ files of one scene (seeds) are
pooled. Every subcommand writes CSV tables, figures and its section of
DIR/summary.json. `squirmsim analyze FILE...` means `squirmsim analyze all FILE...`.

Errors (bad input, not enough data) print one line, ``squirmsim: error: ...``, exit with
status 2 and leave nothing behind: an output folder the failed command created is
removed. Results that cannot be trusted (ballistic or bound-limited fits, no tail
exponent, no Gaussianity time) are said so on screen ("warning: ...") and on the figure.
"""

from __future__ import annotations

import functools
import math
from pathlib import Path

import click

from . import tasks, transport_cli
from .cliopts import (  # the pieces every subcommand shares
    AnalyzeGroup,
    _errors_as_one_line,
    _out_dir,
    _parse_floats,
    _pm,
    _scene_and_lags,
    _species,
    _swimmers,
    _warn,
    lag_option,
    traj_args,
    until_option,
)
from .diffusion import fit_msd
from .kurtosis import peak_text
from .msd import scene_msd
from .read import AnalysisError, TrajectoryFile
from .tables import merge_summary


@click.group("analyze", cls=AnalyzeGroup)
def analyze():
    """Statistics and figures from squirmsim trajectories (H5MD)."""


@analyze.command("pdf")
@traj_args
@lag_option
@click.option("--deff", type=float, default=None, help="D_eff for the rescaled PDF (default: MSD fit).")
@click.option(
    "--bins-per-std",
    default=8.0,
    show_default=True,
    type=click.FloatRange(min=1),
    help="Histogram bins per standard deviation of each lag's displacements.",
)
@until_option
@_errors_as_one_line
def pdf_cmd(traj, out, species, blocks, no_figures, lags, deff, bins_per_std, pool):
    """Displacement PDFs P(Δx, Δt), linear, log and rescaled."""
    scene, ks = _scene_and_lags(traj, species, blocks, lags, pool)
    with scene:
        _warn("inputs", tasks.input_notes(scene))
        if deff is None:  # rescale by the MSD fit's D_eff where it can be trusted
            full = scene_msd(scene)
            fit = fit_msd(full)
            trusted = fit.finite and not tasks.msd_problems(scene, full, fit)
            deff = fit.d_eff if trusted else None
            if not trusted:
                _warn(
                    "pdf",
                    [
                        "no trusted D_eff from the MSD: the rescaled PDF uses each lag's own "
                        "standard deviation (give --deff to choose)"
                    ],
                )
        pdfs = tasks.compute_pdfs(scene, ks, bins_per_std)
        out = _out_dir(out)
        merge_summary(out, "inputs", tasks.inputs_section(scene))
        tasks.run_pdf(scene, out, pdfs, deff, figures_on=not no_figures)
    click.echo(f"pdf: {len(pdfs)} lag(s) -> {out}")


@analyze.command("tails")
@traj_args
@lag_option
@click.option(
    "--from-std",
    default=3.0,
    show_default=True,
    type=click.FloatRange(min=0, min_open=True),
    help="Fit the power law beyond this many standard deviations.",
)
@click.option(
    "--min-count",
    default=10,
    show_default=True,
    type=click.IntRange(1),
    help="Ignore tail bins with fewer displacements.",
)
@until_option
@_errors_as_one_line
def tails_cmd(traj, out, species, blocks, no_figures, lags, from_std, min_count, pool):
    """Power-law tail exponent and the Gaussian + exponential (Leptos) fit."""
    scene, ks = _scene_and_lags(traj, species, blocks, lags, pool)
    with scene:
        _warn("inputs", tasks.input_notes(scene))
        pdfs = tasks.compute_pdfs(scene, ks)
        out = _out_dir(out)
        merge_summary(out, "inputs", tasks.inputs_section(scene))
        fits, _, problems = tasks.run_tails(scene, out, pdfs, from_std, min_count, figures_on=not no_figures)
        units = scene.units
    _echo_tails(pdfs, fits, problems, units)


@analyze.command("msd")
@traj_args
@click.option(
    "--max-lag", type=float, default=None, help="Longest lag in the table, in the files' time unit (default: all)."
)
@click.option(
    "--fit-max-lag",
    type=float,
    default=None,
    help="Longest lag fitted, in the files' time unit (default: a quarter of the run).",
)
@click.option(
    "--fit-min-lag",
    type=click.FloatRange(min=0),
    default=None,
    help="Also fit a straight line <Δx²> = a + 2 D Δt from this lag to --fit-max-lag, in the files' "
    "time unit: the long-time D, with its block error (default: no line fit).",
)
@click.option(
    "--remove-drift",
    is_flag=True,
    help="Remove each file's own mean tracer drift (x - v t, v in the files' length/time) before the MSD.",
)
@click.option(
    "--reference-D",
    "reference_d",
    default=None,
    help="A reference diffusivity drawn on the D(Δt) = <Δx²>/(2Δt) figure, in the files' length²/time, "
    "or 'leptos' for Leptos et al. 2009's D0 + 81.3 φ_v µm²/s at the files' φ_v.",
)
@click.option(
    "--reference-label", default=None, help="Legend label of --reference-D (default: 'reference' or Leptos's)."
)
@until_option
@_errors_as_one_line
def msd_cmd(
    traj,
    out,
    species,
    blocks,
    no_figures,
    max_lag,
    fit_max_lag,
    fit_min_lag,
    remove_drift,
    reference_d,
    reference_label,
    pool,
):
    """MSD per direction and pooled (FFT), fit 2 D_eff Δt [1 - exp(-Δt/τ)], local slope;
    D(Δt) = <Δx²>/(2Δt) against lag, each file's drift, an optional line fit in a window."""
    with pool.scene(traj, _species(traj, species), blocks) as scene:
        _warn("inputs", tasks.input_notes(scene))
        reference = transport_cli.reference_value(reference_d, reference_label, scene.phi_v())
        out = _out_dir(out)
        fit, problems, drifts, slope = transport_cli.msd_all(
            scene, out, max_lag, fit_max_lag, fit_min_lag, remove_drift, reference, not no_figures
        )
        merge_summary(out, "inputs", tasks.inputs_section(scene))
        units = scene.units
    _echo_msd("msd", fit, problems, units)
    transport_cli.echo_msd_transport("msd", drifts, slope, remove_drift, units)


@analyze.command("kurtosis")
@traj_args
@click.option("--lags", default=None, help="Comma-separated time lags (default: ~30 log-spaced).")
@click.option(
    "--threshold",
    default=0.1,
    show_default=True,
    type=click.FloatRange(min=0, min_open=True),
    help="Gaussian once |excess kurtosis| falls below this.",
)
@until_option
@_errors_as_one_line
def kurtosis_cmd(traj, out, species, blocks, no_figures, lags, threshold, pool):
    """Excess kurtosis of Δx against Δt; first lag with |kurtosis| below a threshold."""
    with pool.scene(traj, _species(traj, species), blocks) as scene:
        _warn("inputs", tasks.input_notes(scene))
        values = _parse_floats(lags, "--lags")
        ks = None if values is None else scene.frame_lags(values)
        out = _out_dir(out)
        merge_summary(out, "inputs", tasks.inputs_section(scene))
        res = tasks.run_kurtosis(scene, out, ks, threshold, figures_on=not no_figures)
        units = scene.units
    _echo_kurtosis(res, threshold, units)


@analyze.command("gr")
@traj_args
@click.option("--swimmers", default=None, help="Swimming species (default: the only one).")
@click.option(
    "--r-max", type=float, default=None, help="Largest r, in the files' length unit (default: half the box edge)."
)
@click.option("--n-r", default=40, show_default=True, type=click.IntRange(1), help="Radial bins up to --r-max.")
@click.option(
    "--n-theta",
    default=36,
    show_default=True,
    type=click.IntRange(1),
    help="Polar-angle bins over 0-180° from the swimming direction.",
)
@click.option(
    "--max-frames", default=200, show_default=True, type=click.IntRange(1), help="Frames used, evenly strided."
)
@_errors_as_one_line
def gr_cmd(traj, out, species, blocks, no_figures, swimmers, r_max, n_r, n_theta, max_frames, pool):
    """Squirmer–tracer pair distribution g(r, θ) in the swimmer frame."""
    species = _species(traj, species)
    swimmers = _swimmers(traj, swimmers)
    with TrajectoryFile(traj[0]) as t:  # checked before anything is written
        t.orientation(swimmers, slice(0, 1))
        t.info(species)
    out = _out_dir(out)
    pair = tasks.run_pair(
        list(traj),
        out,
        swimmers,
        species,
        figures_on=not no_figures,
        r_max=r_max,
        n_r=n_r,
        n_theta=n_theta,
        max_frames=max_frames,
        skip=pool.skip,
    )
    click.echo(f"gr: {pair.n_frames} frames -> {out}")


@analyze.command("swimmers")
@traj_args
@click.option("--swimmers", default=None, help="Swimming species (default: the only one).")
@_errors_as_one_line
def swimmers_cmd(traj, out, species, blocks, no_figures, swimmers, pool):
    """Swimmer MSD and polar order |Σp|/N_p against time."""
    name = _swimmers(traj, swimmers)
    with TrajectoryFile(traj[0]) as t:
        t.orientation(name, slice(0, 1))
    out = _out_dir(out)
    tasks.run_swimmers(
        list(traj), out, name, blocks, figures_on=not no_figures, skip=pool.skip, seed_errors=pool.seed_errors
    )
    click.echo(f"swimmers: {name} -> {out}")


@analyze.command("sweep")
@functools.partial(traj_args, dir_okay=True)
@click.option(
    "--phi-max",
    default=0.022,
    show_default=True,
    type=click.FloatRange(min=0, min_open=True),
    help="Largest phi_v (fraction) in the dilute linear fit.",
)
@click.option(
    "--D0",
    "d0",
    type=float,
    default=None,
    help="Fix D0 (the tracers' diffusivity without swimmers, in the files' length²/time) instead of fitting it.",
)
@click.option("--fit-max-lag", type=float, default=None, help="Longest lag of each MSD fit, in the files' time unit.")
@_errors_as_one_line
def analyze_sweep_cmd(traj, out, species, blocks, no_figures, phi_max, d0, fit_max_lag, pool):
    """D_eff against phi_v over several scenes (files of equal phi_v are pooled), or over
    the runs of a `squirmsim sweep` folder (TRAJ = DIR: runs of equal values pooled)."""
    from .concentration import is_sweep_dir, read_sweep_dir

    if any(Path(t).is_dir() for t in traj):
        if len(traj) != 1 or not is_sweep_dir(traj[0]):
            raise AnalysisError(
                f"{traj[0] if len(traj) == 1 else 'TRAJ'}: give one `squirmsim sweep` "
                "folder (with sweep.json) or trajectory files"
            )
        if species is None:  # the default species of the sweep's first finished run
            _, runs = read_sweep_dir(traj[0])
            done = [r["file"] for r in runs if r["status"] == "done" and Path(r["file"]).is_file()]
            species = _species(done[:1], None) if done else "tracer"
        out = _out_dir(out)
        points, fits, missing = tasks.analyze_sweep_dir(
            traj[0],
            out,
            species,
            phi_max,
            d0,
            fit_max_lag,
            blocks,
            figures_on=not no_figures,
            skip=pool.skip,
            seed_errors=pool.seed_errors,
        )
        if missing:
            click.echo(
                f"sweep: {len(missing)} run(s) not complete, left out: "
                + ", ".join(r.get("name", r["path"]) for r in missing),
                err=True,
            )
        fitted = [law for _, _, law in fits if law is not None]
        with TrajectoryFile(points[0].files[0]) as t:
            units = t.units
        _echo_sweep_points(points, units)
        for fixed, fam, law in fits:
            where = ", ".join(f"{k}={v}" for k, v in fixed.items())
            _echo_dilute(law, fam, phi_max, d0, f"dilute fit{' (' + where + ')' if where else ''}")
        click.echo(
            f"sweep: {len(points)} scene(s) from {traj[0]}"
            + "".join(f", alpha = {_pm(law.alpha, law.alpha_se, units, 'diffusivity')}" for law in fitted)
        )
        return
    species = _species(traj, species)
    out = _out_dir(out)
    points, law = tasks.analyze_sweep_files(
        list(traj),
        out,
        species,
        phi_max,
        d0,
        fit_max_lag,
        blocks,
        figures_on=not no_figures,
        skip=pool.skip,
        seed_errors=pool.seed_errors,
    )
    with TrajectoryFile(traj[0]) as t:
        units = t.units
    _echo_sweep_points(points, units)
    _echo_dilute(law, points, phi_max, d0, "dilute fit")
    if law is None:
        click.echo(f"sweep: {len(points)} scene(s); no dilute fit", err=True)
    else:
        click.echo(f"sweep: {len(points)} scene(s), alpha = {_pm(law.alpha, law.alpha_se, units, 'diffusivity')}")


def _echo_sweep_points(points, units):
    """Each scene's D_eff with the verdict of `analyze msd` on its files."""
    for p in points:
        values = getattr(p, "values", None)
        name = ", ".join(f"{k}={v}" for k, v in values.items()) if values else f"phi_v = {p.phi_v:.6g}"
        click.echo(
            f"sweep: {name}: D_eff = {_pm(p.fit.d_eff, p.fit.d_eff_se, units, 'diffusivity')}"
            + ("  (NOT TRUSTED, see the warnings)" if p.problems else "")
        )
        _warn(f"sweep: {name}", p.problems)


def _echo_dilute(law, points, phi_max, d0, what):
    from .concentration import dilute_fit_problem

    if law is None:
        click.echo(f"sweep: {what}: none: {dilute_fit_problem(points, phi_max, d0)}", err=True)
        return
    if law.phi_untrusted_left_out:
        left = ", ".join(f"{v:.6g}" for v in law.phi_untrusted_left_out)
        _warn(f"sweep: {what}", [f"left out the scenes not trusted: phi_v = {left}"])
    if law.phi_above_max:
        click.echo(
            f"sweep: {what}: scenes above --phi-max {phi_max:g} left out: phi_v = "
            + ", ".join(f"{v:.6g}" for v in law.phi_above_max),
            err=True,
        )


@analyze.command("all")
@traj_args
@lag_option
@click.option(
    "--threshold",
    default=0.1,
    show_default=True,
    type=click.FloatRange(min=0, min_open=True),
    help="Kurtosis threshold for Gaussianity.",
)
@click.option(
    "--from-std",
    default=3.0,
    show_default=True,
    type=click.FloatRange(min=0, min_open=True),
    help="Fit the tails' power law beyond this many standard deviations.",
)
@click.option("--swimmers", default=None, help="Swimming species (default: the only one, if any).")
@_errors_as_one_line
def all_cmd(traj, out, species, blocks, no_figures, lags, threshold, from_std, swimmers, pool):
    """Everything for one scene: MSD, PDFs, tails, kurtosis, and swimmers and g(r, θ) if any."""
    fig = not no_figures
    scene, ks = _scene_and_lags(traj, species, blocks, lags, pool)
    species = scene.species
    if swimmers is None:
        with TrajectoryFile(traj[0]) as t:
            found = [s for s in t.species if t.info(s).swimming and t.info(s).has_orientation]
        swimmers = found[0] if len(found) == 1 and found[0] != species else None
    with scene:
        _warn("inputs", tasks.input_notes(scene))
        full = scene_msd(scene)  # the checks that can refuse come before anything is written
        if not fit_msd(full).finite:
            tasks.run_msd(scene, Path(out), full=full)  # raises "not enough data"
        out = _out_dir(out)
        merge_summary(out, "inputs", tasks.inputs_section(scene))
        _, fit, problems = tasks.run_msd(scene, out, figures_on=fig, full=full)
        pdfs = tasks.compute_pdfs(scene, ks)
        fits, mixtures, tail_problems = tasks.run_tails(scene, out, pdfs, from_std, figures_on=fig)
        tasks.run_pdf(scene, out, pdfs, None if problems else fit.d_eff, mixtures, figures_on=fig)
        res = tasks.run_kurtosis(scene, out, None, threshold, figures_on=fig)
        units = scene.units
    if swimmers:
        tasks.run_swimmers(
            list(traj), out, swimmers, blocks, figures_on=fig, skip=pool.skip, seed_errors=pool.seed_errors
        )
        tasks.run_pair(list(traj), out, swimmers, species, figures_on=fig, skip=pool.skip)
    _echo_msd("msd", fit, problems, units)
    if problems:
        _warn("pdf", ["the rescaled PDF uses each lag's own standard deviation (no trusted D_eff)"])
    _echo_tails(pdfs, fits, tail_problems, units)
    _echo_kurtosis(res, threshold, units)
    click.echo(f"all: {species} -> {out}")


def _echo_msd(what, fit, problems, units):
    tau = f"{fit.tau:.4g}" + (f" {units.of('time')}" if units.of("time") else "")
    if fit.tau_bound == "lower":
        tau = "below the first lag (diffusive at every lag)"
    click.echo(
        f"{what}: D_eff = {_pm(fit.d_eff, fit.d_eff_se, units, 'diffusivity')}, tau = {tau}"
        + ("  (NOT TRUSTED, see the warnings)" if problems else "")
    )
    _warn(what, problems)


def _echo_tails(pdfs, fits, problems, units):
    for p, f, why in zip(pdfs, fits, problems):
        lag = f"{p.lag:g}" + (f" {units.of('time')}" if units.of("time") else "")
        if f:
            se = f" ± {f.se_jackknife:.3f}" if math.isfinite(f.se_jackknife) else " (no error estimate)"
            click.echo(f"tails: Δt = {lag}: exponent {f.exponent:.3f}{se}")
        else:
            click.echo(f"tails: Δt = {lag}: no exponent")
            _warn("tails", [why])


def _echo_kurtosis(res, threshold, units):
    t, status = res.gaussian_time_and_status(threshold)
    tu = units.of("time")
    if t is not None:
        click.echo(
            f"kurtosis: Gaussian again (|kappa| < {threshold:g} after its peak) from Δt = {t:g}"
            + (f" {tu}" if tu else "")
        )
        return
    click.echo("kurtosis: no Gaussianity time")
    _warn(
        "kurtosis",
        [
            {
                "never non-Gaussian": peak_text(res, threshold, tu),
                "not reached": f"kappa has not fallen back below {threshold:g} by the longest lag",
                "no data": "no finite kurtosis (too few displacements)",
            }[status]
        ],
    )


for _cmd in transport_cli.COMMANDS:  # `analyze vacf` and `analyze rescaled`
    analyze.add_command(_cmd)

main = analyze

if __name__ == "__main__":
    analyze()
