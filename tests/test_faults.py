"""Faults (issue 13, item 8): the disk filling up mid-run, a run killed before its first
frame, and the writer's short windows outside SWMR mode.

The disk is "filled" by RLIMIT_FSIZE in the child process (writes past the limit fail
with EFBIG; Python ignores SIGXFSZ): the run must stop with one line, exit status 3,
keep every complete frame readable, and `resume` must finish it, bit-identical to an
uninterrupted run, once the limit is gone.
"""

from __future__ import annotations

import os
import resource
import shutil
import subprocess
import sys

import h5py
import numpy as np
import pytest

from squirmsim import run as R
from squirmsim.io.h5md import TrajectoryWriter, is_open_for_write, open_trajectory
from squirmsim.io.lock import writer_alive
from squirmsim.scene import load_scene

from .test_resume import (
    REPO,
    assert_clean_finish,
    assert_same_file,
    invoke,
    killed_outside_swmr,
)

SCENE = """\
[domain]
box = 24.0
grid = 30

[fluid]
viscosity = 1.0

[[species]]
name = "sphere"
radius = 1.0
count = 300
force = [0.0, 0.0, -0.01]
rigid = false

[[species]]
name = "heavy"
radius = 1.0
count = 4
force = [0.0, 0.0, -0.05]
rigid = false

[steric]
enabled = false

[time]
dt = 0.5
steps = 200
seed = 2

[output]
path = "run.h5"
every = 1
checkpoint_every = 25

[solver]
tolerance = 1e-2
"""


def _env():
    return {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1"}


def _cli(args, cwd, limit=None):
    def cap():
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    return subprocess.run(
        [sys.executable, "-m", "squirmsim.cli", *args],
        cwd=cwd,
        env=_env(),
        capture_output=True,
        text=True,
        timeout=300,
        preexec_fn=cap if limit else None,
    )


@pytest.mark.slow
def test_disk_full_stops_with_one_line_keeps_frames_and_resume_finishes(tmp_path):
    ref_dir, work = tmp_path / "ref", tmp_path / "work"
    for d in (ref_dir, work):
        d.mkdir()
        (d / "scene.toml").write_text(SCENE)
    r = _cli(["run", "scene.toml"], ref_dir)
    assert r.returncode == 0, r.stderr
    ref = ref_dir / "run.h5"
    full = ref.stat().st_size
    # a 304-particle frame is 24 KiB over the three elements; chunks of 86 frames: the file
    # grows in steps of ~2 MiB, so a limit at 60 % of the final size falls mid-run
    r = _cli(["run", "scene.toml"], work, limit=int(0.6 * full))
    assert r.returncode == 3, (r.returncode, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("squirmsim: error: run.h5: writing the frame of step ")
    assert "file size limit reached" in lines[0] and "squirmsim resume run.h5" in lines[0]
    out = work / "run.h5"
    with open_trajectory(out) as t, open_trajectory(ref) as want:
        n = t.n_frames()
        assert 0 < n < 201
        np.testing.assert_array_equal(t.steps(), np.arange(n))
        np.testing.assert_array_equal(t.positions(None, slice(0, n)), want.positions(None, slice(0, n)))
    r = _cli(["info", "run.h5"], work)
    assert r.returncode == 0 and "incomplete" in r.stdout, r.stderr
    r = _cli(["resume", "run.h5"], work)  # space is back
    assert r.returncode == 0, r.stderr
    assert "resumed at step" in r.stdout
    assert_same_file(out, ref)
    assert_clean_finish(out)


def test_killed_before_the_first_frame_is_reported_by_resume(tmp_path, monkeypatch):
    (tmp_path / "scene.toml").write_text(SCENE.replace("steps = 200", "steps = 6"))
    monkeypatch.chdir(tmp_path)
    sc = load_scene(tmp_path / "scene.toml")
    out = tmp_path / "run.h5"
    R.run(sc, path=out)
    with TrajectoryWriter.open_append(out) as w:  # what a kill before the first frame leaves
        w.truncate_after(-1)
    with open_trajectory(out) as t:
        assert t.n_frames() == 0
    r = invoke("info", "run.h5")
    assert r.exit_code == 0 and "no frames yet" in r.stdout
    r = invoke("resume", "run.h5")
    assert r.exit_code == 0, r.output
    assert "killed before its first frame" in r.stdout and "rerun from step 0" in r.stdout
    with open_trajectory(out) as t:
        assert t.n_frames() == 7


def test_finished_file_resume_answers_in_its_own_terms(tmp_path, monkeypatch):
    (tmp_path / "scene.toml").write_text(SCENE.replace("steps = 200", "steps = 4"))
    monkeypatch.chdir(tmp_path)
    assert invoke("run", "scene.toml").exit_code == 0
    r = invoke("resume", "run.h5")
    assert r.exit_code == 2
    line = r.stderr.strip()
    assert line == "squirmsim: error: run.h5 is complete (all 4 steps): nothing to resume", line
    r = invoke("run", "scene.toml", "--resume")  # run --resume keeps its own terms
    assert r.exit_code == 2 and "--resume" in r.stderr


def test_new_file_is_never_outside_swmr_and_locked_from_its_first_moment(tmp_path, monkeypatch):
    """A kill at any moment of creation leaves either no output (a stale .part beside it) or
    one in SWMR mode that SWMR readers open, whose writer lock shows the run alive; the
    rename is where the output appears, so the file is copied at that instant."""
    seen = {}
    real_replace = os.replace

    def spy(src, dst):
        real_replace(src, dst)
        seen["alive"] = writer_alive(dst)
        shutil.copyfile(dst, tmp_path / "at_rename.h5")

    monkeypatch.setattr(R.os, "replace", spy)
    from squirmsim.io.h5md import SpeciesInfo

    locks = []
    w = R._create_trajectory(
        tmp_path / "run.h5",
        str(tmp_path / "run.h5.ckpt"),
        locks,
        box=10.0,
        species=[SpeciesInfo("a", 2, 1.0, False)],
        scene_toml="",
    )
    try:
        copy = tmp_path / "at_rename.h5"
        assert is_open_for_write(copy) and not killed_outside_swmr(copy)
        with h5py.File(copy, "r", swmr=True) as f:
            assert "particles/a/position/value" in f
        assert seen["alive"] is True
        w.write_frame(0, 0.0, np.zeros((2, 3)), np.zeros((2, 3), int), np.zeros((2, 3)))
        assert w.path == str(tmp_path / "run.h5")
    finally:
        w.close()
        for lock in locks:
            lock.release()
    assert writer_alive(tmp_path / "run.h5") is False
    assert not (tmp_path / "run.h5.part").exists()
    with open_trajectory(tmp_path / "run.h5") as t:
        assert t.n_frames() == 1
