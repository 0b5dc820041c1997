"""The paper's interaction cases differ only in their hydrodynamics (issue 11).

Case (i) (passive spheres), (ii) (swimmers without squirming flow) and (iii) (the full
model, configs/paper/phi_2.2.toml) must resolve to the same steric barrier: Delmotte's
F_ref = 4 · 6πηaU of the swimmers (model.md §4). The scenes are shrunk (box, counts,
tolerance) so the engine builds in seconds; none of that enters the barrier strength.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from squirmsim.model import Model
from squirmsim.scene import load_scene

PAPER = Path(__file__).resolve().parents[1] / "configs" / "paper"
SMALL = [
    "domain.box=30.0",
    'domain.grid="auto"',
    "species.tracer.count=4",
    "species.squirmer.count=2",
    "solver.tolerance=1e-2",
]


def _model(stem):
    return Model(load_scene(PAPER / f"{stem}.toml", SMALL), threads=1)


def test_case_i_has_the_barrier_of_case_iii():
    sc = load_scene(PAPER / "phi_2.2.toml", SMALL)
    sw = next(s for s in sc.species if s.name == "squirmer")
    want = 4.0 * 6.0 * math.pi * sc.viscosity * sw.radius * sw.swim_speed  # model.md §4
    got = {stem: _model(stem).barrier.strength for stem in ("case_i_passive_2.2", "case_ii_noflow_2.2", "phi_2.2")}
    assert sc.steric.strength is None  # case (iii) is Delmotte's default, not a copied number
    for stem, f in got.items():
        assert abs(f / want - 1) < 1e-12, (stem, f, want)
    # and the barrier is the only steric setting that could differ: range and stop too
    models = [_model(s) for s in ("case_i_passive_2.2", "phi_2.2")]
    assert models[0].barrier.range == models[1].barrier.range
    assert models[0].barrier.overlap_stop == models[1].barrier.overlap_stop


def test_chlamydomonas_scenes_follow_the_tuned_rule():
    """beta = 0.12 is the fitted gait unchanged; beta = 0.5 is its B2 x 0.5/0.12."""
    beats = {}
    for b in ("0.12", "0.5"):
        m = _model(f"chlamy_beta_{b}_2.2")
        t = np.arange(64) * 0.0189 / 64
        U, _, B2 = np.array([m.beat.modes(ti) for ti in t])[:, :, 0].T
        assert abs(U.mean() / 100.0 - 1) < 1e-13
        beats[b] = (U, B2)
    U12, B12 = beats["0.12"]
    U5, B5 = beats["0.5"]
    np.testing.assert_array_equal(U12, U5)
    np.testing.assert_allclose(B5, B12 * 0.5 / 0.12, rtol=1e-12, atol=1e-12 * 100)
    assert abs(B12.mean() / (1.5 * U12.mean()) - 4.5347 / (1.5 * 49.54)) < 1e-12


PAPER_LAGS = (0.06, 0.12, 0.3, 2.0)  # the paper's PDF lags (configs/paper/paper_size_report.py LAGS)


def test_every_paper_scene_stores_frames_on_the_papers_lags():
    """A scene's dt and frame stride change together: the frame interval divides the
    paper's lags and the run, and checkpoints fall every 0.5 s. A dt of 2.5e-3 left at
    every = 5 (0.0125 s frames) fails, as would a dt whose 4 s is not a whole step count."""
    scenes = sorted(PAPER.glob("*.toml"))
    assert len(scenes) == 13
    for path in scenes:
        sc = load_scene(path)
        dt, steps = sc.time.dt, sc.time.steps
        assert abs(steps * dt - 4.0) < 1e-9, (path.name, steps, dt)
        frame = sc.output.every * dt
        for lag in PAPER_LAGS:
            k = lag / frame
            assert abs(k - round(k)) < 1e-6 and round(k) >= 1, (path.name, lag, frame)
        assert abs(sc.output.checkpoint_every * dt - 0.5) < 1e-9, (path.name, sc.output.checkpoint_every)
        assert steps % sc.output.every == 0, path.name
