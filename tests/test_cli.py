"""The command line (issues 2 and 6): run, validate, info, --set, and every bad-input path.

Bad input: exit status 2, one line on stderr that names the key, no traceback, and no
output written, an existing output left byte for byte. A sedimentation run through the
CLI is read back from its H5MD file and checked against the motion it stores.
Most commands run in-process (click's runner, fast); a few as real processes, to see the
real streams.
"""

from __future__ import annotations

import io
import math
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from squirmsim import cli as cli_module
from squirmsim import run as R
from squirmsim.fcm import accuracy
from squirmsim.io.h5md import open_trajectory
from squirmsim.scene import load_scene

from .conftest import scene_text

try:
    import tomllib
except ModuleNotFoundError:  # pragma: no cover
    import tomli as tomllib

REPO = Path(__file__).resolve().parents[1]

# 8 rigid unit spheres on a jittered 2x2x2 lattice in a box of 12, the lower layer just
# above z = 0 so that it settles through the periodic boundary (images change)
_rng = np.random.default_rng(2)
POSITIONS = [
    [3 + 6 * i + _rng.uniform(-1, 1), 3 + 6 * j + _rng.uniform(-1, 1), 0.3 + 6 * k + _rng.uniform(0, 0.2)]
    for i in range(2)
    for j in range(2)
    for k in range(2)
]
BOX, DT, STEPS, F = 12.0, 0.5, 30, -1.0

SEDIMENTATION = f"""\
[domain]
box = {BOX}
grid = 20

[fluid]
viscosity = 1.0

[[species]]
name = "sphere"
radius = 1.0
positions = [{", ".join("[{:.4f}, {:.4f}, {:.4f}]".format(*p) for p in POSITIONS)}]
force = [0.0, 0.0, {F}]
rigid = true

[time]
dt = {DT}
steps = {STEPS}
integrator = "euler"

[output]
every = 1
checkpoint_every = 0

[solver]
tolerance = 1e-2
"""

SQUIRMERS = scene_text(kT=0.01, beta=-1.0, gait=None, seed=None, integrator=None, fields_every=None, path="sq.h5")


def invoke(*args):
    r = CliRunner().invoke(cli_module.main, [str(a) for a in args])
    # sys.exit() is how the CLI reports; any other exception is a bug (a traceback)
    assert r.exception is None or isinstance(r.exception, SystemExit), r.exc_info
    return r


def one_line(text):
    lines = text.strip().splitlines()
    assert len(lines) == 1, text
    assert "Traceback" not in text
    return lines[0]


def squirmsim_cmd():
    exe = shutil.which("squirmsim")
    return [exe] if exe else [sys.executable, "-m", "squirmsim.cli"]


def run_process(args, cwd):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]))
    return subprocess.run(
        squirmsim_cmd() + [str(a) for a in args], cwd=cwd, env=env, capture_output=True, text=True, timeout=300
    )


def listing(folder):
    return sorted(p.name for p in Path(folder).iterdir())


@pytest.fixture(scope="module")
def old_output(tmp_path_factory):
    """A real trajectory (and checkpoint) that a failed `run --overwrite` must leave alone."""
    d = tmp_path_factory.mktemp("old")
    (d / "scene.toml").write_text(SEDIMENTATION.replace("steps = 30", "steps = 4"))
    R.run(load_scene(d / "scene.toml"), path=d / "old.h5")
    (d / "old.h5.ckpt").write_bytes(b"not really a checkpoint")
    return (d / "old.h5").read_bytes(), (d / "old.h5.ckpt").read_bytes()


# ----------------------------------------------------------------------------- bad input

POS_LINE = SEDIMENTATION.splitlines()[
    [i for i, l in enumerate(SEDIMENTATION.splitlines()) if l.startswith("positions")][0]
]

# (id, (old, new) text replacements, extra args, key, what the message says)
BAD = [
    ("unknown-key", [("box = 12.0", "box = 12.0\nboxx = 3.0")], [], "domain.boxx", "unknown key"),
    ("unknown-table", [("[solver]", "[solvr]")], [], "solvr", "unknown key"),
    (
        "unknown-species-key",
        [("radius = 1.0", 'radius = 1.0\ncolour = "red"')],
        [],
        "species.sphere.colour",
        "unknown key",
    ),
    ("type-radius", [("radius = 1.0", 'radius = "big"')], [], "species.sphere.radius", "must be a number"),
    ("type-steps", [("steps = 30", "steps = 1.5")], [], "time.steps", "must be an integer"),
    ("type-rigid", [("rigid = true", "rigid = 1")], [], "species.sphere.rigid", "true or false"),
    ("type-force", [("force = [0.0, 0.0, -1.0]", "force = [0.0, -1.0]")], [], "species.sphere.force", "3 numbers"),
    ("negative-radius", [("radius = 1.0", "radius = -1.0")], [], "species.sphere.radius", "must be > 0"),
    ("zero-box", [("box = 12.0", "box = 0.0")], [], "domain.box", "must be > 0"),
    ("negative-dt", [("dt = 0.5", "dt = -0.5")], [], "time.dt", "must be > 0"),
    ("zero-viscosity", [("viscosity = 1.0", "viscosity = 0.0")], [], "fluid.viscosity", "must be > 0"),
    ("zero-count", [(POS_LINE, "count = 0")], [], "species.sphere.count", ">= 1"),
    ("zero-every", [("every = 1", "every = 0")], [], "output.every", ">= 1"),
    (
        "overlapping-positions",
        [(POS_LINE, "positions = [[1.0, 1.0, 1.0], [2.5, 1.0, 1.0]]")],
        [],
        "species.sphere.positions",
        "overlap",
    ),
    (
        "overlap-through-boundary",
        [(POS_LINE, "positions = [[0.2, 5.0, 5.0], [11.5, 5.0, 5.0]]")],
        [],
        "species.sphere.positions",
        "overlap",
    ),
    ("rows-vs-count", [(POS_LINE, POS_LINE + "\ncount = 5")], [], "species.sphere.positions", "8 rows"),
    ("unpackable-volume-fraction", [(POS_LINE, "volume_fraction = 0.6")], [], "species.sphere.volume_fraction", ""),
    ("grid-too-coarse", [("grid = 20", "grid = 8")], [], "domain.grid", "coarse"),
    ("grid-too-coarse-for-tolerance", [("tolerance = 1e-2", "tolerance = 1e-5")], [], "domain.grid", ""),
    (
        "missing-positions-file",
        [(POS_LINE, 'positions = "nope.npy"')],
        [],
        "species.sphere.positions",
        "file not found",
    ),
    (
        "brownian-with-euler",
        [("[[species]]", "[thermal]\nkT = 0.01\n\n[[species]]")],
        [],
        "time.integrator",
        "no Brownian motion",
    ),
    ("both-steps-and-duration", [("steps = 30", "steps = 30\nduration = 1.0")], [], "time.steps", "exactly one"),
    ("invalid-toml", [("[domain]", "[domain")], [], "scene.toml", "invalid TOML"),
    ("set-unknown-key", [], ["--set", "domain.boxx=3"], "domain.boxx", "unknown key"),
    ("set-unknown-species", [], ["--set", "species.nosuch.radius=2"], "species.nosuch", "no species named"),
    ("set-species-index", [], ["--set", "species.3.radius=2"], "species.3", "no species with index"),
    ("set-malformed", [], ["--set", "time.steps"], "--set", "key.path=value"),
    ("set-wrong-type", [], ["--set", "time.steps=ten"], "time.steps", "must be an integer"),
    ("set-negative", [], ["--set", "species.sphere.radius=-2"], "species.sphere.radius", "must be > 0"),
    ("missing-scene-file", None, [], "missing.toml", "not found"),
]


def bad_scene(tmp_path, edits):
    if edits is None:
        return "missing.toml"
    text = SEDIMENTATION
    for old, new in edits:
        assert old in text, old
        text = text.replace(old, new, 1)
    (tmp_path / "scene.toml").write_text(text)
    return "scene.toml"


@pytest.mark.parametrize("case", BAD, ids=[c[0] for c in BAD])
def test_bad_input_is_one_line_exit_2_and_writes_nothing(tmp_path, monkeypatch, old_output, case):
    _, edits, extra, key, what = case
    monkeypatch.chdir(tmp_path)
    scene = bad_scene(tmp_path, edits)

    def check(r):
        assert r.exit_code == 2, (r.exit_code, r.output)
        line = one_line(r.stderr)
        assert line.startswith(f"squirmsim: error: {key}"), line
        assert what in line, line
        assert r.stdout == ""

    before = listing(tmp_path)
    # run: no output file created (default path scene.h5, no checkpoint, no partial file)
    check(invoke("run", scene, *extra))
    assert listing(tmp_path) == before
    # validate names the same problem
    check(invoke("validate", scene, *extra))
    assert listing(tmp_path) == before
    # an existing output (and checkpoint) is left byte for byte, even with --overwrite
    (tmp_path / "old.h5").write_bytes(old_output[0])
    (tmp_path / "old.h5.ckpt").write_bytes(old_output[1])
    before = listing(tmp_path)
    for flags in ([], ["--overwrite"], ["--resume"]):
        r = invoke("run", scene, *extra, "-o", "old.h5", *flags)
        if flags == ["--resume"] and key in ("domain.grid",):
            # the scene itself parses, so the first problem is that it is not old.h5's scene
            assert r.exit_code == 2 and "--resume" in one_line(r.stderr)
        elif not flags and key == "domain.grid":
            # the scene parses; what stops the run first is the existing output
            assert r.exit_code == 2 and "output.path" in one_line(r.stderr)
        else:
            check(r)
        assert (tmp_path / "old.h5").read_bytes() == old_output[0]
        assert (tmp_path / "old.h5.ckpt").read_bytes() == old_output[1]
        assert listing(tmp_path) == before


def test_bad_input_real_process_stderr_is_exactly_one_line(tmp_path):
    """The deepest check (grid resolution, known only once the model is built) in a real
    process: nothing but the one line on stderr (no warnings), nothing on stdout."""
    (tmp_path / "scene.toml").write_text(SEDIMENTATION.replace("grid = 20", "grid = 8"))
    r = run_process(["run", "scene.toml"], tmp_path)
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.count("\n") == 1 and r.stderr.startswith("squirmsim: error: domain.grid: "), r.stderr
    assert listing(tmp_path) == ["scene.toml"]


# ----------------------------------------------------------------------------- a real run


@pytest.fixture(scope="module")
def sedimentation(tmp_path_factory):
    d = tmp_path_factory.mktemp("sed")
    (d / "sed.toml").write_text(SEDIMENTATION)
    r = run_process(["run", "sed.toml"], d)
    assert r.returncode == 0, r.stderr
    return d, d / "sed.h5", r


def test_sedimentation_run_writes_documented_h5md(sedimentation):
    d, path, r = sedimentation
    assert listing(d) == ["sed.h5", "sed.toml"]  # default path <stem>.h5; no checkpoint left
    assert re.search(
        rf"wrote sed\.h5: {STEPS + 1} frames, {STEPS} steps in [\d.]+ s \([\d.]+ steps/s, euler", r.stdout
    ), r.stdout
    # not a terminal: a one-line status (here only the last one: the run is short)
    status = r.stderr.strip().splitlines()
    assert status and all(
        re.fullmatch(r"step \d+/30 \(\d+%\)  [\d.]+ steps/s  ETA \d\d:\d\d  CG iterations \d+", s) for s in status
    ), r.stderr
    assert status[-1].startswith("step 30/30 (100%)")
    with h5py.File(path, "r") as f:  # closed cleanly: a plain open works
        assert list(f["h5md"].attrs["version"]) == [1, 1]
        assert f["h5md/creator"].attrs["name"] == "squirmsim"
        g = f["particles/sphere"]
        steps = g["position/step"][()]
        np.testing.assert_array_equal(steps, np.arange(STEPS + 1))
        np.testing.assert_allclose(g["position/time"][()], steps * DT, rtol=0, atol=1e-12)
        pos, img, vel = g["position/value"][()], g["image/value"][()], g["velocity/value"][()]
        assert pos.shape == vel.shape == img.shape == (STEPS + 1, 8, 3) and img.dtype == np.int32
        assert "orientation" not in g  # passive
        assert list(g["box"].attrs["boundary"]) == [b"periodic"] * 3
        assert g["species"].attrs["radius"] == 1.0 and bool(g["species"].attrs["rigid"])
        scene = tomllib.loads(f["parameters/scene"][()].decode())
        assert scene["time"]["steps"] == STEPS and scene["time"]["integrator"] == "euler"
    assert np.all((pos >= 0) & (pos < BOX))
    unwrapped = pos + img * BOX
    # the lower layer crosses z = 0: its image changes and its unwrapped path stays smooth
    assert img[0, :, 2].max() == 0 and img[-1, :, 2].min() == -1
    assert np.abs(np.diff(unwrapped, axis=0)).max() < 0.1
    np.testing.assert_allclose(unwrapped[0], np.array(POSITIONS).round(4), atol=1e-12)
    # euler, every = 1: the velocity stored at a frame moved it to the next one
    np.testing.assert_allclose(np.diff(unwrapped, axis=0) / DT, vel[:-1], rtol=0, atol=1e-12 * BOX / DT)
    # the mean settling velocity: from the motion and from the stored velocities
    u_motion = (unwrapped[-1] - unwrapped[0]).mean(axis=0) / (STEPS * DT)
    u_stored = vel[:-1].mean(axis=(0, 1))
    np.testing.assert_allclose(u_motion, u_stored, rtol=1e-10, atol=1e-14)
    # and it is the hindered settling of a (nearly) simple cubic array (Hasimoto 1959)
    U0 = abs(F) / (6 * math.pi * 1.0 * 1.0)
    phi = 8 * 4 / 3 * math.pi / BOX**3
    hasimoto = 1 - 1.7601 * phi ** (1 / 3) + phi - 1.5593 * phi**2
    assert u_stored[2] < 0 and abs(-u_stored[2] / U0 - hasimoto) < 0.03, (u_stored, U0 * hasimoto)
    assert np.all(np.abs(u_stored[:2]) < 0.02 * U0)
    # squirmsim's own reader agrees
    with open_trajectory(path) as t:
        np.testing.assert_array_equal(t.unwrapped("sphere"), unwrapped)
        np.testing.assert_array_equal(t.velocities(), vel)


def test_info_on_complete_run(sedimentation, monkeypatch):
    d, path, _ = sedimentation
    monkeypatch.chdir(d)
    r = invoke("info", "sed.h5")
    assert r.exit_code == 0, r.output
    out = r.stdout
    assert "sphere: 8 particles" in out and f"{STEPS + 1} frames, steps 0..{STEPS}" in out
    assert re.search(r"status +complete", out) and "incomplete" not in out
    assert f"seed 0, dt {DT}, {STEPS} steps, integrator euler" in out


def test_set_overrides(tmp_path, monkeypatch, sedimentation):
    _, ref, _ = sedimentation
    monkeypatch.chdir(tmp_path)
    (tmp_path / "sed.toml").write_text(SEDIMENTATION)
    r = invoke(
        "run",
        "sed.toml",
        "--set",
        "time.steps=12",
        "--set",
        "species.0.force=[0.0, 0.0, -2.0]",
        "--set",
        "output.every=4",
        "--set",
        "output.path=over.h5",
    )  # not TOML: a string
    assert r.exit_code == 0, r.output
    assert listing(tmp_path) == ["over.h5", "sed.toml"]
    with open_trajectory("over.h5") as t, open_trajectory(ref) as base:
        scene = tomllib.loads(t.scene_toml)
        assert scene["time"]["steps"] == 12 and scene["output"]["every"] == 4
        assert scene["species"][0]["force"] == [0.0, 0.0, -2.0] and scene["output"]["path"] == "over.h5"
        np.testing.assert_array_equal(t.steps(), [0, 4, 8, 12])
        # Stokes flow is linear: twice the force, twice the velocity (to the solver tolerance)
        v2, v1 = t.velocities(frames=0), base.velocities(frames=0)
        assert np.linalg.norm(v2 - 2 * v1) < 1e-2 * np.linalg.norm(2 * v1)
    # the species by name, and -o over output.path
    r = invoke("run", "sed.toml", "--set", "species.sphere.radius=1.1", "--set", "time.steps=2", "-o", "o2.h5")
    assert r.exit_code == 0, r.output
    with open_trajectory("o2.h5") as t:
        assert t.species[0].radius == 1.1 and t.n_frames() == 3


# ----------------------------------------------------------------------------- validate


def test_validate_reports_the_resolved_scene(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "sq.toml").write_text(SQUIRMERS)
    r = invoke("validate", "sq.toml")
    assert r.exit_code == 0, r.output
    out = r.stdout
    assert listing(tmp_path) == ["sq.toml"]  # validate writes nothing
    h = 12.0 / 24
    assert "grid 24 x 24 x 24" in out
    for name, n, a, rigid in (("squirmer", 4, 1.0, True), ("tracer", 6, 0.8, False)):
        line = next(l for l in out.splitlines() if l.strip().startswith(name))
        assert f"N = {n}" in line
        phi = float(re.search(r"phi = ([\d.]+) %", line).group(1))
        assert phi == pytest.approx(100 * n * 4 / 3 * math.pi * a**3 / 12.0**3, abs=1e-3)
        sD = float(re.search(r"sigma_D/h = ([\d.]+)", line).group(1))
        assert sD == pytest.approx(accuracy.sigma_delta(a) / h, abs=0.006)
        if rigid:
            sT = float(re.search(r"sigma_T/h = ([\d.]+)", line).group(1))
            assert sT == pytest.approx(accuracy.sigma_theta(a) / h, abs=0.006)
        else:
            assert "sigma_T" not in line
    total = float(re.search(r"10 particles, phi = ([\d.]+) % in all", out).group(1))
    assert total == pytest.approx(100 * (4 + 6 * 0.8**3) * 4 / 3 * math.pi / 12.0**3, abs=1e-3)
    assert re.search(r"^physics", out, re.M)
    for phys, state in (
        ("rigidity", "on"),
        ("swimming", "on"),
        ("brownian", "on"),
        ("steric", "on"),
        ("forces", "off"),
    ):
        assert re.search(rf"^  {phys} +{state}", out, re.M), (phys, out)
    assert "kT = 0.01" in out and "beta = -1" in out
    assert "integrator drifter-corrector" in out and "40 steps" in out
    assert re.search(r"^memory +~[\d.]+ (B|KiB|MiB|GiB)", out, re.M)
    cost = re.search(r"([\d.e+-]+) s per step", out)
    assert cost and 0 < float(cost.group(1)) < 10


def test_validate_deterministic_scene(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "sed.toml").write_text(SEDIMENTATION)
    r = invoke("validate", "sed.toml", "--no-timing", "--set", "steric.enabled=false")
    assert r.exit_code == 0, r.output
    out = r.stdout
    for phys, state in (
        ("rigidity", "on"),
        ("swimming", "off"),
        ("brownian", "off"),
        ("steric", "off"),
        ("forces", "on"),
    ):
        assert re.search(rf"^  {phys} +{state}", out, re.M), (phys, out)
    assert "integrator euler" in out and "per step" not in out
    assert re.search(r"N = 8 .*phi = 1\.939 %", out)


# ----------------------------------------------------------------------------- info


class _Stop:
    def __init__(self, at, how="SIGTERM"):
        self.at, self.how = at, how

    def __call__(self, n, steps, info):
        if n == self.at:
            if self.how == "KeyboardInterrupt":
                raise KeyboardInterrupt
            import signal

            os.kill(os.getpid(), getattr(signal, self.how))


def test_info_on_incomplete_runs(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "sq.toml").write_text(SQUIRMERS)
    # interrupted by a signal: a checkpoint, and how to continue
    res = R.run(load_scene("sq.toml"), progress=_Stop(17))
    assert res.interrupted and res.step == 17
    r = invoke("info", "sq.h5")
    assert r.exit_code == 0, r.output
    assert "squirmer: 4 particles" in r.stdout and "tracer: 6 particles" in r.stdout
    assert "4 frames, steps 0..15" in r.stdout
    status = next(l for l in r.stdout.splitlines() if l.startswith("status"))
    assert "incomplete" in status and "frames up to step 15 of 40" in status
    assert "checkpoint at step 17" in status and "squirmsim resume sq.h5" in status
    # continued: complete
    r = invoke("resume", "sq.h5")
    assert r.exit_code == 0 and "resumed at step 17" in r.stdout, r.output
    assert re.search(r"status +complete", invoke("info", "sq.h5").stdout)
    # stopped before its first checkpoint with none written: resume reruns from step 0
    with pytest.raises(KeyboardInterrupt):
        R.run(
            load_scene("sq.toml", ["output.checkpoint_every=0"]), path="nock.h5", progress=_Stop(6, "KeyboardInterrupt")
        )
    r = invoke("info", "nock.h5")
    assert r.exit_code == 0, r.output
    status = next(l for l in r.stdout.splitlines() if l.startswith("status"))
    assert "incomplete" in status and "no checkpoint" in status and "from step 0" in status
    r = invoke("resume", "nock.h5")
    assert r.exit_code == 0 and "no checkpoint: rerun from step 0" in r.stdout, r.output


def test_info_and_resume_on_missing_or_foreign_files(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "text.h5").write_text("not hdf5\n")
    with h5py.File(tmp_path / "other.h5", "w") as f:
        f["x"] = 1
    for cmd in ("info", "resume"):
        for name, what in (("none.h5", "no such trajectory"), ("text.h5", ""), ("other.h5", "")):
            r = invoke(cmd, name)
            assert r.exit_code == 2, (cmd, name, r.output)
            line = one_line(r.stderr)
            assert line.startswith(f"squirmsim: error: {name}") and what in line
    assert (tmp_path / "text.h5").read_text() == "not hdf5\n"


# ----------------------------------------------------------------------------- progress


class _FakeTTY(io.StringIO):
    def isatty(self):
        return True


def test_progress_bar_on_a_terminal_and_status_lines_otherwise(monkeypatch):
    clock = {"t": 100.0}
    monkeypatch.setattr(cli_module.time, "perf_counter", lambda: clock["t"])
    for tty in (True, False):
        err = _FakeTTY() if tty else io.StringIO()
        monkeypatch.setattr(sys, "stderr", err)
        p = cli_module._Progress(0, 100, period=10.0)
        for n in range(1, 101):
            clock["t"] += 0.5  # 2 steps/s
            p(n, 100, {"cg": 3})
        text = err.getvalue()
        if tty:
            frames = text.split("\r")[1:]
            assert len(frames) > 10 and text.endswith("\n")
            assert re.match(r"\[#{30}\] 100/100  2\.00 steps/s  ETA 00:00  CG 3", frames[-1])
            mid = next(f for f in frames if f.startswith("[" + "#" * 15 + "." * 15 + "] 50/100"))
            assert "ETA 00:25" in mid
        else:
            lines = text.splitlines()
            assert 4 <= len(lines) <= 6  # every 10 s of 50 s, and the last one
            assert re.fullmatch(r"step 20/100 \(20%\)  2\.00 steps/s  ETA 00:40  CG iterations 3", lines[0])
            assert lines[-1].startswith("step 100/100 (100%)")


def test_info_and_resume_of_a_file_with_no_frames_yet(tmp_path, monkeypatch):
    """Killed right after the trajectory was created: nothing stored, no checkpoint."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "sq.toml").write_text(SQUIRMERS)
    from squirmsim.io.h5md import SpeciesInfo

    sc = load_scene("sq.toml")
    locks = []
    R._create_trajectory(
        Path("sq.h5"),
        R.checkpoint_path("sq.h5"),
        locks,
        box=sc.domain.box,
        species=[SpeciesInfo.from_scene(s) for s in sc.species],
        scene_toml=R.scene_to_toml(sc),
    ).close()
    for lock in locks:
        lock.release()
    r = invoke("info", "sq.h5")
    assert r.exit_code == 0, r.output
    status = next(l for l in r.stdout.splitlines() if l.startswith("status"))
    assert "incomplete: no frames yet of 40" in status and "from step 0" in status
    r = invoke("resume", "sq.h5")
    assert r.exit_code == 0 and "killed before its first frame, no checkpoint: rerun from step 0" in r.stdout, r.output
    with open_trajectory("sq.h5") as t:
        np.testing.assert_array_equal(t.steps(), np.arange(0, 41, 5))


@pytest.mark.parametrize(
    "args,key,what",
    [
        (["-o", "nodir/x.h5"], "output.path", "folder nodir does not exist"),
        (["-o", "folder"], "output.path", "is a folder"),
        (["-o", "folder", "--overwrite"], "output.path", "is a folder"),
        (["--resume", "--overwrite"], "--resume", "give one of them"),
        (["--resume"], "--resume", "does not exist"),
    ],
)
def test_output_path_problems(tmp_path, monkeypatch, args, key, what):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "sed.toml").write_text(SEDIMENTATION)
    (tmp_path / "folder").mkdir()
    r = invoke("run", "sed.toml", *args)
    assert r.exit_code == 2, r.output
    line = one_line(r.stderr)
    assert line.startswith(f"squirmsim: error: {key}") and what in line, line
    assert listing(tmp_path) == ["folder", "sed.toml"] and listing(tmp_path / "folder") == []


def test_import_beside_clone(tmp_path):
    """Issue 20 (6): from the folder holding the clone, `import squirmsim` is the package.

    A folder named `squirmsim` in the working directory (here a link to this clone) is a
    namespace package to Python's path search; an import hook that runs after that search
    (setuptools' default editable install) lost to it. pyproject's explicit package-dir
    makes the editable install a path entry, whose regular package wins. Fails on an
    environment installed before that change: reinstall with `pip install -e .`.
    """
    (tmp_path / "squirmsim").symlink_to(REPO, target_is_directory=True)
    code = "import squirmsim; print(squirmsim.__file__); squirmsim.Simulation"
    p = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, f"reinstall with `pip install -e .`?\n{p.stderr}"
    assert Path(p.stdout.strip()).resolve() == (REPO / "squirmsim" / "__init__.py").resolve()


# ----------------------------------------------------------------------------- issue 20: messages and help


def test_analyze_output_that_is_a_file_fails_first(tmp_path):
    """Issue 20 (10): `analyze -o FILE` (an existing file, or a path under one) is refused
    before anything is read or printed: one line, exit 2, the file untouched."""
    from squirmsim.analysis.cli import analyze

    from .test_analysis_cli import _scene

    traj = _scene(tmp_path / "t.h5", 0, frames=40)
    (tmp_path / "notes.txt").write_text("mine")
    note = tmp_path / "notes.txt"
    for out, what in ((note, "exists and is not a folder"), (note / "a", "is inside")):
        for cmd in ("all", "msd", "gr", "tails"):
            r = CliRunner().invoke(analyze, [cmd, traj, "-o", str(out)])
            assert r.exit_code == 2 and r.stdout == "", (cmd, r.output)
            assert r.stderr.count("\n") == 1 and r.stderr.startswith(f"squirmsim: error: -o {out}: {what}"), r.stderr
    assert (tmp_path / "notes.txt").read_text() == "mine"


def test_group_without_a_command_prints_a_short_usage():
    """Issue 20 (10): `squirmsim analyze` (and `squirmsim`) alone: usage, the command names
    and where the help is, on stderr, exit 2; not the whole help as an error."""
    for args, cmds in ((["analyze"], "all, gr, kurtosis, msd, pdf"), ([], "analyze, info, resume, run")):
        r = run_process(args, REPO)
        assert r.returncode == 2 and r.stdout == ""
        lines = r.stderr.splitlines()
        assert lines[0].startswith("Usage: squirmsim") and len(lines) == 3, r.stderr
        assert cmds in lines[1] and "--help" in lines[2] and "error" not in r.stderr


def test_help_names_every_option_its_units_default_path_and_exit_statuses():
    """Issue 20 (10): every option of run, validate and analyze has help text; lengths and
    times say they are in the files' units; `run --help` gives the default output and the
    exit statuses of the README."""
    import click

    from squirmsim.analysis.cli import analyze

    commands = [("run", cli_module.main.commands["run"]), ("validate", cli_module.main.commands["validate"])]
    commands += [(f"analyze {n}", c) for n, c in analyze.commands.items()]
    for name, cmd in commands:
        for p in cmd.params:
            if isinstance(p, click.Option):
                assert p.help, (name, p.opts)
    units = {"--r-max": "length unit", "--max-lag": "time unit", "--fit-max-lag": "time unit", "--D0": "length²/time"}
    for name, cmd in analyze.commands.items():
        for p in cmd.params:
            for opt, unit in units.items():
                if opt in p.opts:
                    assert unit in p.help, (name, opt, p.help)
    r = CliRunner().invoke(cli_module.main, ["run", "--help"])
    text = " ".join(r.stdout.split())
    assert "Default: the scene's output.path" in text
    for status in ("0 done", "2 bad input", "3 a run that had to stop", "75 stopped by SIGTERM/SIGINT"):
        assert status in text, status


def test_compile_note_only_on_a_cold_numba_cache(tmp_path):
    """Issue 20 (7): with an empty NUMBA_CACHE_DIR (a first run) every kernel is uncached and
    the note is printed; in this warm environment (the suite has compiled them) no note.
    Read from the cache's index files only: nothing is compiled here."""
    code = "from squirmsim import report; c, n = report.kernels_to_compile(); print(c, n, report.compile_note())"
    cold = subprocess.run(
        [sys.executable, "-c", code],
        env={**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba")},
        capture_output=True,
        text=True,
        timeout=120,
    )
    c, n, note = cold.stdout.split(" ", 2)
    assert cold.returncode == 0 and int(n) > 20 and c == n and "compiling the kernels" in note, cold.stdout


def test_pair_colour_scale_is_from_the_data_and_clipping_is_said():
    """Issue 20 (11): g(r, θ)'s colour scale tops at the 99th percentile of the bins shown
    (not a fixed 2), and the figure says when colours are clipped."""
    from squirmsim.analysis.figures import pair_colour_scale

    g = np.r_[np.linspace(0.2, 3.0, 995), np.full(5, 8.0)]  # a wake, and a few crowded bins at contact
    vmax, gmax = pair_colour_scale(g)
    assert vmax == pytest.approx(np.percentile(g, 99)) and gmax == 8.0 and vmax < gmax
    assert pair_colour_scale(np.r_[np.ones(100), 4.0 * np.ones(50), np.nan])[0] == 4.0  # a wake above 2 shows
    assert pair_colour_scale(np.ones(10)) == (1.5, 1.0)


def test_compile_note_is_printed_once_before_the_first_step(tmp_path, monkeypatch, capsys):
    """Issue 20 (7): on a terminal, a cold cache's note comes before the run starts (once),
    and never in front of a refusal (bad input stays one line) nor off a terminal."""
    from squirmsim import report

    monkeypatch.chdir(tmp_path)
    (tmp_path / "sed.toml").write_text(SEDIMENTATION)
    sc = load_scene(tmp_path / "sed.toml")
    monkeypatch.setattr(report, "compile_note", lambda: "compiling the kernels (test)")
    monkeypatch.setattr(cli_module, "_on_terminal", lambda: True)
    cli_module._announce_compile(sc)
    assert capsys.readouterr().err == "squirmsim: compiling the kernels (test)\n"
    (tmp_path / "sed.h5").write_text("")  # run would refuse it: no note
    cli_module._announce_compile(sc)
    bad = load_scene(tmp_path / "sed.toml", ["time.dt=10"])  # refused by preflight: no note
    cli_module._announce_compile(bad, overwrite=True)
    monkeypatch.setattr(cli_module, "_on_terminal", lambda: False)
    cli_module._announce_compile(sc, overwrite=True)
    assert capsys.readouterr().err == ""
