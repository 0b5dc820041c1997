"""In a film the displacement statistics pool the plane's x and y only.

Across a film the walls bound the displacement: it is not transport, and mixed into the
PDFs, kurtosis, rescaled PDFs or velocity autocorrelation it would make an in-plane
Gaussian look non-Gaussian and change every width. The synthetic film below has in-plane
Brownian motion (D = 1) and a z coordinate redrawn uniformly between the walls every
frame (var Δz = 2 (8²/12) = 10.7 against the plane's 2 D Δt = 0.2 at one frame), so any
statistic that lets z in misses its in-plane value by far more than its tolerance; the
same file declared periodic is the control that shows it.

Power: 400 tracers × 200 frames give 1.6e5 in-plane displacements at one frame, a relative
standard error of sqrt(2/n) = 0.35 % on the variance (more at longer lags, whose origins
overlap: ~1.5 % at 10 frames) and sqrt(24/n) = 0.012 on the excess kurtosis. The
tolerances (4 % on variances, 0.1 on the kurtosis) are > 3 SE; pooling z gives 18x the
variance and an excess kurtosis of 3.7.
"""

from __future__ import annotations

import numpy as np
import pytest

from squirmsim.analysis.kurtosis import kurtosis_vs_lag
from squirmsim.analysis.msd import scene_msd
from squirmsim.analysis.pdf import displacement_pdfs
from squirmsim.analysis.pool import SeedPool
from squirmsim.analysis.read import AnalysisError
from squirmsim.analysis.rescaled import rescaled_pdfs
from squirmsim.analysis.tasks import run_msd
from squirmsim.analysis.vacf import scene_vacf

from .test_analysis_synth import write_trajectory

D, FRAME_DT, N, FRAMES = 1.0, 0.1, 400, 201
BOX = [40.0, 40.0, 10.0]
FILM = '[domain]\nbox = [40.0, 40.0, 10.0]\nwalls = "stress-free"\n'
BULK = "[domain]\nbox = [40.0, 40.0, 10.0]\n"


def _film_paths(seed=7):
    rng = np.random.default_rng(seed)
    x = np.empty((FRAMES, N, 3))
    steps = rng.normal(0.0, np.sqrt(2 * D * FRAME_DT), (FRAMES - 1, N, 2))
    x[:, :, :2] = rng.uniform(0, 40.0, (1, N, 2)) + np.concatenate([np.zeros((1, N, 2)), np.cumsum(steps, 0)])
    x[:, :, 2] = rng.uniform(1.0, 9.0, (FRAMES, N))  # bounded by the walls, no transport
    return {"tracer": {"unwrapped": x, "radius": 1.0}}


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("film")
    species = _film_paths()
    film, bulk = d / "film.h5", d / "bulk.h5"
    write_trajectory(film, species, BOX, FRAME_DT, scene=FILM)
    write_trajectory(bulk, species, BOX, FRAME_DT, scene=BULK)
    return film, bulk


def _pool(path):
    return SeedPool([path], "tracer")


def test_film_pdfs_are_the_planes(files):
    film, bulk = files
    with _pool(film) as p:
        assert p.axes == (0, 1)
        pdfs = displacement_pdfs(p, [1, 10])
    for q in pdfs:
        assert q.std**2 / (2 * q.lag) == pytest.approx(D, rel=0.04)
        assert len(q.drift) == 2
        assert q.n == 2 * N * (FRAMES - q.frame_lag)
    with _pool(bulk) as p:  # the control: z pooled
        bad = displacement_pdfs(p, [1])[0]
    assert bad.std**2 / (2 * bad.lag) > 5 * D


def test_film_kurtosis_and_rescaled_pdfs_see_the_planes_gaussian(files):
    film, bulk = files
    with _pool(film) as p:
        k = kurtosis_vs_lag(p, [1, 10])
        r = rescaled_pdfs(p, [1, 10], d_eff=D)
    assert np.all(np.abs(k.kurtosis) < 0.1)
    assert k.msd / (2 * k.lags) == pytest.approx([D, D], rel=0.04)
    for lag in r:
        assert lag.variance == pytest.approx(1.0, rel=0.04)
    with _pool(bulk) as p:
        assert kurtosis_vs_lag(p, [1]).kurtosis[0] > 2.0


def test_film_vacf_integrates_to_the_planes_diffusivity(files):
    film, bulk = files
    with _pool(film) as p:
        v = scene_vacf(p, 20)
        m = scene_msd(p, 21)
    c, _ = v.c()
    d, _ = v.d_running()
    assert c[0] == pytest.approx(2 * 2 * D / FRAME_DT, rel=0.04)  # <|v|^2> over x, y
    assert d[-1] == pytest.approx(D, rel=0.05)
    assert m.pooled[20] / (2 * m.lags[20]) == pytest.approx(D, rel=0.05)
    with _pool(bulk) as p:  # z's anticorrelated velocities integrate to nothing: 2/3 of D
        db, _ = scene_vacf(p, 20).d_running()
    assert db[-1] == pytest.approx(2 * D / 3, rel=0.05)


def _msd_se_at_one_frame(path, out):
    with _pool(path) as p:
        run_msd(p, out, figures_on=False)
    rows = (out / "msd.csv").read_text().splitlines()
    head = rows[1].split(",")
    return float(rows[3].split(",")[head.index("msd_se")]), rows[0]


def test_film_msd_errors_are_the_planes(files, tmp_path):
    """The MSD table's block error in the plane: ~msd sqrt(2/n) = 7e-4 at one frame (n = 1.6e5
    in-plane displacements over 8 blocks: measured 7.0e-4); with z's bounded jumps in it, 1.4e-2."""
    film, bulk = files
    (tmp_path / "film").mkdir()
    (tmp_path / "bulk").mkdir()
    se, header = _msd_se_at_one_frame(film, tmp_path / "film")
    assert se < 3e-3
    assert "averaged over x, y;" in header and "tracer blocks" in header
    se_bulk, _ = _msd_se_at_one_frame(bulk, tmp_path / "bulk")
    assert se_bulk > 10 * se


def test_a_film_and_a_box_are_not_pooled(files):
    with pytest.raises(AnalysisError, match="walls differ"):
        SeedPool(list(files), "tracer")
