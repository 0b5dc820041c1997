"""configs/paper/differences_report.py on synthetic sweep folders (issue 21's study script).

Brownian tracers of known D, one run with a known uniform drift: the report must find
D at every lag (within 4 standard errors, errors across the two seeds or the tracer
blocks of one), the drift in the run that has it, remove it (the drifted run's MSD has
(v τ)² more per direction before and D after), leave incomplete runs out, and merge
`box_size_check` and `long_time` into paper_size.json. A report that read the wrong
window, the wrong lag or a drift-carrying MSD as diffusion fails these.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from .scripts import load_script
from .test_analysis_synth import brownian, swimmers, write_trajectory

DT, L, TRACERS, D = 0.01, 20.0, 80, 0.5
DRIFT = np.array([0.6, 0.0, -0.3])  # µm/s: (v τ)² = 0.45 τ² over D's 2 D τ = τ per direction


def _load():
    return load_script("configs/paper/differences_report.py")


def _run(path, rng, frames, drift=None):
    x = brownian(rng, TRACERS, frames, D, DT, L)
    if drift is not None:
        x = x + (np.arange(frames) * DT)[:, None, None] * drift
    sw, p = swimmers(rng, 2, frames, 1.0, DT, L)
    species = {
        "squirmer": {"unwrapped": sw, "radius": 1.0, "swim_speed": 1.0, "beta": 0.5, "orientation": p},
        "tracer": {"unwrapped": x, "radius": 0.2},
    }
    write_trajectory(path, species, L, DT)


def _sweep(root, stage, frames, statuses, rng, drift_seed=None):
    folder = root / stage
    folder.mkdir()
    runs = []
    for seed, status in enumerate(statuses, start=1):
        if status == "done":
            _run(folder / f"seed-{seed}.h5", rng, frames, DRIFT if seed == drift_seed else None)
        runs.append({"name": f"seed-{seed}", "values": {}, "seed": seed, "path": f"seed-{seed}.h5", "status": status})
    (folder / "sweep.json").write_text(json.dumps({"scene": "s.toml", "vary": {}, "runs": runs}))


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    root = tmp_path_factory.mktemp("differences")
    rng = np.random.default_rng(2112)
    _sweep(root, "long_2.2", 1201, ["done", "done", "running"], rng)  # 12 s: lags to 10 s
    _sweep(root, "long_10", 1201, ["done", "done"], rng, drift_seed=2)  # seed 2 drifts
    _sweep(root, "box230_2.2", 401, ["done"], rng, drift_seed=1)  # one seed, 4 s, drifting
    docs = root / "docs"
    docs.mkdir()
    (docs / "paper_size.json").write_text(json.dumps({"alpha": 74.7, "scenes": []}))
    mod = _load()
    assert mod.main([str(root), str(docs), "--no-figures"]) == 0
    return json.loads((docs / "differences.json").read_text()), docs


def _within(d, truth, k=4.0, lag=None, files=1, duration=None):
    """|value - truth| <= k standard errors: the reported one, or where the lag is a large
    part of the run, the MSD's own (Qian et al. 1991, overlapping origins: relative variance
    ~ 4τ/(3T) per tracer and direction), which two seeds' spread can underestimate badly."""
    se = d["err"]
    if lag is not None:
        se = max(se, truth * np.sqrt(4 * lag / (3 * duration) / (3 * TRACERS * files)))
    return abs(d["value"] - truth) <= k * se


def test_d_at_every_lag_and_window(result):
    res, _ = result
    (g,) = res["long_2.2"]["groups"]
    assert res["long_2.2"]["not_complete"] == ["seed-3"]
    assert g["seeds"] == [1, 2] and g["errors"] == "seeds" and g["tracers"] == TRACERS and g["squirmers"] == 2
    assert g["window"] == {"skip": 0.5, "until": 4.0}
    for key in ("d_window", "d_long", "d_long_drift_removed"):
        span = 3.5 if key == "d_window" else g["duration"] - 0.5
        for lag, d in g[key].items():
            assert _within(d, D, lag=float(lag), files=2, duration=span), (key, lag, d)
    assert set(g["d_long"]) == {"0.12", "0.3", "1", "2", "5", "10"}
    for s in g["late_slopes"].values():
        assert _within(s, D, lag=10.0, files=2, duration=g["duration"] - 0.5)
    for half in g["halves"].values():
        span = half["to"] - half["from"]
        assert all(_within(d, D, lag=float(x), files=2, duration=span) for x, d in half["d"].items())
    assert _within(g["d_eff_window_fit"], D)


def test_long_run_drift_removed_from_its_own_file(result):
    res, _ = result
    (g,) = res["long_10"]["groups"]
    assert [d["file"] for d in g["drifts"]] == ["seed-1.h5", "seed-2.h5"]
    assert np.allclose(g["drifts"][0]["velocity"], 0.0, atol=4 * max(g["drifts"][0]["velocity_se"]))
    span = g["duration"] - 0.5
    for lag, d in g["d_long_drift_removed"].items():
        assert _within(d, D, lag=float(lag), files=2, duration=span), (lag, d)
    for sl in g["late_slopes_drift_removed"].values():
        assert _within(sl, D, lag=10.0, files=2, duration=span)
    assert g["late_slopes"]["5-10"]["value"] > D + 0.5 * float(DRIFT @ DRIFT) * 7.5 / 3.0 / 2.0  # the drift's slope
    # with the drift: one file of two carries (v τ)² / 3 pooled over x, y, z
    excess = float(DRIFT @ DRIFT) * 5.0 / 6.0 / 2.0
    # the same tracers with and without it: the difference is the drift's alone, up to the
    # cross term 2 v τ ⟨Δx_Brownian⟩ (~ v τ sqrt(2 D τ / 80) per direction: ~10 % of it here)
    diff = g["d_long"]["5"]["value"] - g["d_long_drift_removed"]["5"]["value"]
    assert diff == pytest.approx(excess, rel=0.25)


def test_drift_found_and_removed(result):
    res, _ = result
    (g,) = res["box230_2.2"]["groups"]
    (dr,) = g["drifts"]
    v, se = np.array(dr["velocity"]), np.array(dr["velocity_se"])
    assert np.all(np.abs(v - DRIFT) <= 4 * se + 1e-12)
    # the swimmers' volume flux beside it: φ_v of 2 spheres of radius 1, U = 1, their mean p
    fl = dr["swimmer_flux"]
    assert fl["phi_v"] == pytest.approx(2 * 4 / 3 * np.pi / L**3, rel=1e-12)
    q = np.array(fl["flux"])
    assert np.allclose(q, fl["phi_v"] * 1.0 * np.array(fl["mean_orientation"]), rtol=1e-12)
    assert dr["backflow_factor"] == pytest.approx(-(v @ q) / (q @ q), rel=1e-9)
    # 4 s: no long-run keys, the window's MSD carries the drift's (v τ)² / 3 pooled over x, y, z
    assert "d_long" not in g
    d2 = g["d_window"]["2"]
    assert _within(d2, D + float(DRIFT @ DRIFT) * 2.0 / 6.0)
    assert not _within(d2, D, 2.0)


def test_paper_size_keys_merged(result):
    _, docs = result
    doc = json.loads((docs / "paper_size.json").read_text())
    assert doc["alpha"] == 74.7  # kept
    assert [b["scene"] for b in doc["box_size_check"]] == ["long_2.2", "box230_2.2", "long_10"]
    assert [b["scene"] for b in doc["long_time"]] == ["long_2.2", "long_10"]
    lt = doc["long_time"][0]
    assert lt["seeds"] == 2 and set(lt["long_time_slope"]) == {"2-5", "5-10"}
    assert "| long_2.2 |" in (docs / "differences_tables.md").read_text()
