"""Figures (PNG and PDF) of the analyses, with reference values drawn beside them.

Uses matplotlib's object API (Figure + Agg canvas, no pyplot): no global backend
state, safe in threads and on machines without a display.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

from ..units import Units
from . import reference
from .diffusion import langevin_msd
from .kurtosis import peak_text
from .pdf import gaussian_density
from .tails import mixture_density

NO_UNITS = Units()  # frozen: one shared default for the labels of unit-less scenes

FORMATS = ("png", "pdf")


def _figure(nrows=1, ncols=1, **kw):
    fig = Figure(figsize=kw.pop("figsize", (5.5 * ncols, 4.2 * nrows)), layout="constrained")
    FigureCanvasAgg(fig)
    return fig, fig.subplots(nrows, ncols, **kw)


def save(fig, out_dir: Path, stem: str) -> list[str]:
    names = []
    for ext in FORMATS:
        name = f"{stem}.{ext}"
        fig.savefig(Path(out_dir) / name, dpi=150)
        names.append(name)
    return names


def _lag_label(lag, units=NO_UNITS):
    u = units.of("time")
    return f"Δt = {lag:.4g}" + (f" {u}" if u else "")


def _warn(ax, lines, y=None):
    """Untrustworthy results say so on the figure itself: red lines under the axes (a
    figure-level x label, which the constrained layout makes room for: never over data)."""
    if lines:
        import textwrap

        width = int(16 * ax.figure.get_figwidth())
        text = "\n".join(textwrap.fill("⚠ " + w, width, subsequent_indent="   ") for w in lines)
        ax.figure.supxlabel(text, fontsize=6.5, color="tab:red", ha="center")


def _log_ticks(axis):
    """Labels at 1, 2, 5 x 10^k in plain numbers: legible over less than two decades,
    where 10^k alone leaves one label, and without minor labels colliding."""
    axis.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
    axis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    axis.set_minor_formatter(NullFormatter())


def _drift_note(pdfs, units):
    p = max(pdfs, key=lambda q: q.lag)
    if p.drift is None or not np.any(np.abs(p.drift) > 0.1 * p.std):
        return None
    u = units.of("velocity")
    v = ", ".join(f"{x / p.lag:.3g}" for x in p.drift)
    return f"mean drift ({v}){' ' + u if u else ''} removed per direction before pooling"


# ---------------------------------------------------------------- PDFs and tails
def plot_pdfs(pdfs, out_dir, d_eff=None, mixtures=None, units=NO_UNITS, notes=()) -> list[str]:
    """d_eff None: the rescaled PDF uses each lag's own standard deviation instead."""
    files = []
    drift = _drift_note(pdfs, units)
    notes = list(notes) + ([drift] if drift else [])
    for log in (False, True):
        fig, ax = _figure()
        for i, p in enumerate(pdfs):
            ok = p.pooled_counts > 0
            x = p.bins.centers[ok]
            (line,) = ax.plot(x, p.density[ok], "o", ms=2.5, label=_lag_label(p.lag, units))
            ax.plot(x, gaussian_density(x, p.std**2), "-", lw=0.8, color=line.get_color(), alpha=0.6)
            if mixtures and mixtures[i] is not None:
                m = mixtures[i]
                ax.plot(x, mixture_density(x, m.f, m.sigma, m.lam), "--", lw=0.8, color=line.get_color())
        ax.set_xlabel(units.label("Δx − ⟨Δx⟩", "length"))
        u = units.of("length")
        ax.set_ylabel(f"P(Δx, Δt) (1/{u})" if u else "P(Δx, Δt) (1/length)")
        if log:
            ax.set_yscale("log")
            # Model curves fall far below the data: show the data's range only.
            floor = min(float(p.density[p.pooled_counts > 0].min()) for p in pdfs)
            ax.set_ylim(0.3 * floor, 3 * max(float(p.density.max()) for p in pdfs))
        ax.set_title("Displacement PDF (lines: Gaussian of equal variance; dashed: Leptos fit)", fontsize=8)
        ax.legend(fontsize=7)
        _warn(ax, notes)
        files += save(fig, out_dir, "pdf_log" if log else "pdf_linear")
    fig, ax = _figure()
    by_deff = d_eff is not None and d_eff > 0
    scaled = [p.rescaled(d_eff) if by_deff else p.standardised() for p in pdfs]
    u = np.linspace(-5, 5, 201)
    for p, (x, y, _) in zip(pdfs, scaled):
        ok = y > 0
        ax.plot(x[ok], y[ok], "o", ms=2.5, label=_lag_label(p.lag, units))
    ax.plot(u, gaussian_density(u, 1.0), "k-", lw=1, label="unit Gaussian")
    ax.set_yscale("log")
    floor = min(float(y[p.pooled_counts > 0].min()) for p, (_, y, _) in zip(pdfs, scaled))
    top = max(1.0, 1.5 * max(float(y.max()) for _, y, _ in scaled))
    ax.set_ylim(0.3 * min(floor, 1e-3), top)
    reach = max(float(np.abs(x[y > 0]).max()) for x, y, _ in scaled)
    ax.set_xlim(-min(max(reach, 5.0), 50.0), min(max(reach, 5.0), 50.0))
    if by_deff:
        ax.set_xlabel(r"(Δx − ⟨Δx⟩) / (2 $D_{eff}$ Δt)$^{1/2}$")
        ax.set_ylabel(r"P (2 $D_{eff}$ Δt)$^{1/2}$")
        ax.set_title(f"Diffusive scaling, D_eff = {units.value(d_eff, 'diffusivity')}", fontsize=9)
    else:
        ax.set_xlabel("(Δx − ⟨Δx⟩) / σ(Δt)")
        ax.set_ylabel("P σ(Δt)")
        ax.set_title("Scaled by each lag's own standard deviation (no trusted D_eff)", fontsize=9)
    ax.legend(fontsize=7)
    _warn(ax, notes)
    files += save(fig, out_dir, "pdf_rescaled")
    return files


def plot_tails(pdfs, fits, out_dir, guide_from_std=3.0, units=NO_UNITS, problems=()) -> list[str]:
    """problems: per lag, why no exponent was fitted (None where one was)."""
    fig, ax = _figure()
    problems = list(problems) or [None] * len(pdfs)
    notes = []
    for p, fit, why in zip(pdfs, fits, problems):
        dens = p.tail_density()
        ok = dens > 0
        (line,) = ax.loglog(p.tail_bins.centers[ok], dens[ok], "o-", ms=3, lw=0.8, label=_lag_label(p.lag, units))
        if fit is None and why:
            notes.append(f"{_lag_label(p.lag, units)}: {why}")
        if fit is not None:
            x = np.geomspace(fit.x_from, fit.x_to, 20)
            ax.loglog(
                x,
                fit.prefactor * x**-fit.exponent,
                "-",
                lw=2,
                alpha=0.5,
                color=line.get_color(),
                label=f"fit ν = {fit.exponent:.2f}"
                + (f" ± {fit.se_jackknife:.2f}" if math.isfinite(fit.se_jackknife) else ""),
            )
    # Guide lines from the first lag's density at guide_from_std std, as in the paper's tail figure.
    p = pdfs[0]
    dens, x = p.tail_density(), p.tail_bins.centers
    ok = (dens > 0) & (x >= guide_from_std * p.std)
    if ok.sum() >= 2:
        x0, y0, x1 = x[ok][0], dens[ok][0], x[ok][-1]
        xg = np.geomspace(x0, x1, 20)
        ax.loglog(xg, y0 * (xg / x0) ** -4.0, "k--", lw=1, label=r"$x^{-4}$ (Delmotte et al. simulations)")
        ax.loglog(xg, y0 * (xg / x0) ** -3.0, "m--", lw=1, label=r"$x^{-3}$ (Leptos et al. data)")
    _log_ticks(ax.xaxis)
    ax.set_xlabel(units.label("|Δx − ⟨Δx⟩|", "length"))
    u = units.of("length")
    ax.set_ylabel(f"P(Δx) (1/{u})" if u else "P(Δx) (1/length)")
    ax.set_title("Tails of the displacement PDF", fontsize=9)
    ax.legend(fontsize=7, loc="upper right")
    _warn(ax, notes)
    return save(fig, out_dir, "pdf_tails")


# ---------------------------------------------------------------- MSD and kurtosis
def plot_msd(msd, fit, out_dir, phi_v=None, stem="msd", units=NO_UNITS, problems=()) -> list[str]:
    t, y = msd.lags[1:], msd.pooled[1:]
    per_dir = msd.per_direction[1:]
    files = []
    for log in (False, True):
        fig, ax = _figure()
        for d, name in enumerate("xyz"):
            ax.plot(t, per_dir[:, d], lw=0.6, alpha=0.6, label=f"<Δ{name}²>")
        ax.plot(t, y, "k-", lw=1.5, label="pooled")
        if fit is not None and math.isfinite(fit.d_eff):
            se = f" ± {fit.d_eff_se:.2g}" if math.isfinite(fit.d_eff_se) else ""
            ax.plot(
                t,
                langevin_msd(t, fit.d_eff, fit.tau),
                "r--",
                lw=1,
                label=f"fit D_eff = {fit.d_eff:.4g}{se} {units.of('diffusivity')}, "
                f"τ = {fit.tau:.3g} {units.of('time')}" + (" (untrusted)" if problems else ""),
            )
        if log and phi_v is not None and phi_v > 0:
            d_leptos = reference.leptos_line(phi_v)
            ax.plot(
                t,
                2 * d_leptos * t,
                ":",
                color="tab:blue",
                lw=1,
                label=f"Leptos et al. 2009 at φ_v = {100 * phi_v:.2g}% (µm, s)",
            )
        if log:
            ax.set_xscale("log")
            ax.set_yscale("log")
            _log_ticks(ax.xaxis)
        ax.set_xlabel(units.label("Δt", "time"))
        ax.set_ylabel(units.label("⟨Δx²⟩", "area"))
        ax.legend(fontsize=7, loc="upper left")
        _warn(ax, list(problems), y=0.55 if not log else 0.02)
        files += save(fig, out_dir, f"{stem}_log" if log else f"{stem}_linear")
    return files


def plot_kurtosis(res, threshold, out_dir, phi_v=None, units=NO_UNITS) -> list[str]:
    fig, ax = _figure()
    ax.errorbar(res.lags, res.kurtosis, yerr=res.kurtosis_se, fmt="o-", ms=3, lw=1, capsize=2)
    ax.axhspan(-threshold, threshold, color="0.85", zorder=0, label=f"|κ| < {threshold:g}")
    ax.axhline(0, color="k", lw=0.6)
    t_g, status = res.gaussian_time_and_status(threshold)
    tu = units.of("time")
    if t_g is not None:
        ax.axvline(
            t_g,
            color="tab:green",
            ls="--",
            lw=1,
            label=f"Gaussian again (after the peak): {t_g:.3g}{' ' + tu if tu else ''}",
        )
    else:
        _warn(
            ax,
            [
                {
                    "never non-Gaussian": peak_text(res, threshold, tu).replace("kappa", "κ"),
                    "not reached": "κ has not fallen back below the threshold by the longest lag",
                    "no data": "no finite kurtosis (too few displacements)",
                }[status]
            ],
        )
    t_ref = reference.gaussian_time_for(phi_v) if phi_v else None
    if t_ref is not None:
        ax.axvline(t_ref, color="tab:red", ls=":", lw=1.2, label=f"Thiffeault 2014: {t_ref:g} s")
    ax.set_xscale("log")
    _log_ticks(ax.xaxis)
    ax.set_xlabel(units.label("Δt", "time"))
    ax.set_ylabel("excess kurtosis of Δx (dimensionless)")
    ax.legend(fontsize=7, loc="upper right")
    return save(fig, out_dir, "kurtosis")


# ---------------------------------------------------------------- swimmers
def plot_swimmer_msd(msd, slope, out_dir, units=NO_UNITS) -> list[str]:
    fig, (ax, ax2) = _figure(1, 2)
    t, y = msd.lags[1:], msd.pooled[1:]
    ax.loglog(t, y, "k-", lw=1.5, label="swimmers")
    ax.loglog(t, y[0] * (t / t[0]) ** 2, "r--", lw=1, label="∝ Δt² (ballistic)")
    ax.loglog(t, y[0] * (t / t[0]), "b:", lw=1, label="∝ Δt")
    ax.set_xlabel(units.label("Δt", "time"))
    ax.set_ylabel(units.label("⟨Δx²⟩", "area"))
    _log_ticks(ax.xaxis)
    ax.legend(fontsize=7)
    ax2.semilogx(t, slope[1:], "k-")
    ax2.axhline(2, color="r", ls="--", lw=1)
    ax2.axhline(1, color="b", ls=":", lw=1)
    ax2.set_ylim(0, 2.5)
    _log_ticks(ax2.xaxis)
    ax2.set_xlabel(units.label("Δt", "time"))
    ax2.set_ylabel("d log MSD / d log Δt")
    return save(fig, out_dir, "swimmer_msd")


def plot_polar_order(times, order, se, out_dir, n_swimmers=None, units=NO_UNITS) -> list[str]:
    fig, ax = _figure()
    ax.plot(times, order, "k-", lw=1.5, label="simulation", zorder=3)
    if np.any(np.isfinite(se)):
        ax.fill_between(times, order - se, order + se, color="0.8")
    if n_swimmers:
        ax.axhline(1 / math.sqrt(n_swimmers), color="0.5", ls=":", label=r"random: $N_p^{-1/2}$")
    # above the axes: the curve can be anywhere in 0..1 (inside, "lower right" covered its end)
    ax.legend(fontsize=7, loc="lower left", bbox_to_anchor=(0.0, 1.0), ncol=2, frameon=False, borderaxespad=0.2)
    if n_swimmers == 1:
        _warn(ax, ["one swimmer: its polar order is 1 at every time (no information)"], y=0.12)
    ax.set_ylim(0, 1.08)  # order 1 (one swimmer, or aligned) stays off the frame
    ax.set_xlabel(units.label("t", "time"))
    ax.set_ylabel(r"$|\sum p| / N_p$")
    return save(fig, out_dir, "polar_order")


def pair_colour_scale(values) -> tuple[float, float]:
    """(top of g(r, θ)'s colour scale, largest g): the 99th percentile of the bins shown,
    so that a few crowded bins at contact do not wash out the wake (at least 1.5, for g = 1
    to sit inside the scale); the largest g tells the label whether colours are clipped."""
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return 2.0, 0.0
    return max(1.5, float(np.percentile(v, 99))), float(v.max())


def plot_pair(pair, out_dir, units=NO_UNITS) -> list[str]:
    """Polar map: swimming direction up; theta mirrored to the left half (axial symmetry)."""
    fig = Figure(figsize=(5.5, 5), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(projection="polar")
    ax.set_theta_zero_location("N")
    ax.set_theta_direction(-1)
    # Bins inside the excluded volume hold no tracer by construction: leave them blank.
    inside = (pair.r_edges[1:] <= pair.exclusion_radius)[:, None] & (pair.counts == 0)
    g = np.ma.masked_where(inside | ~np.isfinite(pair.g), pair.g)
    vmax, gmax = pair_colour_scale(g.compressed())
    clipped = gmax > vmax
    for sign in (1, -1):
        mesh = ax.pcolormesh(
            sign * pair.theta_edges, pair.r_edges, g, cmap="viridis", vmin=0, vmax=vmax, shading="flat"
        )
    phi = np.linspace(0, 2 * math.pi, 200)
    ax.plot(phi, np.full_like(phi, pair.swimmer_radius), "w-", lw=1.5, label="swimmer radius")
    ax.plot(phi, np.full_like(phi, pair.exclusion_radius), "w--", lw=1.2, label="excluded volume")
    ax.annotate(
        "", xy=(0, 0.8 * pair.swimmer_radius), xytext=(0, 0), arrowprops=dict(color="w", width=1.5, headwidth=6)
    )
    ax.set_rmax(pair.r_edges[-1])
    # theta is measured from p on both halves (the map is mirrored), so label 0..180 twice.
    ax.set_thetagrids([0, 45, 90, 135, 180, 225, 270, 315], ["0°", "45°", "90°", "135°", "180°", "135°", "90°", "45°"])
    # r labels on the ray of 112.5°, each on a white patch, so that they stay legible
    ax.set_rlabel_position(112.5)
    ax.tick_params(axis="y", labelsize=7)
    for lab in ax.get_yticklabels():
        lab.set_bbox(dict(facecolor="white", alpha=0.8, edgecolor="none", pad=1))
    ax.text(
        math.radians(112.5), 1.13 * pair.r_edges[-1], units.label("r", "length"), fontsize=8, ha="center", va="center"
    )
    label = f"g(r, θ)   (colours clipped at {vmax:.3g}, 99th pct.; max {gmax:.3g})" if clipped else "g(r, θ)"
    fig.colorbar(mesh, ax=ax, shrink=0.8, label=label, extend="max" if clipped else "neither")
    ax.set_title("squirmer–tracer g(r, θ); swimming direction up", fontsize=9)
    return save(fig, out_dir, "pair_distribution")


# ---------------------------------------------------------------- sweep
def plot_sweep(points, law, out_dir, units=NO_UNITS) -> list[str]:
    fig, ax = _figure()
    phi = np.array([p.phi_v for p in points])
    d = np.array([p.fit.d_eff for p in points])
    se = np.array([p.fit.d_eff_se for p in points])
    bad = np.array([bool(getattr(p, "problems", None)) for p in points], dtype=bool)  # D_eff not trusted
    ok = ~bad
    ax.errorbar(100 * phi[ok], d[ok], yerr=np.nan_to_num(se[ok]), fmt="ko", capsize=3, label="simulations")
    if bad.any():
        ax.errorbar(
            100 * phi[bad],
            d[bad],
            yerr=np.nan_to_num(se[bad]),
            fmt="o",
            mfc="none",
            color="tab:red",
            capsize=3,
            label="not trusted (left out of the fit)",
        )
        at = ", ".join(f"{100 * v:.3g} %" for v in phi[bad])
        _warn(ax, [f"D_eff not trusted at φ_v = {at} (see sweep.csv's warnings): not a diffusivity there"])
    top = max(phi.max() if len(phi) else 0.0, 0.022)
    if law is not None:
        # the law is fitted (and claimed) up to phi_max only, and drawn no further than its data
        used = np.asarray(getattr(law, "phi_used", None) or phi[phi <= law.phi_max * (1 + 1e-9)])
        x = np.linspace(0, float(used.max()) if used.size else law.phi_max, 50)
        ax.plot(
            100 * x,
            law.d0 + law.alpha * x,
            "k-",
            lw=1,
            label=f"fit α = {law.alpha:.4g} ± {law.alpha_se:.2g} (φ_v ≤ {100 * law.phi_max:g}%)",
        )
    lep = reference.load()["leptos2009_dilute_law"]
    xl = np.linspace(0, lep["phi_v_range"][1], 20)
    ax.plot(100 * xl, reference.leptos_line(xl), "b--", lw=1, label="Leptos et al. 2009: α = 81.3 µm²/s")
    semi = reference.load()["delmotte_semidilute"]
    if top >= semi["phi_v_range"][0]:
        (p0, p1), (r0, r1) = semi["phi_v_range"], semi["Deff_over_D0_range"]
        ax.fill_between(
            [100 * p0, 100 * p1],
            [semi["D0"] * r0] * 2,
            [semi["D0"] * r1] * 2,
            color="tab:orange",
            alpha=0.25,
            label="Delmotte et al.: D_eff/D0 = 11–22",
        )
    ax.set_xlabel("φ_v (%)")
    ax.set_ylabel(units.label("D_eff", "diffusivity"))
    ax.legend(fontsize=7)
    return save(fig, out_dir, "deff_vs_phi")
