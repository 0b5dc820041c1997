"""`squirmsim analyze` end to end on small synthetic files, and its error paths.

These check plumbing (files written, summary keys, exit codes, one-line errors),
not statistics: test_analysis.py does that.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from click.testing import CliRunner

from squirmsim.analysis.cli import analyze

from .test_analysis_synth import brownian, swimmers, write_trajectory

DT = 0.01


def _scene(path, seed, n_swimmers=5, n_tracers=80, frames=120, L=20.0, d=0.5):
    rng = np.random.default_rng(seed)
    x, p = swimmers(rng, n_swimmers, frames, 2.0, DT, L)
    write_trajectory(path, {
        "squirmer": dict(unwrapped=x, radius=2.0, swim_speed=2.0, beta=0.5, orientation=p),
        "tracer": dict(unwrapped=brownian(rng, n_tracers, frames, d, DT, L), radius=0.4),
    }, L, DT)
    return str(path)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    return [_scene(d / "seed0.h5", 0), _scene(d / "seed1.h5", 1)]


def _run(*args):
    return CliRunner().invoke(analyze, [str(a) for a in args], catch_exceptions=False)


def test_all_pools_seeds_and_writes_everything(files, tmp_path):
    out = tmp_path / "out"
    r = _run("all", *files, "--species", "tracer", "--lags", "0.01,0.05", "-o", out)
    assert r.exit_code == 0, r.output
    summary = json.loads((out / "summary.json").read_text())
    assert {"inputs", "msd", "pdf", "tails", "kurtosis", "swimmers", "gr"} <= set(summary)
    assert summary["inputs"]["files"] == files and summary["inputs"]["n_blocks"] == 16
    assert summary["inputs"]["phi_v"] == pytest.approx(5 * 4 / 3 * math.pi * 8 / 20.0**3)
    assert summary["msd"]["d_eff"] == pytest.approx(0.5, rel=0.1)
    assert [lag["frame_lag"] for lag in summary["pdf"]["lags"]] == [1, 5]
    assert {"power_law", "mixture"} <= set(summary["tails"]["lags"][0])
    for section in ("msd", "pdf", "tails", "kurtosis", "swimmers", "gr"):
        for name in summary[section]["files"]:
            assert (out / name).stat().st_size > 0, name
    for stem in ("pdf_linear", "pdf_log", "pdf_rescaled", "pdf_tails", "msd_linear", "msd_log",
                 "kurtosis", "swimmer_msd", "polar_order", "pair_distribution"):
        assert (out / f"{stem}.png").exists() and (out / f"{stem}.pdf").exists()
    header = (out / "msd.csv").read_text().splitlines()[1]
    assert header.startswith("lag,msd_x,msd_y,msd_z,msd,msd_se,local_slope,fit")
    # A later subcommand merges its section and keeps the others.
    r = _run("kurtosis", *files, "--threshold", "0.2", "-o", out, "--no-figures")
    assert r.exit_code == 0, r.output
    summary = json.loads((out / "summary.json").read_text())
    assert summary["kurtosis"]["threshold"] == 0.2 and "gr" in summary


@pytest.mark.parametrize("cmd", ["pdf", "tails", "msd", "gr", "swimmers"])
def test_single_commands(files, tmp_path, cmd):
    extra = ["--lags", "0.02"] if cmd in ("pdf", "tails") else []
    r = _run(cmd, files[0], *extra, "-o", tmp_path, "--no-figures")
    assert r.exit_code == 0, r.output
    section = {"pdf": "pdf", "tails": "tails", "msd": "msd", "gr": "gr", "swimmers": "swimmers"}[cmd]
    assert section in json.loads((tmp_path / "summary.json").read_text())


def test_sweep_command(tmp_path):
    paths = [_scene(tmp_path / f"n{n}.h5", n, n_swimmers=n, n_tracers=40, frames=80) for n in (1, 3, 6)]
    r = _run("sweep", *paths, "-o", tmp_path / "sw", "--phi-max", "0.03")
    assert r.exit_code == 0, r.output
    summary = json.loads((tmp_path / "sw" / "summary.json").read_text())
    assert len(summary["sweep"]["scenes"]) == 3
    assert summary["sweep"]["dilute_fit"]["n_scenes"] == 3
    assert summary["sweep"]["reference_alpha"] == 81.3
    assert (tmp_path / "sw" / "deff_vs_phi.png").exists()


@pytest.mark.parametrize("args, message", [
    (["msd", "missing.h5"], "no such file"),
    (["msd", "{f}", "--species", "nope"], "unknown species 'nope'"),
    (["pdf", "{f}", "--lags", "0.015"], "not a positive multiple of the frame interval"),
    (["pdf", "{f}", "--lags", "abc"], "expected comma-separated numbers"),
    (["pdf", "{f}", "--lags", "5.0"], "not shorter than the trajectory"),
    (["gr", "{f}", "--swimmers", "tracer"], "has no orientations"),
    (["msd", "{noth5}"], "not an HDF5 file"),
])
def test_errors_are_one_line_exit_2(files, tmp_path, args, message):
    noth5 = tmp_path / "x.h5"
    noth5.write_text("plain text")
    args = [a.format(f=files[0], noth5=noth5) for a in args]
    r = CliRunner().invoke(analyze, args + ["-o", str(tmp_path / "o")])
    assert r.exit_code == 2, r.output
    assert r.exception is None or isinstance(r.exception, SystemExit)
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error:") and message in lines[0], r.output


def test_pooling_different_scenes_is_an_error(files, tmp_path):
    other = _scene(tmp_path / "other.h5", 5, n_swimmers=9)
    r = CliRunner().invoke(analyze, ["msd", files[0], other, "-o", str(tmp_path)])
    assert r.exit_code == 2 and "use `sweep`" in r.output
