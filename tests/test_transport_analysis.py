"""The transport diagnostics (issue 21) against independent references on synthetic files:
velocity autocorrelation and discrete Green–Kubo, each run's drift, --until, the MSD's
slope in a window, D(Δt), and the rescaled-PDF Gaussianity criterion.

Every test has a fixed seed; its docstring says what it can detect (its power). The
references are analytic (Brownian: C(m >= 1) = 0; Ornstein–Uhlenbeck: exponential C with
a known time and long-time D; Brownian + drift: the drift and D; compound Poisson jumps:
non-Gaussian at short lags with the variance of a diffusion at every lag) or exact
identities checked to round-off.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from click.testing import CliRunner

from squirmsim.analysis.cli import analyze
from squirmsim.analysis.diffusion import fit_msd
from squirmsim.analysis.msd import msd_fft, scene_msd
from squirmsim.analysis.pool import SeedPool
from squirmsim.analysis.read import AnalysisError, TrajectoryFile
from squirmsim.analysis.rescaled import TAIL3_GAUSSIAN, rescaled_pdfs
from squirmsim.analysis.transport import d_of_lag, file_drifts, msd_slope
from squirmsim.analysis.vacf import green_kubo_msd, running_integral, scene_vacf

from .test_analysis_synth import brownian, write_trajectory

DT = 0.01  # frame interval
L = 3.0  # box edge
D_B = 0.5  # Brownian diffusivity
PAPER_LAGS = [0.06, 0.12, 0.3, 0.6, 1.0, 2.0]

# Ornstein–Uhlenbeck velocity, integrated on SUB substeps per frame (AR(1), exact in law)
OU_TAU, OU_VAR, SUB = 0.1, 5.0, 5
_A = math.exp(-DT / SUB / OU_TAU)
OU_D = (DT / SUB) / 2 * OU_VAR * (1 + _A) / (1 - _A)  # long-time D per direction of the substep sums (0.5)


def ou_paths(rng, n, frames):
    """(frames, n, 3) positions of tracers with OU velocities (stationary start)."""
    v = rng.normal(0, math.sqrt(OU_VAR), (n, 3))
    steps = np.empty((frames - 1, n, 3))
    c = math.sqrt(1 - _A**2) * math.sqrt(OU_VAR)
    for i in range(frames - 1):
        acc = np.zeros((n, 3))
        for _ in range(SUB):
            acc += v
            v = _A * v + c * rng.standard_normal((n, 3))
        steps[i] = acc * DT / SUB
    return brownian(rng, n, frames, 0.0, DT, L, increments=steps)


def ou_frame_c(m):
    """Exact <v_0·v_m> of OU frame velocities (mean of SUB substep velocities), 3 directions."""
    k = np.arange(SUB)
    lag = SUB * m + k[None, :] - k[:, None]
    return 3 * OU_VAR * float(np.mean(_A ** np.abs(lag)))


def jump_paths(rng, n, frames, d0=0.1, rate=10.0, size=0.3):
    """Brownian (d0) plus compound Poisson jumps (rate per unit time, N(0, size²) per direction)."""
    steps = rng.normal(0, math.sqrt(2 * d0 * DT), (frames - 1, n, 3))
    k = rng.poisson(rate * DT, (frames - 1, n))
    steps += rng.standard_normal((frames - 1, n, 3)) * (size * np.sqrt(k))[..., None]
    return brownian(rng, n, frames, 0.0, DT, L, increments=steps)


UNITS = '[units]\nlength = "um"\ntime = "s"\n'


def _write(path, u):
    write_trajectory(path, {"tracer": dict(unwrapped=u, radius=0.1)}, L, DT, scene=UNITS)
    return str(path)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("transport")
    out = {}
    out["brownian"] = _write(d / "b.h5", brownian(np.random.default_rng(101), 300, 400, D_B, DT, L))
    out["ou"] = _write(d / "ou.h5", ou_paths(np.random.default_rng(102), 200, 400))
    out["jump"] = _write(d / "jump.h5", jump_paths(np.random.default_rng(103), 300, 400))
    t = np.arange(400)[:, None, None] * DT
    for name, u, seed in (("drift_a", (0.8, 0.0, 0.0), 104), ("drift_b", (-0.8, 0.4, 0.0), 105)):
        x = brownian(np.random.default_rng(seed), 200, 400, D_B, DT, L) + t * np.asarray(u)
        out[name] = _write(d / f"{name}.h5", x)
    return out


# ----------------------------------------------------------------------------- VACF, Green–Kubo
def test_green_kubo_identity_holds_to_round_off(files):
    """Deterministic. (1) MSD(n) = Σ_{i,j<n} <Δx_i·Δx_j> over the MSD's own origins, brute
    force, at every lag; (2) the package's VACF and MSD of one file cut by --until to n+1
    frames (one origin at lag n) satisfy MSD3(n) = Δ²[n C(0) + 2 Σ (n-m) C(m)]; (3) the
    trapezoid running integral is the central difference of the Green–Kubo MSD. A wrong
    origin count, a lost factor 2, an off-by-one lag or a velocity not over one frame is off
    by O(1) relative, 10^10 times the tolerance."""
    with TrajectoryFile(files["ou"]) as t:
        x = t.unwrapped("tracer", slice(0, 60), slice(0, 5))  # (60, 5, 3)
    dx = np.diff(x, axis=0)
    T = len(x)
    m_fft = msd_fft(x).sum(axis=2).mean(axis=1)
    for n in range(1, T):
        gram = np.einsum("tpd,spd->tsp", dx, dx)  # Δx_t·Δx_s per particle
        brute = np.mean([gram[o : o + n, o : o + n].sum(axis=(0, 1)) for o in range(T - n)], axis=0).mean()
        assert brute == pytest.approx(m_fft[n], rel=1e-10, abs=1e-14)
    for n in (3, 17, 64):
        with SeedPool([files["ou"]], "tracer", until=n * DT) as scene:
            assert scene.min_frames == n + 1
            c, _ = scene_vacf(scene).c()
            m3 = 3 * scene_msd(scene).pooled
        assert green_kubo_msd(c, DT)[n] == pytest.approx(m3[n], rel=1e-10)
    c = np.random.default_rng(0).normal(size=50)
    m = green_kubo_msd(c, DT)
    np.testing.assert_allclose((m[2:] - m[:-2]) / (12 * DT), running_integral(c, DT)[1:], rtol=1e-11, atol=1e-13)


def test_brownian_vacf_is_zero_beyond_lag_zero(files):
    """Brownian frame velocities: C(0) = 6 D/Δ and C(m >= 1) = 0. 99 lags' z-scores (se pooled
    over lags) must have |z| < 4.5 and a chi²/dof in [0.6, 1.6] (8 other seeds: 0.94-1.37; a
    1.5-sigma bias at every lag gives 3.3);
    a velocity over two frames would give C(1) = C(0)/2, ~ 1000 se off. The running integral
    stays at D (within 4 se; a lost 1/3 or 1/2 is ~ 50 se off)."""
    with SeedPool([files["brownian"]], "tracer", 16) as scene:
        res = scene_vacf(scene, 99)
    c, se = res.c()
    assert abs(c[0] - 6 * D_B / DT) < 4 * se[0]
    z = c[1:] / np.sqrt(np.mean(se[1:] ** 2))  # the noise is the same at every lag: pool its se
    assert np.max(np.abs(z)) < 4.5
    assert 0.6 < np.mean(z**2) < 1.6
    d, d_se = res.d_running()
    assert np.all(np.abs(d[1:] - D_B) < 4 * d_se[1:])
    assert d_se[1] < 0.02 * D_B


def test_ou_vacf_is_exponential_with_the_right_time(files):
    """OU velocity, τ = 0.1, frame velocities: C(m)/C(1) = exp(-(m-1)Δ/τ) exactly for m >= 1.
    The decay time from a log-linear fit of C(1..15) (jackknife error, ~ 3 %) must be within
    4 se of 0.1: a 15 % wrong time is > 5 se off. C(0) within 4 se of the exact value; the
    running integral at τ = 1 within 4 se of the long-time D, and equal to the MSD's local
    D (central differences) within 4 se at every lag (Green–Kubo in law)."""
    with SeedPool([files["ou"]], "tracer", 16) as scene:
        res = scene_vacf(scene, 100)
        m3 = 3 * scene_msd(scene, 101).pooled
    m = np.arange(1, 16)

    def decay_time(s):
        c = s[:-1] / s[-1]
        slope = np.polyfit(m * DT, np.log(c[m]), 1)[0]
        return -1.0 / slope

    from squirmsim.analysis.blocks import jackknife

    tau, tau_se = jackknife(decay_time, res._per_block())
    assert tau_se < 0.05 * OU_TAU
    assert abs(tau - OU_TAU) < 4 * tau_se
    c, se = res.c()
    assert abs(c[0] - ou_frame_c(0)) < 4 * se[0]
    assert abs(c[1] - ou_frame_c(1)) < 4 * se[1]
    d, d_se = res.d_running()
    assert abs(d[100] - OU_D) < 4 * d_se[100] and d_se[100] < 0.1 * OU_D
    local = (m3[2:] - m3[:-2]) / (12 * DT)  # at lags 1 .. 100
    assert np.all(np.abs(local - d[1:]) < 4 * d_se[1:] + 1e-12)


# ----------------------------------------------------------------------------- drift
def test_drift_per_file_and_the_drift_removed_msd(files):
    """Two runs with opposite drifts (0.8, 0, 0) and (-0.8, 0.4, 0), D = 0.5: each file's drift
    within 4 se (se ~ 0.03, so a drift wrong by 0.15 fails); pooled, the raw D_eff (fit to a
    quarter of the run) is > 5 se above 0.5 (measured: 0.530, 7.7 se), while the per-file
    drift-removed D_eff is within 3.5 se.
    The pooled mean drift nearly cancels here: only per-file removal recovers D."""
    paths = [files["drift_a"], files["drift_b"]]
    with SeedPool(paths, "tracer") as scene:
        drifts = file_drifts(scene)
        raw = fit_msd(scene_msd(scene))
        removed = fit_msd(scene_msd(scene, drifts=[d.velocity for d in drifts]))
    for d, true in zip(drifts, ((0.8, 0, 0), (-0.8, 0.4, 0))):
        assert np.all(np.abs(d.velocity - true) < 4 * d.velocity_se)
        assert np.all(d.velocity_se < 0.06)
    assert raw.d_eff - D_B > 5 * raw.d_eff_se
    assert abs(removed.d_eff - D_B) < 3.5 * removed.d_eff_se


def test_msd_cli_removes_and_reports_drift(files, tmp_path):
    """Plumbing: `analyze msd --remove-drift` reports each file's drift (summary and screen),
    says it was removed, and its D_eff is the diffusion's (within 4 se); without the flag
    the drift is reported too and D_eff is not."""
    paths = [files["drift_a"], files["drift_b"]]
    for flag, out in (("--remove-drift", tmp_path / "r"), (None, tmp_path / "raw")):
        r = CliRunner().invoke(analyze, ["msd", *paths, "-o", str(out), "--no-figures"] + ([flag] if flag else []))
        assert r.exit_code == 0, r.output
        msd = json.loads((out / "summary.json").read_text())["msd"]
        assert msd["drift_removed"] is bool(flag)
        assert [d["file"] for d in msd["drift_per_file"]] == paths
        assert msd["drift_per_file"][0]["velocity"][0] == pytest.approx(0.8, abs=0.15)
        assert r.output.count("drift of") == 2
        near = abs(msd["d_eff"] - D_B) < 4 * msd["d_eff_se"]
        assert near is bool(flag)


# ----------------------------------------------------------------------------- --until
def test_until_keeps_frames_up_to_a_time_and_halves_compare(files, tmp_path):
    """Deterministic: --until 1.99 keeps frames 0..199, --skip 2 frames 200..399; their MSDs
    are msd_fft of those frames exactly. --until not after --skip is a one-line error."""
    with TrajectoryFile(files["brownian"]) as t:
        u = t.unwrapped("tracer")
    with (
        SeedPool([files["brownian"]], "tracer", until=1.99) as first,
        SeedPool([files["brownian"]], "tracer", skip=2.0) as second,
    ):
        assert first.min_frames == 200 and second.min_frames == 200
        assert first.trajs[0].times("tracer")[-1] == pytest.approx(1.99)
        a, b = scene_msd(first), scene_msd(second)
    np.testing.assert_allclose(a.pooled, msd_fft(u[:200]).mean(axis=(1, 2)), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(b.pooled, msd_fft(u[200:]).mean(axis=(1, 2)), rtol=1e-12, atol=1e-15)
    with pytest.raises(AnalysisError, match="--until"):
        TrajectoryFile(files["brownian"], skip=1.0, until=0.5)
    r = CliRunner().invoke(analyze, ["msd", files["brownian"], "--until", "2", "-o", str(tmp_path), "--no-figures"])
    assert r.exit_code == 0, r.output
    inputs = json.loads((tmp_path / "summary.json").read_text())["inputs"]
    assert inputs["until"] == 2.0 and inputs["n_frames"] == [201]
    r = CliRunner().invoke(
        analyze, ["kurtosis", files["brownian"], "--skip", "1", "--until", "0.5", "-o", str(tmp_path)]
    )
    assert r.exit_code == 2 and "--until" in r.output


# ----------------------------------------------------------------------------- slope, D(Δt)
def test_msd_slope_recovers_d_in_a_late_window(files):
    """Brownian: the line fit over [0.5, 2] (not from 0) gives D within 3 se (se ~ 4 %), its
    intercept within 3 se of 0, and D(Δt) = <Δx²>/(2Δt) within 4 se of D at every lag to 1.
    OU (τ = 0.1): a late window [1, 2] recovers the long-time D within 3 se; the ballistic
    window [0.01, 0.05] is > 10 se below it (measured: D = 0.13, 200 se)."""
    with SeedPool([files["brownian"]], "tracer", 16) as scene:
        full = scene_msd(scene)
    s = msd_slope(full, 0.5, 2.0)
    assert s.min_lag == pytest.approx(0.5) and s.max_lag == pytest.approx(2.0) and s.n_lags == 151
    assert abs(s.d - D_B) < 3 * s.d_se and s.d_se < 0.06 * D_B
    assert abs(s.intercept) < 3 * s.intercept_se
    lags, d, d_se = d_of_lag(full)
    k = slice(1, 101)
    assert np.isnan(d[0]) and np.all(np.abs(d[k] - D_B) < 4 * d_se[k])
    with SeedPool([files["ou"]], "tracer", 16) as scene:
        full = scene_msd(scene)
    late, early = msd_slope(full, 1.0, 2.0), msd_slope(full, 0.01, 0.05)
    assert abs(late.d - OU_D) < 3 * late.d_se
    assert OU_D - early.d > 10 * early.d_se
    with pytest.raises(AnalysisError, match="below --fit-max-lag"):
        msd_slope(full, 2.0, 1.0)


def test_msd_cli_line_fit_and_reference(files, tmp_path):
    """Plumbing: --fit-min-lag/--fit-max-lag give the slope section, --reference-D the line on
    the D(Δt) figure; 'leptos' takes D0 + 81.3 φ_v (here φ_v = 0: D0 = 0.28)."""
    out = tmp_path / "o"
    args = ["msd", files["brownian"], "-o", str(out), "--fit-min-lag", "0.5", "--fit-max-lag", "2"]
    r = CliRunner().invoke(analyze, args + ["--reference-D", "0.3", "--reference-label", "mine"])
    assert r.exit_code == 0, r.output
    msd = json.loads((out / "summary.json").read_text())["msd"]
    assert msd["slope_fit"]["min_lag"] == pytest.approx(0.5) and msd["reference_d"] == {"value": 0.3, "label": "mine"}
    assert "line fit over Δt = 0.5 .. 2" in r.output
    assert {"msd_d_of_lag.csv", "msd_d_of_lag.png", "msd.csv"} <= set(msd["files"])
    assert (out / "msd_d_of_lag.png").stat().st_size > 0
    r = CliRunner().invoke(analyze, ["msd", files["brownian"], "-o", str(out), "--reference-D", "leptos"])
    assert r.exit_code == 0, r.output
    assert json.loads((out / "summary.json").read_text())["msd"]["reference_d"]["value"] == pytest.approx(0.28)
    r = CliRunner().invoke(analyze, ["msd", files["brownian"], "-o", str(out), "--reference-label", "x"])
    assert r.exit_code == 2 and "--reference-D" in r.output


# ----------------------------------------------------------------------------- rescaled PDFs
def test_brownian_rescaled_pdfs_collapse_at_every_lag(files):
    """Brownian, D_eff from the MSD fit: at all six lags the verdict is Gaussian: KS p > 0.01,
    |z(tail beyond 3)| < 3 and <u²> within 3 se of 1 (se 0.6-3 %: a D_eff 10 % off is 3-16 se
    away). The distances are at the level of Gaussian noise (KS within 2 null sd of its null
    mean); a fitted D_eff and centring make them slightly conservative (Lilliefors)."""
    with SeedPool([files["brownian"]], "tracer", 16) as scene:
        d = fit_msd(scene_msd(scene)).d_eff
        res = rescaled_pdfs(scene, scene.frame_lags(PAPER_LAGS), d)
    for r in res:
        assert r.gaussian is True, r.row()
        assert r.ks_p > 0.01 and abs(r.tail3_z) < 3 and abs(r.variance - 1) < 3 * r.variance_se
        assert r.ks_sigma < 2 and r.l1_sigma < 3
        u, p, _ = r.density()
        assert np.sum(p) * 0.05 == pytest.approx(1 - (r.counts[:, 0].sum() + r.counts[:, -1].sum()) / r.n)


def test_jump_process_is_not_gaussian_at_short_lags(files):
    """Compound Poisson jumps (rate 10, size 0.3) on D0 = 0.1: the variance is diffusive at
    every lag (<u²> = 1 within 3 se), so the variance cannot tell; kurtosis 0.2/Δt. At
    Δt = 0.06 the verdict is NOT Gaussian with KS 74 null sd above noise and tail mass
    z = 32 (asserted: > 20 and > 10; at 0.12: 29 and 21); the KS distance falls with lag (0.06 > 0.12 > 0.3,
    and by > 5 times from 0.06 to 2), and at 2 (kurtosis 0.1) it is Gaussian again."""
    with SeedPool([files["jump"]], "tracer", 16) as scene:
        d = fit_msd(scene_msd(scene)).d_eff
        res = rescaled_pdfs(scene, scene.frame_lags(PAPER_LAGS), d)
    assert abs(d - 0.55) < 0.05
    for r in res:
        assert abs(r.variance - 1) < 3 * r.variance_se
    short = res[0]
    assert short.gaussian is False and short.ks_sigma > 20 and short.tail3_z > 10
    assert short.tail3 > 4 * TAIL3_GAUSSIAN and short.kurtosis > 2
    ks = [r.ks for r in res]
    assert ks[0] > ks[1] > ks[2] and ks[0] > 5 * ks[-1]
    assert res[1].gaussian is False and res[-1].gaussian is True


def test_vacf_and_rescaled_commands_write_their_outputs(files, tmp_path):
    """Plumbing: `analyze vacf` and `analyze rescaled` write their tables, figures and summary
    sections, with the paper's lags by default; bad input is one line, exit 2."""
    out = tmp_path / "o"
    r = CliRunner().invoke(analyze, ["vacf", files["ou"], "-o", str(out), "--max-lag", "0.5"])
    assert r.exit_code == 0, r.output
    s = json.loads((out / "summary.json").read_text())
    assert s["vacf"]["max_lag"] == pytest.approx(0.5) and {"vacf.csv", "vacf.png"} <= set(s["vacf"]["files"])
    header = (out / "vacf.csv").read_text().splitlines()[1]
    assert header == "lag,c,c_se,c_x,c_y,c_z,c_over_c0,c_over_c0_se,d_running,d_running_se,d_msd_local"
    assert "C(0) =" in r.output and "um/s" in r.output
    r = CliRunner().invoke(analyze, ["rescaled", files["jump"], "-o", str(out)])
    assert r.exit_code == 0, r.output
    s = json.loads((out / "summary.json").read_text())["rescaled"]
    assert [row["lag"] for row in s["lags"]] == pytest.approx(PAPER_LAGS)
    assert s["lags"][0]["gaussian"] is False and "MSD fit" in s["d_eff_source"]
    assert {"rescaled.csv", "rescaled.png", "rescaled_pdf_lag_0p06.csv"} <= set(s["files"])
    assert "NOT Gaussian" in r.output and "excess kurtosis" in r.output
    r = CliRunner().invoke(analyze, ["rescaled", files["jump"], "-o", str(out), "--D", "0.55", "--lags", "0.015"])
    assert r.exit_code == 2 and "not a positive multiple" in r.output
