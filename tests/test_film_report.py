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


def _film_run(path, rng, d):
    x = np.empty((FRAMES, TRACERS, 3))
    steps = rng.normal(0.0, np.sqrt(2 * d * DT), (FRAMES - 1, TRACERS, 2))
    x[:, :, :2] = rng.uniform(0, 20.0, (1, TRACERS, 2)) + np.concatenate(
        [np.zeros((1, TRACERS, 2)), np.cumsum(steps, 0)]
    )
    x[:, :, 2] = rng.uniform(1.0, 9.0, (FRAMES, TRACERS))
    write_trajectory(path, {"tracer": {"unwrapped": x, "radius": 1.0}}, BOX, DT, scene=FILM)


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
    (folder / "sweep.json").write_text(json.dumps({"scene": "film.toml", "vary": {}, "runs": runs}))
    docs = root / "docs"
    assert mod.main([str(root), str(docs)]) == 0
    return json.loads((docs / "film.json").read_text())["film_10.0"], d0, docs


def test_report_finds_each_in_plane_d_eff_and_d0(report):
    film, d0, docs = report
    assert film["d0"] == pytest.approx(d0)
    assert [r["phi_v"] for r in film["rows"]] == list(PHIS)
    for r in film["rows"]:
        truth = d0 + A * r["phi_v"] ** N
        assert r["seeds"] == len(SEEDS)
        assert r["d_eff"] == pytest.approx(truth, rel=0.04)
        assert 0.002 < r["d_eff_err"] / truth < 0.03  # across the seeds: of the size stated
        assert r["d_eff_over_d0"] == pytest.approx(r["d_eff"] / d0)
    assert "film_10.0" in (docs / "film_tables.md").read_text()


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
