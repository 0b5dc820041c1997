"""configs/paper/paper_size_report.py on a tiny sweep-like folder (issue 11, the report).

Synthetic trajectories (no simulation): three <method>_<scene> sweep folders, one with a
run still going and one with nothing complete. The report's JSON must follow the issue's
schema, carry the D_eff, errors and seed counts `squirmsim analyze` gives for the same
complete files, read the sizes from the files, leave incomplete runs out, and not redo an
analysis whose inputs have not changed.
"""

from __future__ import annotations

import csv
import json
import math
import os
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from squirmsim.analysis.cli import analyze
from squirmsim.analysis.concentration import fit_dilute_law

from .scripts import load_script
from .test_analysis_synth import brownian, swimmers, write_trajectory

DT, FRAMES, L, TRACERS = 0.01, 210, 20.0, 60  # 2.09 s: the report's longest lag (2 s) fits
D0, ALPHA = 0.34, 81.3
ONE = 4 / 3 * math.pi / L**3  # phi_v of one swimmer of radius 1


def _load_report():
    return load_script("configs/paper/paper_size_report.py")


def _run_file(path, rng, n_swimmers):
    species = {}
    if n_swimmers:
        x, p = swimmers(rng, n_swimmers, FRAMES, 1.0, DT, L)
        species["squirmer"] = {"unwrapped": x, "radius": 1.0, "swim_speed": 1.0, "beta": 0.5, "orientation": p}
    d = D0 + ALPHA * n_swimmers * ONE
    species["tracer"] = {"unwrapped": brownian(rng, TRACERS, FRAMES, d, DT, L), "radius": 0.2}
    write_trajectory(path, species, L, DT)


def _sweep(root, name, n_swimmers, statuses, rng):
    """A `squirmsim sweep`-like folder: seed-<i>.h5 per run (none for a queued one), sweep.json."""
    folder = root / name
    folder.mkdir()
    runs = []
    for seed, status in enumerate(statuses, start=1):
        if status != "queued":
            _run_file(folder / f"seed-{seed}.h5", rng, n_swimmers)
        runs.append(
            {
                "name": f"seed-{seed}",
                "values": {},
                "seed": seed,
                "path": f"seed-{seed}.h5",
                "status": status,
                "wall_s": 1.0,
                "error": None,
            }
        )
    (folder / "sweep.json").write_text(json.dumps({"scene": f"{name}.toml", "vary": {}, "runs": runs}))
    return [str(folder / f"seed-{i}.h5") for i, s in enumerate(statuses, start=1) if s == "done"]


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    root = tmp_path_factory.mktemp("paper_size")
    rng = np.random.default_rng(21)
    done = {
        ("fcm", "phi_0"): _sweep(root, "fcm_phi_0", 0, ["done"], rng),  # one seed: tracer-block errors
        ("fast", "phi_0.4"): _sweep(root, "fast_phi_0.4", 8, ["done", "done"], rng),
        # 43 swimmers: phi_v = 2.25 %, over 2.2 %, as 64 squirmers at "2.2 %" are (2.2034 %)
        ("fast", "phi_2.2"): _sweep(root, "fast_phi_2.2", 43, ["done", "running", "done"], rng),
    }
    done[("fcm", "phi_2.2")] = _sweep(root, "fcm_phi_2.2", 43, ["done"], rng)  # a spot check, not in the fit
    _sweep(root, "fast_phi_5", 96, ["queued"], rng)  # nothing complete: no entry
    docs = root / "docs"
    mod = _load_report()
    assert mod.main([str(root), str(docs), "--no-figures", "--skip", "0"]) == 0
    return mod, root, docs, done


def test_json_schema_and_numbers_match_squirmsim_analyze(report, tmp_path):
    mod, root, docs, done = report
    doc = json.loads((docs / "paper_size.json").read_text())
    assert set(doc) == {"alpha", "alpha_err", "scenes", "dilute_fit"}  # the schema, and the fit behind alpha
    schema = {"scene", "box", "tracers", "squirmers", "method", "seeds", "duration", "D_eff", "D_eff_err"}
    got = {(e["method"], e["scene"]): e for e in doc["scenes"]}
    assert set(got) == set(done)  # fast_phi_5 (queued only) left out
    for key, files in done.items():
        e = got[key]
        assert schema <= set(e)
        n_sw = {"phi_0": 0, "phi_0.4": 8, "phi_2.2": 43}[key[1]]
        assert (e["box"], e["tracers"], e["squirmers"]) == (L, TRACERS, n_sw)
        assert e["duration"] == pytest.approx((FRAMES - 1) * DT)
        assert e["seeds"] == len(files) and e["seed_ids"] == [int(Path(f).stem[5:]) for f in files]
        # the same numbers as `squirmsim analyze msd` on the complete files
        out = tmp_path / f"{key[0]}_{key[1]}"
        args = ["msd", *files, "--species", "tracer", "-o", str(out), "--no-figures"]
        r = CliRunner().invoke(analyze, args + (["--errors", "seeds"] if len(files) > 1 else []))
        assert r.exit_code == 0, r.output
        msd = json.loads((out / "summary.json").read_text())["msd"]
        assert e["D_eff"] == pytest.approx(msd["d_eff"], rel=1e-12)
        # <Δx²>/(2Δt) at 0.3 s from the same analysis' MSD table; Brownian tracers: near d
        rows = [r for r in csv.DictReader(x for x in open(out / "msd.csv") if not x.startswith("#"))]
        at = next(r for r in rows if abs(float(r["lag"]) - 0.3) < 1e-6)
        assert e["msd_over_2dt"]["0.3"]["value"] == pytest.approx(float(at["msd"]) / 0.6, rel=1e-12)
        d = D0 + ALPHA * n_sw * ONE
        assert abs(e["msd_over_2dt"]["0.3"]["value"] - d) < 0.15 * d
        assert e["D_eff_err"] == pytest.approx(msd["d_eff_se"], rel=1e-12)
        assert e["errors"] == ("seeds" if len(files) > 1 else "tracer blocks")
        assert math.isfinite(e["kurtosis_0.12"]) and math.isfinite(e["kurtosis_0.12_err"])
    # the running seed-3 of phi_2.2 is not in its analysis
    inputs = json.loads((root / "analysis/fast_phi_2.2/summary.json").read_text())["inputs"]
    assert inputs["files"] == done[("fast", "phi_2.2")] and inputs["errors"] == "seeds"
    # alpha: the weighted dilute fit over the three scenes (phi_2.2 chosen by its nominal
    # phi_v), near the synthetic truth
    pts = [got[k] for k in (("fcm", "phi_0"), ("fast", "phi_0.4"), ("fast", "phi_2.2"))]
    law = fit_dilute_law([p["phi_v"] for p in pts], [p["D_eff"] for p in pts], [p["D_eff_err"] for p in pts], 1.0)
    assert law.n_scenes == 3 and pts[2]["phi_v"] > 0.022
    birge = max(1.0, math.sqrt(law.chi2_per_dof))  # the error scaled by the scatter where it exceeds the bars
    assert doc["alpha"] == pytest.approx(law.alpha, rel=1e-12)
    assert doc["alpha_err"] == pytest.approx(law.alpha_se * birge)
    assert doc["dilute_fit"]["chi2_per_dof"] == pytest.approx(law.chi2_per_dof)
    assert abs(doc["alpha"] - ALPHA) < 4 * doc["alpha_err"]
    tables = (docs / "paper_size_tables.md").read_text()
    assert "fast_phi_2.2 (seed-2)" in tables and "fast_phi_5 (seed-1)" in tables
    a, b = got[("fcm", "phi_2.2")], got[("fast", "phi_2.2")]
    z = (a["D_eff"] - b["D_eff"]) / math.hypot(a["D_eff_err"], b["D_eff_err"])
    pm = [f"{e['D_eff']:.3f} ± {e['D_eff_err']:.3f}" for e in (a, b)]
    row = f"| phi_2.2 | D_eff (µm²/s) | {pm[0]} | {pm[1]} "
    assert row in tables and f"| {z:+.1f} |" in tables  # the spot check, fcm against fast
    assert "| phi_2.2 | fast | 2 |" in tables and "| 3: fcm phi_0, fast phi_0.4, fast phi_2.2 |" in tables


def test_rerun_skips_analyses_that_are_up_to_date(report):
    mod, root, docs, _ = report
    marker = root / "analysis/fast_phi_0.4" / mod.MARKER
    before = marker.stat().st_mtime_ns
    assert mod.main([str(root), str(docs), "--no-figures", "--skip", "0"]) == 0
    assert marker.stat().st_mtime_ns == before
    seed = root / "fast_phi_0.4/seed-1.h5"  # an input newer than the analysis: redone
    os.utime(seed, ns=(before + 10**9, before + 10**9))
    assert mod.main([str(root), str(docs), "--no-figures", "--skip", "0"]) == 0
    assert marker.stat().st_mtime_ns > before


def test_fig10_colour_scale_reaches_the_largest_g_shown(tmp_path):
    """gr_peak (Fig. 10's colour scale): the largest g within 30 µm of a scene's
    pair_distribution.csv, not beyond; 1 where nothing is binned there. (It once named numpy
    without importing it: the figure was never drawn by the tests.)"""
    mod = _load_report()
    (tmp_path / "pair_distribution.csv").write_text("r,theta,g\n5,0,1.5\n12,1,3.25\n31,0,9.0\n")

    class Scene:
        out = tmp_path

    assert mod.gr_peak(Scene()) == 3.25
    (tmp_path / "pair_distribution.csv").write_text("r,theta,g\n31,0,0.5\n")
    assert mod.gr_peak(Scene()) == 1.0


def test_gr_report_reads_the_front_shell_and_the_aft_wake(tmp_path):
    """configs/paper/gr_report.py's numbers on a g(r, θ) made up to have them: a front shell
    of g = 2 at r = 6.5 (θ < 30°), an aft wake empty to r = 12.5 and 0.5 beyond it, back to
    1 (>= 0.9) from r = 20.5; Fig. 10 drawn from it with draw_gr."""
    mod = load_script("configs/paper/gr_report.py")
    r = np.arange(0.5, 40.0, 1.0)
    th = np.radians(np.arange(2.5, 180.0, 5.0))
    rows = ["r,theta,count,g,g_err"]
    for ri in r:
        for t in th:
            deg = np.degrees(t)
            g = 0.0 if ri < 6.0 else 1.0
            if deg < 30 and ri == 6.5:
                g = 2.0
            if deg > 150 and ri >= 6.0:
                g = 0.0 if ri < 12.5 else (0.5 if ri < 20.5 else 1.0)
            rows.append(f"{ri},{t},0,{g},0")
    table = tmp_path / "pair_distribution.csv"
    table.write_text("\n".join(rows) + "\n")
    got = mod.shell_and_wake(table)
    assert got["front_peak_g"] == 2.0 and got["front_peak_r"] == 6.5
    assert got["aft_g_at_contact"] == 0.0 and got["aft_contact_r"] == 6.5
    assert got["aft_recovered_at_r"] == 20.5 and got["aft_wake_from_surface"] == 15.5
    mod.draw_gr([("made up", table, 6.0)], tmp_path / "fig10.png")
    assert (tmp_path / "fig10.png").stat().st_size > 1000
