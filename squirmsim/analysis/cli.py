"""`squirmsim analyze ...`: click group over squirmsim.analysis.tasks.

Mounted by the main CLI as `squirmsim analyze`; also runnable alone
(`python -m squirmsim.analysis.cli`). Several TRAJ files of one scene (seeds) are
pooled. Every subcommand writes CSV tables, figures and its section of
DIR/summary.json. Input errors print one line and exit with status 2.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from pathlib import Path

import click

from . import tasks
from .diffusion import fit_msd
from .msd import scene_msd
from .read import AnalysisError, TrajectoryFile, default_swimmer_species
from .report import merge_summary
from .scene import SeedPool


class AnalyzeError(click.ClickException):
    """One-line error, exit status 2 (bad input, like a usage error)."""

    exit_code = 2


def _errors_as_one_line(f):
    @functools.wraps(f)
    def wrapper(*args, **kwargs):
        try:
            return f(*args, **kwargs)
        except AnalysisError as exc:
            raise AnalyzeError(str(exc)) from None
    return wrapper


def _parse_floats(text: str | None, what: str):
    if text is None:
        return None
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise AnalysisError(f"{what}: expected comma-separated numbers, got {text!r}") from None
    if not values or any(not math.isfinite(v) or v <= 0 for v in values):
        raise AnalysisError(f"{what}: expected positive numbers, got {text!r}")
    return values


def _out_dir(path: str) -> Path:
    out = Path(path)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise AnalysisError(f"cannot create output directory {out}: {exc.strerror}") from None
    return out


def _swimmers(paths, name):
    if name:
        return name
    with TrajectoryFile(paths[0]) as t:
        return default_swimmer_species(t)


@dataclass(frozen=True)
class Pooling:
    """How files are read and pooled: burn-in skipped, errors across tracer blocks or seeds."""

    skip: float = 0.0
    seed_errors: bool = False

    def scene(self, traj, species, blocks) -> SeedPool:
        return SeedPool(traj, species, blocks, self.skip, self.seed_errors)


def pooling_options(f):
    """--skip and --errors, handed to the command as one `pool` argument."""
    @functools.wraps(f)
    def wrapper(*args, skip, errors, **kwargs):
        return f(*args, pool=Pooling(skip, errors == "seeds"), **kwargs)

    wrapper = click.option("--errors", type=click.Choice(["blocks", "seeds"]), default="blocks", show_default=True,
                           help="Standard errors from tracer blocks of every file, or across seeds "
                                "(one block per file; needs >= 2 files).")(wrapper)
    return click.option("--skip", type=click.FloatRange(min=0), default=0.0, show_default=True,
                        help="Discard frames before this time (burn-in), in the files' time unit.")(wrapper)


# Shared options ------------------------------------------------------------------
def traj_args(f, dir_okay=False):
    f = pooling_options(f)
    f = click.argument("traj", nargs=-1, required=True, type=click.Path(dir_okay=dir_okay))(f)
    f = click.option("-o", "--out", "out", default="analysis", show_default=True,
                     help="Output directory (created; summary.json in it is merged).")(f)
    f = click.option("--species", default="tracer", show_default=True, help="Tracer species.")(f)
    f = click.option("--blocks", default=8, show_default=True, type=click.IntRange(1),
                     help="Tracer blocks per file for standard errors.")(f)
    f = click.option("--no-figures", is_flag=True, help="Write tables and summary only.")(f)
    return f


def lag_option(f):
    return click.option("--lags", default=None,
                        help="Comma-separated time lags (multiples of the frame interval). "
                             "Default: 3 log-spaced lags up to a quarter of the run.")(f)


def _scene_and_lags(traj, species, blocks, lags, pool=None):
    scene = (pool or Pooling()).scene(traj, species, blocks)
    try:
        values = _parse_floats(lags, "--lags")
        ks = tasks.default_pdf_frame_lags(scene.min_frames) if values is None else scene.frame_lags(values)
    except Exception:
        scene.close()
        raise
    return scene, ks


@click.group("analyze")
def analyze():
    """Statistics and figures from squirmsim trajectories (H5MD)."""


@analyze.command("pdf")
@traj_args
@lag_option
@click.option("--deff", type=float, default=None, help="D_eff for the rescaled PDF (default: MSD fit).")
@click.option("--bins-per-std", default=8.0, show_default=True, type=click.FloatRange(min=1))
@_errors_as_one_line
def pdf_cmd(traj, out, species, blocks, no_figures, lags, deff, bins_per_std, pool):
    """Displacement PDFs P(Δx, Δt), linear, log and rescaled."""
    out = _out_dir(out)
    scene, ks = _scene_and_lags(traj, species, blocks, lags, pool)
    with scene:
        merge_summary(out, "inputs", tasks.inputs_section(scene))
        if deff is None:
            deff = fit_msd(scene_msd(scene)).d_eff
        pdfs = tasks.compute_pdfs(scene, ks, bins_per_std)
        tasks.run_pdf(scene, out, pdfs, deff, figures_on=not no_figures)
    click.echo(f"pdf: {len(pdfs)} lag(s) -> {out}")


@analyze.command("tails")
@traj_args
@lag_option
@click.option("--from-std", default=3.0, show_default=True, type=click.FloatRange(min=0, min_open=True),
              help="Fit the power law beyond this many standard deviations.")
@click.option("--min-count", default=10, show_default=True, type=click.IntRange(1),
              help="Ignore tail bins with fewer displacements.")
@_errors_as_one_line
def tails_cmd(traj, out, species, blocks, no_figures, lags, from_std, min_count, pool):
    """Power-law tail exponent and the Gaussian + exponential (Leptos) fit."""
    out = _out_dir(out)
    scene, ks = _scene_and_lags(traj, species, blocks, lags, pool)
    with scene:
        merge_summary(out, "inputs", tasks.inputs_section(scene))
        pdfs = tasks.compute_pdfs(scene, ks)
        fits, _ = tasks.run_tails(scene, out, pdfs, from_std, min_count, figures_on=not no_figures)
    for p, f in zip(pdfs, fits):
        click.echo(f"tails: Δt = {p.lag:g}: " + (f"exponent {f.exponent:.3f} ± {f.se_jackknife:.3f}"
                                                 if f else "too few tail displacements"))


@analyze.command("msd")
@traj_args
@click.option("--max-lag", type=float, default=None, help="Longest lag in the table (default: all).")
@click.option("--fit-max-lag", type=float, default=None, help="Longest lag fitted (default: a quarter).")
@_errors_as_one_line
def msd_cmd(traj, out, species, blocks, no_figures, max_lag, fit_max_lag, pool):
    """MSD per direction and pooled (FFT), fit 2 D_eff Δt [1 - exp(-Δt/τ)], local slope."""
    out = _out_dir(out)
    with pool.scene(traj, species, blocks) as scene:
        merge_summary(out, "inputs", tasks.inputs_section(scene))
        _, fit = tasks.run_msd(scene, out, max_lag, fit_max_lag, figures_on=not no_figures)
    click.echo(f"msd: D_eff = {fit.d_eff:.6g} ± {fit.d_eff_se:.2g}, tau = {fit.tau:.4g}")


@analyze.command("kurtosis")
@traj_args
@click.option("--lags", default=None, help="Comma-separated time lags (default: ~30 log-spaced).")
@click.option("--threshold", default=0.1, show_default=True, type=click.FloatRange(min=0, min_open=True),
              help="Gaussian once |excess kurtosis| falls below this.")
@_errors_as_one_line
def kurtosis_cmd(traj, out, species, blocks, no_figures, lags, threshold, pool):
    """Excess kurtosis of Δx against Δt; first lag with |kurtosis| below a threshold."""
    out = _out_dir(out)
    with pool.scene(traj, species, blocks) as scene:
        values = _parse_floats(lags, "--lags")
        ks = None if values is None else scene.frame_lags(values)
        merge_summary(out, "inputs", tasks.inputs_section(scene))
        res = tasks.run_kurtosis(scene, out, ks, threshold, figures_on=not no_figures)
    t = res.gaussian_time(threshold)
    click.echo(f"kurtosis: first |kappa| < {threshold:g} at " + (f"Δt = {t:g}" if t is not None else "no lag"))


@analyze.command("gr")
@traj_args
@click.option("--swimmers", default=None, help="Swimming species (default: the only one).")
@click.option("--r-max", type=float, default=None, help="Largest r (default: half the box edge).")
@click.option("--n-r", default=40, show_default=True, type=click.IntRange(1))
@click.option("--n-theta", default=36, show_default=True, type=click.IntRange(1))
@click.option("--max-frames", default=200, show_default=True, type=click.IntRange(1),
              help="Frames used, evenly strided.")
@_errors_as_one_line
def gr_cmd(traj, out, species, blocks, no_figures, swimmers, r_max, n_r, n_theta, max_frames, pool):
    """Squirmer–tracer pair distribution g(r, θ) in the swimmer frame."""
    out = _out_dir(out)
    pair = tasks.run_pair(list(traj), out, _swimmers(traj, swimmers), species, figures_on=not no_figures,
                          r_max=r_max, n_r=n_r, n_theta=n_theta, max_frames=max_frames, skip=pool.skip)
    click.echo(f"gr: {pair.n_frames} frames -> {out}")


@analyze.command("swimmers")
@traj_args
@click.option("--swimmers", default=None, help="Swimming species (default: the only one).")
@_errors_as_one_line
def swimmers_cmd(traj, out, species, blocks, no_figures, swimmers, pool):
    """Swimmer MSD and polar order |Σp|/N_p against time."""
    out = _out_dir(out)
    name = _swimmers(traj, swimmers)
    tasks.run_swimmers(list(traj), out, name, blocks, figures_on=not no_figures, skip=pool.skip,
                       seed_errors=pool.seed_errors)
    click.echo(f"swimmers: {name} -> {out}")


@analyze.command("sweep")
@functools.partial(traj_args, dir_okay=True)
@click.option("--phi-max", default=0.022, show_default=True, type=click.FloatRange(min=0, min_open=True),
              help="Largest phi_v (fraction) in the dilute linear fit.")
@click.option("--D0", "d0", type=float, default=None, help="Fix D0 instead of fitting it.")
@click.option("--fit-max-lag", type=float, default=None, help="Longest lag of each MSD fit.")
@_errors_as_one_line
def sweep_cmd(traj, out, species, blocks, no_figures, phi_max, d0, fit_max_lag, pool):
    """D_eff against phi_v over several scenes (files of equal phi_v are pooled), or over
    the runs of a `squirmsim sweep` folder (TRAJ = DIR: runs of equal values pooled)."""
    from .sweep import is_sweep_dir

    if any(Path(t).is_dir() for t in traj):
        if len(traj) != 1 or not is_sweep_dir(traj[0]):
            raise AnalysisError(f"{traj[0] if len(traj) == 1 else 'TRAJ'}: give one `squirmsim sweep` "
                                "folder (with sweep.json) or trajectory files")
        out = _out_dir(out)
        points, fits, missing = tasks.run_sweep_dir(traj[0], out, species, phi_max, d0, fit_max_lag, blocks,
                                                    figures_on=not no_figures, skip=pool.skip,
                                                    seed_errors=pool.seed_errors)
        if missing:
            click.echo(f"sweep: {len(missing)} run(s) not complete, left out: "
                       + ", ".join(r.get("name", r["path"]) for r in missing), err=True)
        fitted = [law for _, _, law in fits if law is not None]
        click.echo(f"sweep: {len(points)} scene(s) from {traj[0]}" + "".join(
            f", alpha = {law.alpha:.5g} ± {law.alpha_se:.2g}" for law in fitted))
        return
    out = _out_dir(out)
    points, law = tasks.run_sweep(list(traj), out, species, phi_max, d0, fit_max_lag, blocks,
                                  figures_on=not no_figures, skip=pool.skip, seed_errors=pool.seed_errors)
    if law is None:
        click.echo(f"sweep: {len(points)} scene(s); too few with phi_v <= {phi_max:g} for the dilute fit",
                   err=True)
    else:
        click.echo(f"sweep: {len(points)} scene(s), alpha = {law.alpha:.5g} ± {law.alpha_se:.2g}")


@analyze.command("all")
@traj_args
@lag_option
@click.option("--threshold", default=0.1, show_default=True, type=click.FloatRange(min=0, min_open=True),
              help="Kurtosis threshold for Gaussianity.")
@click.option("--from-std", default=3.0, show_default=True, type=click.FloatRange(min=0, min_open=True))
@click.option("--swimmers", default=None, help="Swimming species (default: the only one, if any).")
@_errors_as_one_line
def all_cmd(traj, out, species, blocks, no_figures, lags, threshold, from_std, swimmers, pool):
    """Everything for one scene: MSD, PDFs, tails, kurtosis, and swimmers and g(r, θ) if any."""
    out = _out_dir(out)
    fig = not no_figures
    scene, ks = _scene_and_lags(traj, species, blocks, lags, pool)
    with scene:
        merge_summary(out, "inputs", tasks.inputs_section(scene))
        _, fit = tasks.run_msd(scene, out, figures_on=fig)
        pdfs = tasks.compute_pdfs(scene, ks)
        _, mixtures = tasks.run_tails(scene, out, pdfs, from_std, figures_on=fig)
        tasks.run_pdf(scene, out, pdfs, fit.d_eff, mixtures, figures_on=fig)
        tasks.run_kurtosis(scene, out, None, threshold, figures_on=fig)
    if swimmers is None:
        with TrajectoryFile(traj[0]) as t:
            found = [s for s in t.species if t.info(s).swimming and t.info(s).has_orientation]
        swimmers = found[0] if len(found) == 1 else None
    if swimmers:
        tasks.run_swimmers(list(traj), out, swimmers, blocks, figures_on=fig, skip=pool.skip,
                           seed_errors=pool.seed_errors)
        tasks.run_pair(list(traj), out, swimmers, species, figures_on=fig, skip=pool.skip)
    click.echo(f"all: D_eff = {fit.d_eff:.6g} ± {fit.d_eff_se:.2g} -> {out}")


main = analyze

if __name__ == "__main__":
    analyze()
