"""Tests of squirmsim.analysis on synthetic trajectories with known statistics.

Every test uses a fixed seed; the comment above each says what it can detect
(its statistical power). Tolerances of "k standard errors" use the estimator's
own standard error, so a correct implementation fails only by a k-sigma fluke,
and a wrong normalisation (factor 2 in D, wrong variance, lost samples) fails by
many sigma.
"""

from __future__ import annotations

import math

import h5py
import numpy as np
import pytest
from scipy import stats

from squirmsim.analysis.concentration import fit_dilute_law, group_by_phi, sweep
from squirmsim.analysis.diffusion import fit_langevin, fit_msd, langevin_msd
from squirmsim.analysis.kurtosis import kurtosis_vs_lag
from squirmsim.analysis.msd import local_slope, msd_fft, scene_msd
from squirmsim.analysis.pair import pair_distribution
from squirmsim.analysis.pdf import displacement_pdfs
from squirmsim.analysis.polar import pooled_polar_order
from squirmsim.analysis.pool import SeedPool
from squirmsim.analysis.progress import Progress
from squirmsim.analysis.read import AnalysisError, TrajectoryFile, lags_to_frames, swimmer_volume_fraction
from squirmsim.analysis.tails import fit_mixture, fit_power_law_tail

from .test_analysis_synth import brownian, swimmers, write_trajectory

FRAME_DT = 0.01


@pytest.fixture(scope="module")
def brownian_file(tmp_path_factory):
    """300 tracers, 400 frames, D = 0.5, in a box of 3: many crossings (rms path 2.8 per axis)."""
    rng = np.random.default_rng(20240611)
    u = brownian(rng, 300, 400, 0.5, FRAME_DT, 3.0)
    path = tmp_path_factory.mktemp("brownian") / "b.h5"
    write_trajectory(path, {"tracer": dict(unwrapped=u, radius=1.0)}, 3.0, FRAME_DT)
    return path, u, 0.5


# ----------------------------------------------------------------------------- reading
def test_unwrapping_is_exact_across_the_boundary(brownian_file):
    # Deterministic: position + image * L must give back the generating series to
    # round-off (a wrong sign or a missing image is off by a whole box, 3.0).
    path, u, _ = brownian_file
    with TrajectoryFile(path) as t:
        wrapped = t.wrapped("tracer")
        assert wrapped.min() >= 0 and wrapped.max() < 3.0
        with h5py.File(path) as f:
            assert np.abs(f["particles/tracer/image/value"][()]).max() >= 2  # crossings happened
        got = t.unwrapped("tracer")
        part = t.unwrapped("tracer", slice(100, 150), slice(10, 20))
    np.testing.assert_allclose(got, u, rtol=0, atol=4 * np.finfo(float).eps * np.abs(u).max())
    np.testing.assert_array_equal(part, got[100:150, 10:20])


def test_lags_must_be_multiples_of_the_frame_interval():
    assert list(lags_to_frames([0.01, 0.3, 0.12], 0.01, 100)) == [1, 30, 12]
    with pytest.raises(AnalysisError, match="not a positive multiple"):
        lags_to_frames([0.015], 0.01, 100)
    with pytest.raises(AnalysisError, match="not shorter"):
        lags_to_frames([1.0], 0.01, 100)


def test_streaming_tiles_do_not_change_results(brownian_file):
    # Deterministic: a tiny memory budget forces batches of 20 tracers and windows of
    # 10 frames; every displacement must still be counted exactly once.
    path, _, _ = brownian_file
    with SeedPool([path], "tracer") as scene:
        big = displacement_pdfs(scene, [1, 5])
        small = displacement_pdfs(scene, [1, 5], budget=600)
        k_big, k_small = kurtosis_vs_lag(scene, [2, 9]), kurtosis_vs_lag(scene, [2, 9], budget=600)
        m_big, m_small = scene_msd(scene), scene_msd(scene, budget=600)
    for a, b in zip(big, small):
        np.testing.assert_array_equal(a.counts, b.counts)
        np.testing.assert_array_equal(a.tail_counts, b.tail_counts)
    np.testing.assert_allclose(k_small.kurtosis, k_big.kurtosis, rtol=1e-10)
    np.testing.assert_allclose(m_small.block_sums, m_big.block_sums, rtol=1e-12)


def test_progress_line_only_on_a_terminal():
    import io

    class Tty(io.StringIO):
        def isatty(self):
            return True

    quiet, tty = io.StringIO(), Tty()
    for stream in (quiet, tty):
        with Progress("msd", 4, stream=stream) as p:
            for _ in range(4):
                p.advance()
    assert quiet.getvalue() == ""
    assert "msd: 100.0%" in tty.getvalue() and tty.getvalue().endswith("\n")


# ----------------------------------------------------------------------------- Brownian
def test_brownian_pdf_is_gaussian(brownian_file):
    # Lag of one frame: the 359,100 displacements are independent N(0, 2 D dt), so a
    # chi-square test is exact. It detects a 1 % error in the width (a shift of
    # ~4 sigma in chi-square over ~70 bins) and any lost or double-counted sample.
    path, _, d = brownian_file
    with SeedPool([path], "tracer") as scene:
        pdf1, pdf5 = displacement_pdfs(scene, [1, 5])
    assert pdf1.n == 300 * 399 * 3 and pdf5.n == 300 * 395 * 3
    sigma = math.sqrt(2 * d * FRAME_DT)
    expected = pdf1.n * np.diff(stats.norm.cdf(pdf1.bins.edges, scale=sigma))
    big = expected >= 5
    obs = np.append(pdf1.pooled_counts[big], pdf1.pooled_counts[~big].sum())
    exp = np.append(expected[big], expected[~big].sum())
    chi2 = np.sum((obs - exp) ** 2 / exp)
    assert stats.chi2.sf(chi2, len(obs) - 1) > 1e-3
    # The density is normalised and the rescaled PDF at 5 frames is a unit Gaussian.
    assert np.sum(pdf5.density * pdf5.bins.widths) == pytest.approx(1.0, abs=1e-12)
    u, y, _ = pdf5.rescaled(d)
    assert np.sum(y * np.diff(pdf5.bins.edges / math.sqrt(2 * d * pdf5.lag))) == pytest.approx(1.0)
    assert np.sum(u**2 * y * np.diff(u)[0]) == pytest.approx(1.0, abs=0.02)


def test_msd_fft_equals_direct_average():
    # Deterministic: the FFT algorithm must equal the O(T²) definition to round-off.
    rng = np.random.default_rng(1)
    x = np.cumsum(rng.normal(size=(257, 4, 3)), axis=0) + 1e3  # large offset: tests centring
    direct = np.array([np.mean((x[m:] - x[: len(x) - m]) ** 2, axis=0) for m in range(len(x))])
    np.testing.assert_allclose(msd_fft(x), direct, rtol=1e-9, atol=1e-9)


def test_brownian_msd_and_fitted_d(brownian_file):
    # 300 tracers x 3 axes in 16 blocks: D from the fit has a ~0.8 % standard error, so
    # 3 se is ~2.5 %: a factor 2 (per-axis vs 3-D MSD) or a wrong frame time fails by
    # > 100 se. Per-lag checks at 4 lags allow 3.5 se (two-sided, ~0.2 % false alarm).
    path, _, d = brownian_file
    with SeedPool([path], "tracer", blocks_per_file=16) as scene:
        msd = scene_msd(scene)
    assert np.allclose(msd.lags[:3], [0, 0.01, 0.02])
    block = msd.block_sums.mean(axis=2) / msd.block_counts[:, None]
    se = block.std(axis=0, ddof=1) / math.sqrt(len(block))
    for k in (1, 10, 50, 100):
        assert abs(msd.pooled[k] - 2 * d * msd.lags[k]) < 3.5 * se[k]
    fit = fit_msd(msd)
    assert abs(fit.d_eff - d) < 3 * fit.d_eff_se
    assert 0 < fit.d_eff_se < 0.05 * d
    assert fit.tau < FRAME_DT  # no ballistic regime resolved


def test_brownian_kurtosis_is_zero(brownian_file):
    # Excess kurtosis of Gaussian data has sampling se ~ sqrt(24/n) = 0.008 at one frame
    # (independent samples) and more at long lags (overlapping origins). Checked at
    # 5 lags within 3.5 jackknife se; the jackknife se at one frame must match the
    # analytic value within 40 % (16 blocks: its own relative error is ~18 %).
    path, _, _ = brownian_file
    with SeedPool([path], "tracer", blocks_per_file=16) as scene:
        res = kurtosis_vs_lag(scene, [1, 3, 10, 30, 100])
    assert np.all(np.abs(res.kurtosis) < 3.5 * res.kurtosis_se)
    assert res.kurtosis_se[0] == pytest.approx(math.sqrt(24 / res.n_samples[0]), rel=0.4)
    # Gaussian at every lag: kappa never rose above the threshold, so no Gaussianity time
    assert res.gaussian_time_and_status(0.1) == (None, "never non-Gaussian")
    np.testing.assert_allclose(res.msd, 2 * 0.5 * res.lags, rtol=0.05)


# ----------------------------------------------------------------------------- ballistic
def test_ballistic_msd_slope_two(tmp_path):
    # Deterministic: x = x0 + v t, so the MSD is <v²> t² exactly and the local slope 2.
    rng = np.random.default_rng(3)
    x, _ = swimmers(rng, 20, 300, 7.0, FRAME_DT, 10.0)  # crosses the box ~2 times
    write_trajectory(tmp_path / "s.h5", {"sw": dict(unwrapped=x, radius=1.0)}, 10.0, FRAME_DT)
    with SeedPool([tmp_path / "s.h5"], "sw") as scene:
        msd = scene_msd(scene)
    np.testing.assert_allclose(msd.pooled[1:], 49.0 / 3 * msd.lags[1:] ** 2, rtol=1e-9)
    np.testing.assert_allclose(local_slope(msd.lags, msd.pooled)[1:], 2.0, atol=1e-6)


def test_langevin_fit_recovers_tau():
    # Deterministic: noise-free model curve -> the fit returns its parameters.
    t = np.geomspace(0.01, 10, 80)
    d, tau, at_bound = fit_langevin(t, langevin_msd(t, 2.5, 0.3))
    assert (d, tau) == (pytest.approx(2.5, rel=1e-6), pytest.approx(0.3, rel=1e-5))
    assert not at_bound


# ----------------------------------------------------------------------------- tails
def _increment_file(path, increments):
    """Tracers whose lag-1 displacements are exactly the given independent increments."""
    start = np.full((1,) + increments.shape[1:], 10.0)
    u = np.concatenate([start, start + np.cumsum(increments, axis=0)])
    write_trajectory(path, {"tracer": dict(unwrapped=u, radius=1.0)}, 20.0, FRAME_DT)


def test_mixture_fit_recovers_parameters(tmp_path):
    # 150,000 independent lag-1 displacements from (1-f) N(0, 1) + f Laplace(3), f = 0.2:
    # Fisher standard errors are ~0.006 (f), 0.005 (sigma), 0.04 (lambda), so the
    # 3-se window is ~3 % of f and 1.5 % of lambda; a mixture with Leptos's
    # normalisation wrong by 2 in either term would miss by tens of se.
    rng = np.random.default_rng(7)
    shape = (100, 500, 3)
    f, sigma, lam = 0.2, 1.0, 3.0
    inc = np.where(rng.random(shape) < f, rng.laplace(0, lam, shape), rng.normal(0, sigma, shape))
    _increment_file(tmp_path / "m.h5", inc)
    with SeedPool([tmp_path / "m.h5"], "tracer", blocks_per_file=16) as scene:
        (pdf,) = displacement_pdfs(scene, [1])
    fit = fit_mixture(pdf)
    for got, true, se in zip((fit.f, fit.sigma, fit.lam), (f, sigma, lam), fit.se_fit):
        assert abs(got - true) < 3 * se
    # Independent samples: the jackknife agrees with the Fisher errors (within 40 %).
    np.testing.assert_allclose(fit.se_jackknife, fit.se_fit, rtol=0.4)


def test_power_law_tail_exponent(tmp_path):
    # Symmetric Pareto increments, P(|x|) ~ |x|^-4 beyond x_m = 1 (std sqrt(3)): about
    # 3,600 of 150,000 samples lie beyond 2 std, giving a se of ~0.07 on the exponent:
    # x^-3 or x^-5 would miss by > 10 se. A Gaussian's tail has no power law at all.
    rng = np.random.default_rng(11)
    shape = (100, 500, 3)
    inc = rng.choice([-1.0, 1.0], shape) * rng.random(shape) ** (-1.0 / 3.0)
    _increment_file(tmp_path / "p.h5", inc)
    with SeedPool([tmp_path / "p.h5"], "tracer", blocks_per_file=16) as scene:
        (pdf,) = displacement_pdfs(scene, [1])
    fit = fit_power_law_tail(pdf, from_std=2.0)
    assert fit is not None and fit.n_bins >= 5
    assert abs(fit.exponent - 4.0) < 3 * max(fit.se_jackknife, fit.se_fit)
    assert fit.se_fit < 0.15


# ----------------------------------------------------------------------------- g(r, theta)
def test_pair_distribution_uniform_is_one(tmp_path):
    # Tracers drawn uniformly outside 4 swimmers' excluded spheres (radius 4), afresh
    # every frame, so bin counts are independent Poisson-like draws: ~200,000 pairs in
    # ~480 bins outside the exclusion. The chi-square test detects a 3 % error in the
    # bin volumes (e.g. theta bins taken as uniform in theta). Expected g outside is
    # V / (V - 4 V_ex), not 1: normalisation is by the mean density.
    rng = np.random.default_rng(5)
    L, n_t, frames, r_ex = 30.0, 2000, 50, 4.0
    # FCC sites, 21.2 apart: no other swimmer's excluded sphere reaches r < 15 = r_max.
    centres = np.array([[0, 0, 0], [15, 15, 0], [15, 0, 15], [0, 15, 15]], float) + 5.0
    p = rng.normal(size=(4, 3))
    tracers = np.empty((frames, n_t, 3))
    for k in range(frames):
        pts = rng.uniform(0, L, (3 * n_t, 3))
        d = pts[:, None, :] - centres[None]
        d -= L * np.round(d / L)
        pts = pts[np.all(np.linalg.norm(d, axis=2) >= r_ex, axis=1)]
        tracers[k] = pts[:n_t]
    sw = dict(
        unwrapped=np.broadcast_to(centres, (frames, 4, 3)),
        radius=3.0,
        swim_speed=1.0,
        orientation=np.broadcast_to(p / np.linalg.norm(p, axis=1, keepdims=True), (frames, 4, 3)),
    )
    write_trajectory(tmp_path / "g.h5", {"squirmer": sw, "tracer": dict(unwrapped=tracers, radius=1.0)}, L, FRAME_DT)
    pair = pair_distribution([tmp_path / "g.h5"], "squirmer", "tracer", n_r=30, n_theta=18)
    assert pair.exclusion_radius == 4.0 and pair.r_edges[-1] == 15.0
    inside = pair.r_edges[1:] <= r_ex
    outside = pair.r_edges[:-1] >= r_ex
    assert pair.counts[inside].sum() == 0
    factor = L**3 / (L**3 - 4 * 4 / 3 * math.pi * r_ex**3)
    obs, exp = pair.counts[outside].ravel(), factor * pair.expected[outside].ravel()
    chi2 = np.sum((obs - exp) ** 2 / exp)
    assert stats.chi2.sf(chi2, obs.size) > 1e-3
    g_mean = obs.sum() / pair.expected[outside].sum()
    assert abs(g_mean - factor) < 3 * math.sqrt(obs.sum()) / pair.expected[outside].sum()


def test_polar_order(tmp_path):
    # Deterministic: all swimmers aligned -> 1; two opposite halves -> 0.
    p = np.zeros((5, 4, 3))
    p[:, :, 2] = 1.0
    p[3:, 2:, 2] = -1.0
    sw = dict(unwrapped=np.ones((5, 4, 3)), radius=1.0, swim_speed=1.0, orientation=p)
    write_trajectory(tmp_path / "o.h5", {"sw": sw}, 10.0, FRAME_DT)
    t, order, se, _ = pooled_polar_order([tmp_path / "o.h5"], "sw")
    np.testing.assert_allclose(order, [1, 1, 1, 0, 0], atol=1e-15)
    np.testing.assert_allclose(t, np.arange(5) * FRAME_DT)


# ----------------------------------------------------------------------------- pooling and sweep
def _scene_file(path, rng, n_swimmers, d, n_tracers=100, frames=200, L=20.0):
    species = {}
    if n_swimmers:
        x, p = swimmers(rng, n_swimmers, frames, 1.0, FRAME_DT, L)
        species["squirmer"] = dict(unwrapped=x, radius=1.0, swim_speed=1.0, beta=0.5, orientation=p)
    species["tracer"] = dict(unwrapped=brownian(rng, n_tracers, frames, d, FRAME_DT, L), radius=0.2)
    write_trajectory(path, species, L, FRAME_DT)


def test_pooling_seeds(tmp_path):
    # Deterministic: pooling two seeds is the tracer-weighted mean of their MSDs, with
    # twice the blocks; files of different scenes refuse to pool.
    rng = np.random.default_rng(2)
    _scene_file(tmp_path / "a.h5", rng, 10, 0.5, n_tracers=60)
    _scene_file(tmp_path / "b.h5", rng, 10, 0.5, n_tracers=90)
    _scene_file(tmp_path / "c.h5", rng, 20, 0.5)
    single = []
    for name in ("a", "b"):
        with SeedPool([tmp_path / f"{name}.h5"], "tracer", 4) as s:
            single.append(scene_msd(s).per_direction)
    with SeedPool([tmp_path / "a.h5", tmp_path / "b.h5"], "tracer", 4) as s:
        pooled = scene_msd(s)
        assert s.n_blocks == 8
        k = kurtosis_vs_lag(s, [1, 7])
    np.testing.assert_allclose(pooled.per_direction, (60 * single[0] + 90 * single[1]) / 150, rtol=1e-12)
    assert list(k.n_samples) == [150 * 199 * 3, 150 * 193 * 3]
    with pytest.raises(AnalysisError, match="volume fraction"):
        SeedPool([tmp_path / "a.h5", tmp_path / "c.h5"], "tracer")


def test_sweep_recovers_linear_law(tmp_path):
    # Tracers diffuse with D = D0 + alpha phi_v (D0 = 0.34, alpha = 81.3) at phi_v from
    # 0 to 2.1 % (10-40 swimmers of radius 1 in a box of 20), plus one scene at 5.2 %
    # off the line that phi_max must exclude. Per-scene D has ~1.5 % se, giving se(alpha)
    # ~ 3: alpha off by 10 % or the 5.2 % scene included would fail.
    rng = np.random.default_rng(4)
    d0, alpha = 0.34, 81.3
    one = 4 / 3 * math.pi / 20.0**3
    files = []
    for i, n in enumerate([0, 10, 10, 20, 40, 100]):
        d = d0 + alpha * n * one if n < 100 else 2.0  # the semi-dilute point breaks the law
        files.append(tmp_path / f"s{i}.h5")
        _scene_file(files[-1], rng, n, d)
    groups = group_by_phi(files)
    assert [len(g) for _, g in groups] == [1, 2, 1, 1, 1]  # the two 10-swimmer files are seeds
    with TrajectoryFile(files[4]) as t:
        assert swimmer_volume_fraction(t) == pytest.approx(40 * one)
    points, law = sweep(files, "tracer", phi_max=0.022)
    assert law.n_scenes == 4
    assert abs(law.alpha - alpha) < 3 * law.alpha_se and law.alpha_se < 8
    assert abs(law.d0 - d0) < 3 * law.d0_se
    fixed = fit_dilute_law(
        [p.phi_v for p in points], [p.fit.d_eff for p in points], [p.fit.d_eff_se for p in points], d0=d0
    )
    assert fixed.d0_fixed and abs(fixed.alpha - alpha) < 3 * fixed.alpha_se


def test_dilute_law_exact_points():
    # Deterministic: exact points on the line give the line back.
    phi = np.array([0.0, 0.004, 0.008, 0.016, 0.022, 0.05])
    law = fit_dilute_law(phi, 0.28 + 81.3 * phi, np.full(6, 0.01))
    assert law.alpha == pytest.approx(81.3) and law.d0 == pytest.approx(0.28) and law.n_scenes == 5
    with pytest.raises(AnalysisError, match="at least 2"):
        fit_dilute_law([0.05], [1.0], [0.1])


def test_gaussian_time_needs_kappa_to_rise_and_fall():
    """Kappa small at the first lags (short-time Gaussian), peaking at 2.4, falling back:
    the Gaussianity time is the first lag after the peak below the threshold, never the
    first lag (which a 'first |kappa| below threshold' rule would report)."""
    from squirmsim.analysis.kurtosis import KurtosisResult

    lags = np.array([0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0])
    k = np.array([0.02, 0.5, 2.4, 1.0, 0.3, 0.05, 0.02])
    res = KurtosisResult(lags, np.arange(1, 8), k, np.full(7, 0.01), lags, np.full(7, 100))
    assert res.gaussian_time_and_status(0.1) == (0.5, "reached")
    res.kurtosis = np.array([0.02, 0.5, 2.4, 1.0, 0.3, 0.2, 0.15])
    assert res.gaussian_time_and_status(0.1) == (None, "not reached")
    res.kurtosis = np.array([0.02, -0.05, 0.03, np.nan, 0.01, 0.0, 0.02])
    assert res.gaussian_time_and_status(0.1) == (None, "never non-Gaussian")
