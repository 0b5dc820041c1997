"""configs/film/film_report.py on a synthetic film sweep (issue 23's study script).

Tracers diffuse in the film's plane with D = D0 + A phi^1.5 (D0 the film's kT <mu_par>,
as the report computes it) and are held between the walls in z (redrawn each frame): the
report must find each D_eff, D_eff/D0 and the exponent 1.5; a report that pooled z
(D_eff off by ~20x), used another D0 (0.34 or the cube's instead of the film's 0.300
moves n by ~0.5) or dropped the concentrations fails.

Power (Qian et al. 1991: the MSD at lag t over a run T has relative variance ~4t/(3T)
per tracer and direction): the fit to 0.875 s over 3.5 s with 4 seeds x 400 tracers x 2
directions gives D_eff to ~0.9 % (the report's errors across the 4 seeds: 0.5-0.6 %), so
4 % is > 4 SE; D - D0 at phi = 2 % is a quarter of D, so n is known to ~0.05 (reported
0.014) and 0.2 is 4 SE. The report's own errors are checked to be of that size, not
relied on.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from .scripts import load_script
from .test_analysis_synth import write_trajectory

BOX = [20.0, 20.0, 10.0]
FILM = '[domain]\nbox = [20.0, 20.0, 10.0]\nwalls = "stress-free"\n'
DT, FRAMES, TRACERS, A, N = 0.01, 401, 400, 30.0, 1.5
SEEDS = (1, 2, 3, 4)
PHIS = (0.02, 0.05, 0.1)


def _load():
    return load_script("configs/film/film_report.py")


def _film_run(path, rng, d, squirmer_radius=None):
    """Tracers of in-plane D d; with squirmer_radius, one resting squirmer of that radius
    (the spot check's concentration is read from the file)."""
    x = np.empty((FRAMES, TRACERS, 3))
    steps = rng.normal(0.0, np.sqrt(2 * d * DT), (FRAMES - 1, TRACERS, 2))
    x[:, :, :2] = rng.uniform(0, 20.0, (1, TRACERS, 2)) + np.concatenate(
        [np.zeros((1, TRACERS, 2)), np.cumsum(steps, 0)]
    )
    x[:, :, 2] = rng.uniform(1.0, 9.0, (FRAMES, TRACERS))
    species = {"tracer": {"unwrapped": x, "radius": 1.0}}
    if squirmer_radius is not None:
        species["squirmer"] = {"unwrapped": np.full((FRAMES, 1, 3), 5.0), "radius": squirmer_radius}
    write_trajectory(path, species, BOX, DT, scene=FILM)


def _sweep_json(folder, runs):
    (folder / "sweep.json").write_text(json.dumps({"scene": "film.toml", "vary": {}, "runs": runs}))


def _spot_check(root, rng, d, phi):
    """fcm_10.0: one run (seed 1) at volume fraction phi (one squirmer of the radius for it)."""
    folder = root / "fcm_10.0"
    folder.mkdir()
    radius = (phi * float(np.prod(BOX)) * 3.0 / (4.0 * np.pi)) ** (1.0 / 3.0)
    _film_run(folder / "seed-1.h5", rng, d, squirmer_radius=radius)
    _sweep_json(folder, [{"name": "seed-1", "values": {}, "seed": 1, "path": "seed-1.h5", "status": "done"}])


# the bulk study's paper_size.json, as configs/paper/paper_size_report.py writes it (the keys read)
BULK_D0 = 0.33
BULK = {
    "scenes": [
        {"scene": "phi_0", "method": "fcm", "phi_v": 0.0, "D_eff": BULK_D0, "D_eff_err": 0.001},
        {"scene": "phi_5", "method": "fast", "phi_v": 0.0499, "D_eff": 4.4, "D_eff_err": 0.1},
        {"scene": "phi_5", "method": "fcm", "phi_v": 0.0499, "D_eff": 99.0, "D_eff_err": 0.1},
        {"scene": "phi_15", "method": "fast", "phi_v": 0.15, "D_eff": 15.0, "D_eff_err": 0.1},
        {"scene": "case_i_passive_2.2", "method": "fast", "phi_v": 0.02, "D_eff": 99.0, "D_eff_err": 0.1},
    ]
}


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    mod = _load()
    d0 = mod.film_d0(BOX)
    root = tmp_path_factory.mktemp("film")
    folder = root / "film_10.0"
    folder.mkdir()
    rng = np.random.default_rng(23)
    runs = []
    for phi in PHIS:
        for seed in SEEDS:
            name = f"volume_fraction-{phi:g}_seed-{seed}"
            _film_run(folder / f"{name}.h5", rng, d0 + A * phi**N)
            runs.append(
                {
                    "name": name,
                    "values": {"species.squirmer.volume_fraction": phi},
                    "seed": seed,
                    "path": f"{name}.h5",
                    "status": "done",
                }
            )
    runs.append({**runs[-1], "name": "running", "seed": 5, "path": "missing.h5", "status": "running"})
    _sweep_json(folder, runs)
    _spot_check(root, rng, SPOT_FACTOR * (d0 + A * 0.05**N), 0.05)
    (root / "paper_size.json").write_text(json.dumps(BULK))
    docs = root / "docs"
    assert mod.main([str(root), str(docs), "--bulk", str(root / "paper_size.json")]) == 0
    out = json.loads((docs / "film.json").read_text())
    return out["film_10.0"], d0, docs, out


# the spot check's D, against the fast runs' at its concentration: 1.3x is ~30 of one
# seed's SDs (~1 % of D) away
SPOT_FACTOR = 1.3


def test_report_finds_each_in_plane_d_eff_and_d0(report):
    film, d0, docs, _ = report
    assert film["d0"] == pytest.approx(d0)
    assert [r["phi_v"] for r in film["rows"]] == list(PHIS)
    for r in film["rows"]:
        truth = d0 + A * r["phi_v"] ** N
        assert r["seeds"] == len(SEEDS)
        assert r["d_eff"] == pytest.approx(truth, rel=0.04)
        assert 0.002 < r["d_eff_err"] / truth < 0.03  # across the seeds: of the size stated
        assert r["d_eff_over_d0"] == pytest.approx(r["d_eff"] / d0)
        # the figure's curve: increasing lags within the run, <dx^2>/(2 dt) of the walk
        t, d = np.array(r["msd_curve"]["t"]), np.array(r["msd_curve"]["d"])
        assert len(t) >= 10 and np.all(np.diff(t) > 0) and t[-1] <= 4.0
        assert np.median(d) == pytest.approx(truth, rel=0.05)
    assert "film_10.0" in (docs / "film_tables.md").read_text()
    assert (docs / "msd_films.png").stat().st_size > 10_000


def test_report_finds_the_power_law(report):
    pl = report[0]["power_law"]
    assert abs(pl["n"] - N) <= 0.2 and 0.005 < pl["n_err"] < 0.2, pl
    assert len(pl["local"]) == 2 and all(abs(x["n"] - N) <= 0.3 for x in pl["local"])


def test_power_law_of_exact_points():
    mod = _load()
    phis = np.array([0.01, 0.03, 0.09])
    pl = mod.power_law(phis, 0.3 + 5.0 * phis**0.7, 0.01 * np.ones(3), 0.3)
    assert pl["n"] == pytest.approx(0.7, abs=1e-9) and pl["chi2_dof"] < 1e-12
    assert all(x["n"] == pytest.approx(0.7, abs=1e-9) for x in pl["local"])


def test_report_sets_the_full_models_spot_check_beside_the_fast_runs(report):
    """The fcm run's D_eff (1.3x the fast runs' at its 5 %, read from its squirmer's
    volume) found to 4 %, matched to the fast runs at 5 % (those at 2 and 10 % differ by
    40-100 %), and the difference ~30 seed SDs (~66 in the mean's SEs): a report that matched the wrong row or
    scaled z by the mean's SE rather than one seed's scatter misses the bounds."""
    film, d0, _, out = report
    (check,) = out["spot_checks"]
    fast = next(r for r in film["rows"] if r["phi_v"] == 0.05)
    assert check["phi_v"] == pytest.approx(0.05, rel=1e-9) and check["seed"] == 1
    assert check["fcm"]["d_eff"] == pytest.approx(SPOT_FACTOR * (d0 + A * 0.05**N), rel=0.04)
    assert check["fast_mean"]["d_eff"] == fast["d_eff"]
    sd = fast["d_eff_err"] * np.sqrt(len(SEEDS))
    want = (check["fcm"]["d_eff"] - fast["d_eff"]) / (sd * np.sqrt(1 + 1 / len(SEEDS)))
    assert check["z"] == pytest.approx(want) and 15 < check["z"] < 50  # measured 29.5


def test_report_tabulates_the_films_against_the_bulk(report):
    """Each bulk fast scene phi_<x> (not the fcm duplicate, not the case scenes) with a
    film row at its concentration: the bulk's D_eff over its phi_0 D0, the film's own
    D_eff/D0; concentrations without a film row (15 %) left out."""
    film, d0, docs, out = report
    (row,) = out["towards_bulk"]
    assert row["phi_v"] == 0.0499 and row["bulk"] == pytest.approx(4.4 / BULK_D0)
    fast = next(r for r in film["rows"] if r["phi_v"] == 0.05)
    assert row["films"]["10"]["value"] == pytest.approx(fast["d_eff_over_d0"])
    assert row["films"]["10"]["err"] == pytest.approx(fast["d_eff_err"] / d0)
    text = (docs / "film_tables.md").read_text()
    assert "Towards the bulk" in text and "spot checks" in text
