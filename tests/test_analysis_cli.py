"""`squirmsim analyze` end to end on small synthetic files, and its error paths.

These check plumbing (files written, summary keys, exit codes, one-line errors),
not statistics: test_analysis.py does that.
"""

from __future__ import annotations

import json
import math

import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from squirmsim.analysis.cli import analyze

from .test_analysis_synth import brownian, swimmers, write_trajectory

DT = 0.01


def _scene(path, seed, n_swimmers=5, n_tracers=80, frames=120, L=20.0, d=0.5):
    rng = np.random.default_rng(seed)
    x, p = swimmers(rng, n_swimmers, frames, 2.0, DT, L)
    write_trajectory(
        path,
        {
            "squirmer": dict(unwrapped=x, radius=2.0, swim_speed=2.0, beta=0.5, orientation=p),
            "tracer": dict(unwrapped=brownian(rng, n_tracers, frames, d, DT, L), radius=0.4),
        },
        L,
        DT,
    )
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
    for stem in (
        "pdf_linear",
        "pdf_log",
        "pdf_rescaled",
        "pdf_tails",
        "msd_linear",
        "msd_log",
        "kurtosis",
        "swimmer_msd",
        "polar_order",
        "pair_distribution",
    ):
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


@pytest.mark.parametrize(
    "args, message",
    [
        (["msd", "missing.h5"], "no such file"),
        (["msd", "{f}", "--species", "nope"], "unknown species 'nope'"),
        (["pdf", "{f}", "--lags", "0.015"], "not a positive multiple of the frame interval"),
        (["pdf", "{f}", "--lags", "abc"], "expected comma-separated numbers"),
        (["pdf", "{f}", "--lags", "5.0"], "not shorter than the trajectory"),
        (["gr", "{f}", "--swimmers", "tracer"], "has no orientations"),
        (["msd", "{noth5}"], "not an HDF5 file"),
    ],
)
def test_errors_are_one_line_exit_2(files, tmp_path, args, message):
    noth5 = tmp_path / "x.h5"
    noth5.write_text("plain text")
    args = [a.format(f=files[0], noth5=noth5) for a in args]
    r = CliRunner().invoke(analyze, args + ["-o", str(tmp_path / "o")])
    assert r.exit_code == 2, r.output
    assert r.exception is None or isinstance(r.exception, SystemExit)
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("squirmsim: error: ") and message in lines[0], r.output
    assert not (tmp_path / "o").exists()  # nothing created when analyze fails


def test_pooling_different_scenes_is_an_error(files, tmp_path):
    other = _scene(tmp_path / "other.h5", 5, n_swimmers=9)
    r = CliRunner().invoke(analyze, ["msd", files[0], other, "-o", str(tmp_path)])
    assert r.exit_code == 2 and "use `sweep`" in r.output


# ----------------------------------------------------------------------------- issue 13, item 1


def _one_species(path, n=40, frames=120, d=0.5, name="sphere", scene=""):
    rng = np.random.default_rng(3)
    write_trajectory(
        path, {name: dict(unwrapped=brownian(rng, n, frames, d, DT, 20.0), radius=1.0)}, 20.0, DT, scene=scene
    )
    return str(path)


def test_species_defaults_to_the_only_one_and_says_so(tmp_path):
    f = _one_species(tmp_path / "q.h5")
    r = CliRunner().invoke(analyze, ["all", f, "-o", str(tmp_path / "a"), "--no-figures"])
    assert r.exit_code == 0, r.output + r.stderr
    assert "species: sphere (the only species" in r.stderr
    assert json.loads((tmp_path / "a" / "summary.json").read_text())["inputs"]["species"] == "sphere"


def test_species_defaults_to_the_only_passive_one(files, tmp_path):
    r = CliRunner().invoke(analyze, ["msd", files[0], "-o", str(tmp_path / "m"), "--no-figures"])
    assert r.exit_code == 0, r.output + r.stderr
    assert "species: tracer (the only passive species" in r.stderr


def test_several_passive_species_is_an_error_naming_species(tmp_path):
    rng = np.random.default_rng(0)
    path = tmp_path / "two.h5"
    write_trajectory(
        path, {n: dict(unwrapped=brownian(rng, 10, 50, 0.5, DT, 20.0), radius=1.0) for n in ("a", "b")}, 20.0, DT
    )
    r = CliRunner().invoke(analyze, ["all", str(path), "-o", str(tmp_path / "o")])
    assert r.exit_code == 2 and not (tmp_path / "o").exists()
    line = r.stderr.strip()
    assert line.startswith("squirmsim: error: ") and "(a, b)" in line and "--species" in line, line


def test_analyze_file_means_analyze_all(tmp_path):
    f = _one_species(tmp_path / "q.h5")
    r = CliRunner().invoke(analyze, [f, "-o", str(tmp_path / "a"), "--no-figures"])
    assert r.exit_code == 0, r.output + r.stderr
    assert {"msd", "pdf", "tails", "kurtosis"} <= set(json.loads((tmp_path / "a" / "summary.json").read_text()))


def test_usage_errors_share_the_format(tmp_path):
    r = CliRunner().invoke(analyze, ["msd", "--blocks", "0", "x.h5"])
    assert r.exit_code == 2 and r.stderr.startswith("squirmsim: error: ") and r.stderr.count("\n") == 1, r.stderr


# ----------------------------------------------------------------------------- issue 13, item 3


def test_two_frames_is_not_enough_data_not_nan(tmp_path):
    f = _one_species(tmp_path / "two.h5", frames=2)
    for cmd in ("all", "msd"):
        r = CliRunner().invoke(analyze, [cmd, f, "-o", str(tmp_path / cmd)])
        assert r.exit_code == 2, r.output + r.stderr
        assert "not enough data" in r.stderr and "nan" not in r.output.lower()
        assert not (tmp_path / cmd).exists()


def test_ballistic_fit_is_flagged_on_screen_and_in_summary(tmp_path):
    """Settling: x = v t for every particle, the MSD is v² Δt² at every lag (tau at its
    upper bound, a drift); a correct diffusive fit would be rejected by this check."""
    T, n = 60, 20
    t = np.arange(T) * DT
    x0 = np.random.default_rng(1).random((n, 3)) * 20
    x = x0[None] + np.array([0.0, 0.0, -53.0])[None, None] * t[:, None, None]
    x += 1e-3 * np.random.default_rng(2).normal(size=x.shape)
    path = tmp_path / "settle.h5"
    write_trajectory(
        path, {"sphere": dict(unwrapped=x, radius=1.0)}, 20.0, DT, scene='[units]\nlength = "µm"\ntime = "s"\n'
    )
    r = CliRunner().invoke(analyze, ["all", str(path), "-o", str(tmp_path / "a")])
    assert r.exit_code == 0, r.output + r.stderr
    assert "NOT TRUSTED" in r.output and "µm²/s" in r.output
    assert "msd: warning:" in r.stderr and "ballistic" in r.stderr and "drift" in r.stderr
    s = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert s["msd"]["trusted"] is False and s["msd"]["tau_bound"] == "upper"
    assert s["inputs"]["units"] == {"length": "µm", "time": "s"}
    # the PDFs are centred on the drift: the rescaled one is on scale
    assert abs(s["pdf"]["lags"][0]["drift_removed"][2] + 53.0 * s["pdf"]["lags"][0]["lag"]) < 1e-3


def test_brownian_fit_is_trusted_and_has_units(tmp_path):
    f = _one_species(tmp_path / "b.h5", n=80, frames=200, scene='[units]\nlength = "µm"\ntime = "s"\n')
    r = CliRunner().invoke(analyze, ["msd", f, "-o", str(tmp_path / "m"), "--no-figures"])
    assert r.exit_code == 0 and "warning" not in r.stderr, r.stderr
    assert "µm²/s" in r.output and "NOT TRUSTED" not in r.output


def test_off_cadence_last_frame_is_left_out_with_a_note(tmp_path):
    rng = np.random.default_rng(4)
    x = brownian(rng, 30, 41, 0.5, DT, 20.0)
    path = tmp_path / "odd.h5"
    write_trajectory(path, {"tracer": dict(unwrapped=x, radius=1.0)}, 20.0, DT)
    with h5py.File(path, "r+") as f:  # the last frame at step 395 instead of 400
        for el in ("position", "image"):
            f[f"particles/tracer/{el}/time"][-1] = 39.5 * DT
            f[f"particles/tracer/{el}/step"][-1] = 395
    r = CliRunner().invoke(analyze, ["msd", str(path), "-o", str(tmp_path / "m"), "--no-figures"])
    assert r.exit_code == 0, r.stderr
    assert "off the output cadence" in r.stderr and "40 evenly spaced frames" in r.stderr
    s = json.loads((tmp_path / "m" / "summary.json").read_text())
    assert s["inputs"]["n_frames"] == [40] and s["inputs"]["off_cadence_frames_left_out"] == [1]


# ----------------------------------------------------------------------------- issue 13, item 2


def test_analyze_reads_a_live_run_and_a_killed_one(tmp_path):
    """The package's one reader: a run still writing (SWMR) and a copy of it taken mid-run
    (what SIGKILL leaves: marked open for writing) are analysed without resuming them,
    from their committed frames only."""
    from squirmsim.io.h5md import SpeciesInfo, TrajectoryWriter, is_open_for_write

    rng = np.random.default_rng(5)
    n, frames = 40, 30
    x = brownian(rng, n, frames, 0.5, DT, 20.0)
    scene = '[time]\ndt = 0.001\n[output]\nevery = 10\n[units]\nlength = "µm"\ntime = "s"\n'
    path = tmp_path / "live.h5"
    w = TrajectoryWriter(path, box=20.0, species=[SpeciesInfo("tracer", n, 0.5, False)], scene_toml=scene)
    try:
        for k in range(frames):
            w.write_frame(10 * k, DT * k, np.mod(x[k], 20.0), np.floor_divide(x[k], 20.0).astype(int), x[k])
        g = w._f["particles/tracer/position"]  # a frame half written: values, no step yet
        for ds in (g["value"], g["time"]):
            ds.resize(frames + 1, axis=0)
        w._f.flush()
        killed = tmp_path / "killed.h5"
        killed.write_bytes(path.read_bytes())
        assert is_open_for_write(path) and is_open_for_write(killed)
        for f in (path, killed):
            out = tmp_path / f"a_{f.stem}"
            r = CliRunner().invoke(analyze, ["msd", str(f), "-o", str(out), "--no-figures"])
            assert r.exit_code == 0, r.output
            s = json.loads((out / "summary.json").read_text())
            assert s["inputs"]["n_frames"] == [frames]
            assert s["msd"]["d_eff"] == pytest.approx(0.5, rel=0.25)
    finally:
        w.close()
