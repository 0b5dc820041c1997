"""`squirmsim analyze vacf` and `squirmsim analyze rescaled`, and what `analyze msd` adds
(drift per file, --remove-drift, D(Δt) figure, --fit-min-lag line fit, --reference-D).

Registered on the `analyze` group by cli.py; uses the shared options and error handling
of cliopts.py, so these commands behave as the others (one-line errors, exit 2, units).
"""

from __future__ import annotations

import math

import click

from . import reference as _reference
from . import tasks, transport_tasks
from .cliopts import _errors_as_one_line, _out_dir, _parse_floats, _pm, _species, _warn, traj_args, until_option
from .diffusion import fit_msd
from .msd import scene_msd
from .read import AnalysisError
from .tables import merge_summary
from .transport import file_drifts

DEFAULT_RESCALED_LAGS = "0.06,0.12,0.3,0.6,1,2"


# ---------------------------------------------------------------- msd additions
def reference_value(text, label, phi_v):
    """--reference-D: (value, label) or None; 'leptos' is D0 + 81.3 φ_v µm²/s at φ_v."""
    if text is None:
        if label is not None:
            raise AnalysisError("--reference-label: give --reference-D too")
        return None
    if text.strip().lower() == "leptos":
        lep = _reference.load()["leptos2009_dilute_law"]
        default = f"Leptos et al. 2009: {lep['D0']:g} + {lep['alpha']:g} φ_v µm²/s at φ_v = {100 * phi_v:.3g} %"
        return float(_reference.leptos_line(phi_v)), label or default
    try:
        value = float(text)
    except ValueError:
        raise AnalysisError(f"--reference-D: expected a number or 'leptos', got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise AnalysisError(f"--reference-D: expected a positive diffusivity, got {text!r}")
    return value, label or "reference"


def msd_all(scene, out, max_lag, fit_max_lag, fit_min_lag, remove_drift, reference, figures_on):
    """`analyze msd`: the MSD (each file's drift removed if asked), its fit, and the additions."""
    drifts = file_drifts(scene)
    full = scene_msd(scene, drifts=[d.velocity for d in drifts] if remove_drift else None)
    table, fit, problems = tasks.run_msd(
        scene, out, max_lag, fit_max_lag, figures_on=figures_on, full=full, drift_removed=remove_drift
    )
    slope = transport_tasks.run_msd_transport(
        scene, out, full, table, drifts, remove_drift, fit_min_lag, fit_max_lag, reference, figures_on
    )
    return fit, problems, drifts, slope


def _vec(v, se):
    return "(" + ", ".join(f"{x:.4g} ± {e:.2g}" if math.isfinite(e) else f"{x:.4g}" for x, e in zip(v, se)) + ")"


def echo_msd_transport(what, drifts, slope, removed, units):
    u = units.of("velocity")
    for d in drifts:
        click.echo(
            f"{what}: drift of {d.path}: {_vec(d.velocity, d.velocity_se)}{' ' + u if u else ' (scene units)'}"
            + (" (removed)" if removed else "")
        )
    if slope is not None:
        tu = units.of("time")
        click.echo(
            f"msd: line fit over Δt = {slope.min_lag:g} .. {slope.max_lag:g}{' ' + tu if tu else ''}: "
            f"D = {_pm(slope.d, slope.d_se, units, 'diffusivity')}"
        )


# ---------------------------------------------------------------- vacf
@click.command("vacf")
@traj_args
@click.option(
    "--max-lag",
    type=click.FloatRange(min=0, min_open=True),
    default=None,
    help="Longest lag τ of C(τ), in the files' time unit (default: a quarter of the run).",
)
@click.option(
    "--remove-drift",
    is_flag=True,
    help="Subtract each file's own mean tracer velocity (files' length/time) from its velocities first.",
)
@until_option
@_errors_as_one_line
def vacf_cmd(traj, out, species, blocks, no_figures, max_lag, remove_drift, pool):
    """Velocity autocorrelation C(τ) = <v(t)·v(t+τ)> of frame-to-frame velocities, and
    D(τ) = (1/3)∫₀^τ C beside the MSD's local D (they agree: discrete Green–Kubo); in a
    film the plane's two directions, (1/2)∫₀^τ C."""
    with pool.scene(traj, _species(traj, species), blocks) as scene:
        _warn("inputs", tasks.input_notes(scene))
        if max_lag is not None:
            scene.frame_lags([max_lag])  # a multiple of the frame interval, shorter than the run
        out = _out_dir(out)
        merge_summary(out, "inputs", tasks.inputs_section(scene))
        res, drifts = transport_tasks.run_vacf(scene, out, max_lag, remove_drift, figures_on=not no_figures)
        units = scene.units
    c, c_se = res.c()
    d, d_se = res.d_running()
    i = int(c[1:].argmin()) + 1 if len(c) > 1 else 0
    tu, vu = units.of("time"), units.of("velocity")
    cu = f" ({vu})²" if vu else " (scene units)"
    click.echo(
        f"vacf: C(0) = {c[0]:.6g} ± {c_se[0]:.2g}{cu}; most negative C = "
        f"{c[i]:.4g} ± {c_se[i]:.2g}{cu} at τ = {res.lags[i]:g}{' ' + tu if tu else ''}; "
        f"(1/{len(res.axes)})∫C to τ = {res.lags[-1]:g}{' ' + tu if tu else ''}: "
        f"{_pm(d[-1], d_se[-1], units, 'diffusivity')}"
    )
    echo_msd_transport("vacf", drifts, None, remove_drift, units)
    click.echo(f"vacf: {len(res.lags)} lags -> {out}")


# ---------------------------------------------------------------- rescaled
@click.command("rescaled")
@traj_args
@click.option(
    "--lags",
    default=DEFAULT_RESCALED_LAGS,
    show_default=True,
    help="Comma-separated time lags Δt, in the files' time unit (multiples of the frame interval).",
)
@click.option(
    "--D",
    "d_given",
    type=click.FloatRange(min=0, min_open=True),
    default=None,
    help="D_eff of the rescaling u = Δx/(2 D_eff Δt)^(1/2), in the files' length²/time (default: the MSD fit's).",
)
@until_option
@_errors_as_one_line
def rescaled_cmd(traj, out, species, blocks, no_figures, lags, d_given, pool):
    """PDFs of u = Δx/(2 D_eff Δt)^(1/2) on the unit Gaussian (the paper's Gaussianity test),
    with per-lag distances: tail mass beyond 3, Kolmogorov and L1, against Gaussian noise."""
    with pool.scene(traj, _species(traj, species), blocks) as scene:
        _warn("inputs", tasks.input_notes(scene))
        ks = scene.frame_lags(_parse_floats(lags, "--lags"))
        notes = []
        if d_given is None:
            full = scene_msd(scene)
            fit = fit_msd(full)
            if not fit.finite:
                raise AnalysisError(
                    f"not enough data for the MSD fit that gives D_eff; give --D ({scene.min_frames} frames)"
                )
            problems = tasks.msd_problems(scene, full, fit)
            d_eff, source = fit.d_eff, f"MSD fit to {fit.fit_max_lag:g}, ± {fit.d_eff_se:.2g}"
            if problems:
                notes = [f"D_eff from an MSD fit that is not trusted ({problems[0]}); give --D to choose"]
        else:
            d_eff, source = d_given, "--D"
        out = _out_dir(out)
        merge_summary(out, "inputs", tasks.inputs_section(scene))
        results = transport_tasks.run_rescaled(scene, out, ks, d_eff, source, not no_figures, notes)
        units = scene.units
    _warn("rescaled", notes)
    tu = units.of("time")
    click.echo(f"rescaled: D_eff = {units.value(d_eff, 'diffusivity')} ({source})")
    for r in results:
        verdict = {True: "Gaussian", False: "NOT Gaussian", None: "no verdict (no errors)"}[r.gaussian]
        click.echo(
            f"rescaled: Δt = {r.lag:g}{' ' + tu if tu else ''}: <u²> = {r.variance:.3f} ± {r.variance_se:.2g}, "
            f"P(|u|>3) = {r.tail3:.4f} ± {r.tail3_se:.2g} (z = {r.tail3_z:+.1f}), "
            f"KS = {r.ks:.4f} (noise {r.ks_null_mean:.4f} ± {r.ks_null_sd:.2g}, p = {r.ks_p:.3g}), "
            f"L1 = {r.l1:.4f} (noise {r.l1_null_mean:.4f}), "
            f"excess kurtosis = {r.kurtosis:.3g} ± {r.kurtosis_se:.2g}: {verdict}"
        )
    click.echo(f"rescaled: {len(results)} lag(s) -> {out}")


COMMANDS = (vacf_cmd, rescaled_cmd)
