"""Figures of the transport diagnostics: VACF and its running integral, D(τ) against lag,
rescaled PDFs with their distance to the unit Gaussian. Same style as figures.py."""

from __future__ import annotations

import math

import numpy as np

from .figures import NO_UNITS, _figure, _log_ticks, _warn, save
from .pdf import gaussian_density
from .rescaled import TAIL3_GAUSSIAN


def _tu(units):
    u = units.of("time")
    return f" {u}" if u else ""


def plot_vacf(res, d_msd, out_dir, units=NO_UNITS, notes=()) -> list[str]:
    """C(τ)/C(0) and D(τ) = (1/d)∫C beside the MSD's local D (central differences); d = 3,
    or 2 in a film's plane."""
    fig, (ax, ax2) = _figure(1, 2)
    t = res.lags
    r, r_se = res.normalised()
    ax.fill_between(t, r - r_se, r + r_se, color="0.8", lw=0)
    ax.plot(t, r, "k-", lw=1, label="C(τ)/C(0)")
    ax.axhline(0, color="0.4", lw=0.6)
    top = max(float(np.nanmax(np.abs(r[1:]))) if len(r) > 1 else 0.1, 0.05)
    ax.set_ylim(-1.3 * top, max(1.05, 1.3 * top) if len(r) < 3 else 1.3 * top)
    ax.set_xlabel(units.label("τ", "time"))
    ax.set_ylabel("C(τ)/C(0) (dimensionless; C(0) = 1 may be off scale)")
    ax.set_title("tracer velocity autocorrelation (frame-to-frame velocities)", fontsize=8)
    ax.legend(fontsize=7)
    d, d_se = res.d_running()
    ax2.fill_between(t, d - d_se, d + d_se, color="0.8", lw=0)
    dims = len(res.axes)
    ax2.plot(t, d, "k-", lw=1.2, label=f"(1/{dims})∫₀^τ C (Green–Kubo)")
    if d_msd is not None:
        ax2.plot(t[: len(d_msd)], d_msd, "r--", lw=1, label=f"MSD's local d⟨Δr²⟩/({2 * dims}dτ)")
    ax2.set_xlabel(units.label("τ", "time"))
    ax2.set_ylabel(units.label("D(τ)", "diffusivity"))
    ax2.legend(fontsize=7)
    _warn(ax2, list(notes))
    return save(fig, out_dir, "vacf")


def plot_d_of_lag(lags, d, d_se, out_dir, units=NO_UNITS, slope=None, reference=None, notes=()) -> list[str]:
    """⟨Δx²⟩/(2τ) per direction against lag (log τ), with the slope's D over its window and
    an optional reference value (value, label)."""
    fig, ax = _figure()
    ok = lags > 0
    t, y, e = lags[ok], d[ok], d_se[ok]
    ax.fill_between(t, y - np.nan_to_num(e), y + np.nan_to_num(e), color="0.8", lw=0)
    ax.plot(t, y, "k-", lw=1.2, label="⟨Δx²⟩/(2Δt) (= ⟨Δr²⟩/(6Δt))")
    if slope is not None and math.isfinite(slope.d):
        se = f" ± {slope.d_se:.2g}" if math.isfinite(slope.d_se) else ""
        ax.plot(
            [slope.min_lag if slope.min_lag > 0 else t[0], slope.max_lag],
            [slope.d] * 2,
            "b-",
            lw=2.5,
            alpha=0.6,
            label=f"slope D = {slope.d:.4g}{se}{' ' + units.of('diffusivity') if units.of('diffusivity') else ''} over "
            f"{slope.min_lag:g}–{slope.max_lag:g}{_tu(units)}",
        )
    if reference is not None:
        value, label = reference
        ax.axhline(value, color="tab:red", ls=":", lw=1.2, label=f"{label}: {value:.4g} {units.of('diffusivity')}")
    ax.set_xscale("log")
    _log_ticks(ax.xaxis)
    ax.set_xlabel(units.label("Δt", "time"))
    ax.set_ylabel(units.label("D(Δt)", "diffusivity"))
    ax.set_title("flat where the MSD is diffusive; peaked: a negative velocity correlation", fontsize=8)
    ax.legend(fontsize=7)
    _warn(ax, list(notes))
    return save(fig, out_dir, "msd_d_of_lag")


def plot_rescaled(results, out_dir, units=NO_UNITS, notes=()) -> list[str]:
    """Rescaled PDFs on the unit Gaussian (log scale), and the criteria against lag."""
    fig, (ax, ax2, ax3) = _figure(1, 3, figsize=(15, 4.4))
    for r in results:
        u, p, _ = r.density()
        ok = p > 0
        verdict = {True: "Gaussian", False: "NOT Gaussian", None: "no errors"}[r.gaussian]
        ax.plot(u[ok], p[ok], "o", ms=1.8, label=f"Δt = {r.lag:.4g}{_tu(units)} ({verdict})")
    g = np.linspace(-6, 6, 241)
    ax.plot(g, gaussian_density(g, 1.0), "k-", lw=1, label="unit Gaussian")
    ax.set_yscale("log")
    ax.set_ylim(1e-6, 1.0)
    ax.set_xlim(-8, 8)
    ax.set_xlabel(r"u = (Δx − ⟨Δx⟩) / (2 $D_{eff}$ Δt)$^{1/2}$")
    ax.set_ylabel("P(u)")
    d = results[0].d_eff
    ax.set_title(f"rescaled PDFs, D_eff = {units.value(d, 'diffusivity')}", fontsize=9)
    ax.legend(fontsize=6)
    lags = np.array([r.lag for r in results])
    ks = np.array([r.ks for r in results])
    ax2.errorbar(lags, ks, yerr=np.nan_to_num([r.ks_se for r in results]), fmt="ko-", ms=3, capsize=2, label="KS")
    ax2.plot(lags, [r.ks_null_q99 for r in results], "k:", lw=1, label="KS, 99 % of Gaussian noise")
    l1 = np.array([r.l1 for r in results])
    l1_err = np.nan_to_num([r.l1_se for r in results])
    ax2.errorbar(lags, l1, yerr=l1_err, fmt="s-", color="tab:blue", ms=3, capsize=2, label="L1 = ∫|P − φ|")
    ax2.plot(lags, [r.l1_null_mean for r in results], ":", color="tab:blue", lw=1, label="L1, Gaussian noise mean")
    ax2.set_xscale("log")
    ax2.set_yscale("log")
    ax2.set_xlabel(units.label("Δt", "time"))
    ax2.set_ylabel("distance to the unit Gaussian")
    ax2.legend(fontsize=6)
    t3 = np.array([r.tail3 for r in results])
    t3_err = np.nan_to_num([r.tail3_se for r in results])
    ax3.errorbar(lags, t3, yerr=t3_err, fmt="ko-", ms=3, capsize=2, label="P(|u| > 3)")
    ax3.axhline(TAIL3_GAUSSIAN, color="tab:green", ls="--", lw=1, label="Gaussian: 0.0027")
    ax3.set_xscale("log")
    ax3.set_yscale("log")
    ax3.set_xlabel(units.label("Δt", "time"))
    ax3.set_ylabel("tail mass beyond 3")
    ax3.legend(fontsize=6)
    for a in (ax2, ax3):
        _log_ticks(a.xaxis)
    _warn(ax, list(notes))
    return save(fig, out_dir, "rescaled")
