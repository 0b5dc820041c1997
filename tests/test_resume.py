"""Checkpoint, interrupt and resume of runs (issues 2 and 6).

The promise: a run interrupted at any moment (SIGTERM/SIGINT, which write a checkpoint,
or kill -9, which leaves the last periodic one) and continued with ``--resume`` or
``squirmsim resume`` ends with a file whose every dataset is bit-identical to the file
of an uninterrupted run of the same scene; while interrupted, the file is readable up to
its last complete frame (h5py, squirmsim's reader, MDAnalysis).

Scenes are tiny (24^3 grid, 10 particles) so that the whole file runs in well under two
minutes on two cores; the numba cache makes every process after the first start fast.
"""

from __future__ import annotations

import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from squirmsim import run as R
from squirmsim.io import checkpoint as ckpt
from squirmsim.io.h5md import clear_open_flags, is_open_for_write, open_trajectory
from squirmsim.scene import load_scene, scene_to_toml

from .conftest import (  # noqa: F401 - REPO, GAIT and the file helpers are re-exported to test_faults
    GAIT,
    REPO,
    assert_clean_finish,
    assert_same_file,
    cli,
    env,
    scene_text,
    write_scene,
)


def frames_prefix_equal(path, ref_path):
    """The complete frames of a (possibly crashed) file equal the reference's first ones."""
    with open_trajectory(path) as t, open_trajectory(ref_path) as r:
        n = t.n_frames()
        assert n <= r.n_frames()
        np.testing.assert_array_equal(t.steps(), r.steps()[:n])
        np.testing.assert_array_equal(t.times(), r.times()[:n])
        for s in r.species:
            for what in ("positions", "images", "velocities") + (("orientations",) if s.swimming else ()):
                a = getattr(t, what)(s.name)
                assert a.tobytes() == getattr(r, what)(s.name, slice(0, n)).tobytes(), (s.name, what)
        for name, fs in t.fields().items():
            ref_fs = r.fields()[name]
            np.testing.assert_array_equal(fs.steps, ref_fs.steps[: len(fs)])
            assert fs[:].tobytes() == ref_fs[: len(fs)].tobytes()
        return n


# ----------------------------------------------------------------------------- in-process


class Interrupt:
    """A progress callback that interrupts the run once it has advanced to step ``at``."""

    def __init__(self, at, how="SIGTERM"):
        self.at, self.how = at, how

    def __call__(self, n, steps, info):
        if n == self.at:
            if self.how == "KeyboardInterrupt":
                raise KeyboardInterrupt  # no handler ran: only periodic checkpoints exist
            os.kill(os.getpid(), getattr(signal, self.how))


SCENES = {
    "squirmers": dict(kT=0.0),  # midpoint
    "squirmers-euler": dict(kT=0.0, integrator="euler"),
    "brownian": dict(kT=0.01, gait=GAIT),  # drifter-corrector
    "brownian-em": dict(kT=0.01, integrator="euler-maruyama"),
}


@pytest.fixture(scope="module")
def references(tmp_path_factory):
    """Uninterrupted runs of every scene of SCENES (computed once)."""
    root = tmp_path_factory.mktemp("ref")
    out = {}
    for name, kw in SCENES.items():
        sc = write_scene(root / name, scene_text(**kw))
        res = R.run(load_scene(sc), path=root / name / "run.h5")
        assert not res.interrupted and res.steps_done == 40 and res.frames == 9
        out[name] = (sc, root / name / "run.h5")
    return out


# interrupt points: inside the first stored interval (every = 5), on a frame step, right at a
# checkpoint (checkpoint_every = 7), right after one, mid-run, one before the end, at the end
STEPS = [1, 3, 5, 7, 8, 14, 39, 40]


# the daily suite keeps one scene (rigid squirmers: the predictor's history is checkpointed)
@pytest.mark.parametrize("name", [n if n == "squirmers" else pytest.param(n, marks=pytest.mark.slow) for n in SCENES])
def test_signal_interrupt_then_resume_is_bit_identical(tmp_path, references, name):
    sc, ref = references[name]
    out = tmp_path / "run.h5"
    for at in STEPS:
        how = "SIGINT" if at in (5, 39) else "SIGTERM"
        res = R.run(load_scene(sc), path=out, overwrite=True, progress=Interrupt(at, how))
        assert res.interrupted and res.step == at and res.steps_done == at
        assert res.checkpoint == R.checkpoint_path(out)
        state = ckpt.read(res.checkpoint)
        assert state["step"] == at
        n = frames_prefix_equal(out, ref)  # what the interrupted file holds is already right
        assert n == len(range(0, at, 5))
        res2 = R.run(load_scene(sc), path=out, resume=True)
        assert not res2.interrupted and res2.start_step == at and res2.steps_done == 40 - at
        assert_same_file(out, ref)
        assert_clean_finish(out)


def test_interrupted_twice_and_resume_with_other_thread_count(tmp_path, references):
    """Interrupt, resume, interrupt the resumed run, resume on one thread: still identical
    (spreading is bit-identical for any number of threads, and threads do not count as a
    scene change)."""
    sc, ref = references["brownian"]
    out = tmp_path / "run.h5"
    assert R.run(load_scene(sc), path=out, progress=Interrupt(6)).interrupted
    res = R.run(load_scene(sc), path=out, resume=True, progress=Interrupt(23))
    assert res.interrupted and res.start_step == 6 and res.step == 23
    res = R.run(load_scene(sc), path=out, resume=True, threads=1)
    assert res.start_step == 23 and not res.interrupted
    assert_same_file(out, ref)
    assert_clean_finish(out)


@pytest.mark.parametrize("at,resumes_from", [(3, 0), (12, 7), (14, 14)])
def test_keyboard_interrupt_without_handler_resumes_from_last_periodic_checkpoint(
    tmp_path, references, at, resumes_from
):
    """An exception out of the loop leaves only the periodic checkpoints (every 7 steps);
    before the first one, resume reruns from step 0 (the initial state is the scene's)."""
    sc, ref = references["squirmers"]
    out = tmp_path / "run.h5"
    with pytest.raises(KeyboardInterrupt):
        R.run(load_scene(sc), path=out, progress=Interrupt(at, "KeyboardInterrupt"))
    assert os.path.exists(R.checkpoint_path(out)) == (resumes_from > 0)
    frames_prefix_equal(out, ref)
    res = R.run(load_scene(sc), path=out, resume=True)
    assert res.start_step == resumes_from and res.resumed_without_checkpoint == (resumes_from == 0)
    assert_same_file(out, ref)
    assert_clean_finish(out)


def test_resume_refuses_mismatched_or_finished_files(tmp_path, references):
    sc, ref = references["squirmers"]
    out = tmp_path / "run.h5"
    R.run(load_scene(sc), path=out, progress=Interrupt(12))
    before = out.read_bytes(), Path(R.checkpoint_path(out)).read_bytes()

    def untouched():
        assert (out.read_bytes(), Path(R.checkpoint_path(out)).read_bytes()) == before

    for change in ("time.seed=4", "time.dt=0.04", "species.tracer.count=5", "output.every=4", "thermal.kT=0.01"):
        with pytest.raises(R.SceneError, match="different scene") as e:
            R.run(load_scene(sc, [change]), path=out, resume=True)
        assert e.value.key == "resume"  # the library names its argument; the CLI says --resume
        untouched()
    # what does not change results is not a different scene
    for same in ("solver.threads=1", 'output.path="elsewhere.h5"'):
        assert R._same_scene(scene_to_toml(load_scene(sc, [same])), scene_to_toml(load_scene(sc)))
    # a checkpoint that the trajectory's frames do not reach: refuse, change nothing
    with open_trajectory(out) as t:
        assert t.steps()[-1] == 10
    state = ckpt.read(R.checkpoint_path(out))
    ckpt.write(
        R.checkpoint_path(out),
        step=30,
        Y=state["Y"],
        p=state["p"],
        S=state["S"],
        scene=state["scene"],
        version=state["version"],
    )
    mid = out.read_bytes()
    with pytest.raises(R.SceneError, match="does not match its checkpoint"):
        R.run(load_scene(sc), path=out, resume=True)
    assert out.read_bytes() == mid
    with pytest.raises(R.SceneError, match="does not exist"):
        R.run(load_scene(sc), path=tmp_path / "none.h5", resume=True)
    # a finished run has nothing to resume
    with pytest.raises(R.SceneError, match="complete"):
        R.run(load_scene(sc), path=ref, resume=True)
    # and an existing output is not replaced without overwrite
    with pytest.raises(R.SceneError, match="exists") as e:
        R.run(load_scene(sc), path=out)
    assert e.value.key == "output.path" and out.read_bytes() == mid


# ----------------------------------------------------------------------------- processes


def launch(args, cwd):
    return subprocess.Popen(cli(*args), cwd=cwd, env=env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def run_cli(args, cwd, timeout=120):
    return subprocess.run(cli(*args), cwd=cwd, env=env(), capture_output=True, text=True, timeout=timeout)


def wait_for(cond, proc, timeout=60.0):
    """Poll cond() (no HDF5 access: that could take the file lock the writer needs)."""
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if cond():
            return True
        if proc.poll() is not None:
            return False
        time.sleep(0.005)
    raise AssertionError("timed out waiting for the run")


def mdanalysis_frames(path, n_particles=10):
    """MDAnalysis reads a killed file once its open-for-write mark is cleared (h5clear -s),
    every particle (squirmers then tracers: the file's all-particles view), by the README's
    recipe."""
    mda = pytest.importorskip("MDAnalysis")
    return mda.Universe.empty(n_particles, trajectory=True).load_new(str(path), format="H5MD", convert_units=False)


def killed_outside_swmr(path) -> bool:
    """Marked open for writing but not for SWMR writing: the writer was killed while it held
    the file in plain write mode (opening it, or cutting it back on resume). No HDF5 reader
    opens such a file, SWMR or not, until the mark is cleared (h5clear -s)."""
    try:
        h5py.File(path, "r", swmr=True).close()
        return False
    except OSError:
        return is_open_for_write(path)


def check_readable(path, ref_path, tmp_path):
    """After a kill: h5py (SWMR read, as for a live file), squirmsim's reader and MDAnalysis
    read the file; its complete frames are the reference's first ones. Returns (frames,
    whether it was readable without clearing the open-for-write mark)."""
    copy = tmp_path / "copy.h5"
    shutil.copyfile(path, copy)
    direct = not killed_outside_swmr(path)
    if direct:
        with h5py.File(path, "r", swmr=is_open_for_write(path)) as f:
            assert "particles/squirmer/position/value" in f and "parameters/scene" in f
        n = frames_prefix_equal(path, ref_path)
    clear_open_flags(copy)  # what `squirmsim resume` does first (h5clear -s)
    h5py.File(copy, "r").close()  # a plain open works once the mark is cleared
    m = frames_prefix_equal(copy, ref_path)
    assert not direct or m == n
    u = mdanalysis_frames(copy)
    assert len(u.trajectory) >= m
    with open_trajectory(ref_path) as r:
        for i in range(m):
            ts = u.trajectory[i]
            np.testing.assert_array_equal(ts.positions, r.positions(None, i).astype(np.float32))
            assert ts.data["step"] == r.steps()[i]
    u.trajectory.close()
    return m, direct


@pytest.fixture(scope="module")
def crash_reference(tmp_path_factory):
    """The uninterrupted run of the crash scene: every step a frame (kills mostly land in a
    frame write), fields, checkpoints every 20 steps, Brownian squirmers with random beat
    phases."""
    root = tmp_path_factory.mktemp("crashref")
    text = scene_text(kT=0.01, steps=500, every=1, checkpoint_every=20, fields_every=50, gait=GAIT)
    sc = write_scene(root, text)
    res = R.run(load_scene(sc), path=root / "run.h5")
    return text, root / "run.h5", res.steps_done / res.wall_s


@pytest.mark.slow
def test_sigkill_at_random_moments_then_resume(tmp_path, crash_reference):
    text, ref, rate = crash_reference
    work = tmp_path / "run"
    write_scene(work, text)
    out, cpath = work / "run.h5", Path(R.checkpoint_path(work / "run.h5"))
    rnd = random.Random(6)
    # "startup": a moment from launch (imports, scene, opening or cutting back the file), at
    # the latest when the process writes its first checkpoint; "running": a moment within
    # two checkpoint intervals after the process wrote its next checkpoint (mid-step,
    # mid-frame, mid-checkpoint write). Each kill so advances the run by at most ~3
    # intervals (60 steps) whatever the machine's speed: 10 kills cannot finish 500 steps.
    interval = 20 / rate
    kinds = [
        "startup",
        "running",
        "running",
        "startup",
        "running",
        "running",
        "startup",
        "running",
        "running",
        "running",
    ]
    moments = [(k, rnd.uniform(0.0, 1.8) if k == "startup" else rnd.uniform(0.0, 2 * interval)) for k in kinds]
    killed, finished, frames_seen = 0, False, []
    for kind, delay in moments:
        args = ["resume", "run.h5"] if out.exists() else ["run", "scene.toml"]
        ino = cpath.stat().st_ino if cpath.exists() else None

        def new_checkpoint():
            try:
                return cpath.stat().st_ino != ino
            except FileNotFoundError:
                return False

        t0 = time.monotonic()
        proc = launch(args, work)
        try:
            if kind == "startup":
                wait_for(lambda: time.monotonic() - t0 >= delay or new_checkpoint(), proc)
            elif wait_for(new_checkpoint, proc):
                t1 = time.monotonic()
                wait_for(lambda: time.monotonic() - t1 >= delay, proc)
        finally:
            if proc.poll() is None:
                proc.send_signal(signal.SIGKILL)
            _, err = proc.communicate()
        if proc.returncode == 0:
            finished = True
            break
        if proc.returncode == 2 and frames_seen and frames_seen[-1][0] == 501:
            # the previous kill landed after the run had written its last frame (a machine
            # faster than the reference's rate allows for): resume rightly refuses
            assert "is complete (all 500 steps)" in err, err
            finished = True
            break
        assert proc.returncode == -signal.SIGKILL, err
        killed += 1
        if out.exists():
            frames_seen.append(check_readable(out, ref, tmp_path))
    print("kills", killed, "(frames, readable without h5clear) after each:", frames_seen)
    assert killed >= 8 and any(n > 0 for n, _ in frames_seen), (killed, frames_seen)
    if not finished:
        r = run_cli(["resume", "run.h5"], work)
        if frames_seen and frames_seen[-1][0] == 501:
            # the last kill landed after the run had written its last frame (a faster
            # machine than the reference's rate allows for): resume rightly refuses
            assert r.returncode == 2 and "is complete (all 500 steps)" in r.stderr, r.stderr
        else:
            assert r.returncode == 0, r.stderr
            assert "resumed at step" in r.stdout or "no checkpoint" in r.stdout
    assert_same_file(out, ref)
    assert_clean_finish(out)
    u = mdanalysis_frames(out)  # the finished file, directly
    assert len(u.trajectory) == 501


@pytest.fixture(scope="module")
def signal_reference(tmp_path_factory):
    """No periodic checkpoints: any checkpoint is the one the signal wrote."""
    root = tmp_path_factory.mktemp("sigref")
    text = scene_text(kT=0.01, steps=300, every=2, checkpoint_every=0, fields_every=30)
    sc = write_scene(root, text)
    R.run(load_scene(sc), path=root / "run.h5")
    return text, root / "run.h5"


def has_a_frame(path) -> bool:
    """The live file's first frame is committed (an SWMR read, polled every 50 ms)."""
    time.sleep(0.05)
    try:
        with open_trajectory(path) as t:
            return t.n_frames() >= 1
    except (OSError, KeyError):  # not yet readable as a trajectory
        return False


def live_file_is_guarded(folder):
    """While a run writes run.h5: readers follow it, nobody resumes or overwrites it."""
    cwd = os.getcwd()
    os.chdir(folder)
    try:
        with open_trajectory("run.h5") as t:  # SWMR read of the live file
            assert t.n_frames() >= 1
        r = invoke("info", "run.h5")
        assert r.exit_code == 0 and "a run is writing this file now" in r.stdout, r.output
        for args in (["resume", "run.h5"], ["run", "scene.toml", "--resume"], ["run", "scene.toml", "--overwrite"]):
            r = invoke(*args)
            assert r.exit_code == 2, (args, r.output)
            assert "is being written by a squirmsim run that is still going" in one_line(r.stderr)
    finally:
        os.chdir(cwd)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
@pytest.mark.slow
def test_signal_writes_checkpoint_and_exits_75(tmp_path, signal_reference, sig):
    text, ref = signal_reference
    write_scene(tmp_path, text)
    out = tmp_path / "run.h5"
    proc = launch(["run", "scene.toml"], tmp_path)
    try:
        # the file appears (atomically) once the run's signal handling is in place
        assert wait_for(out.exists, proc), proc.communicate()[1]
        # then for its first frame, read as a reader would (SWMR): a fixed sleep was too short
        # on a loaded machine
        assert wait_for(lambda: has_a_frame(out), proc), proc.communicate()[1]
        live_file_is_guarded(tmp_path)
        assert proc.poll() is None, "the run ended before the signal: make it longer"
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == R.EXIT_INTERRUPTED == 75, err
    lines = err.strip().splitlines()
    assert "Traceback" not in err
    step = ckpt.read(R.checkpoint_path(out))["step"]
    assert 0 < step < 300
    assert lines[-1].startswith(f"interrupted at step {step} of 300: checkpoint {out.name}.ckpt")
    assert f"squirmsim resume {out.name}" in lines[-1]
    with open_trajectory(out) as t:
        np.testing.assert_array_equal(t.steps(), np.arange(0, step, 2))
    assert not is_open_for_write(out)  # stopped by a signal: closed cleanly
    frames_prefix_equal(out, ref)
    info = run_cli(["info", "run.h5"], tmp_path)
    assert info.returncode == 0, info.stderr
    assert f"checkpoint at step {step}" in info.stdout and "squirmsim resume run.h5" in info.stdout
    assert "incomplete" in info.stdout
    r = run_cli(["run", "scene.toml", "--resume"], tmp_path)
    assert r.returncode == 0, r.stderr
    assert f"resumed at step {step}" in r.stdout
    assert_same_file(out, ref)
    assert_clean_finish(out)


def invoke(*args):
    """The CLI in-process (click's runner): exit code, stdout, stderr."""
    from click.testing import CliRunner

    from squirmsim.cli import main

    r = CliRunner().invoke(main, [str(a) for a in args])
    assert r.exception is None or isinstance(r.exception, SystemExit), r.exc_info
    return r


def one_line(text):
    lines = text.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in text, text
    return lines[0]


@pytest.mark.slow
def test_cli_refusals(tmp_path, signal_reference, monkeypatch):
    """Existing output without --overwrite; --resume with a different scene; resume of a
    finished run: one line, exit 2, files untouched."""
    text, ref = signal_reference
    write_scene(tmp_path, text)
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "run.h5"
    R.run(load_scene(tmp_path / "scene.toml"), path=out, progress=Interrupt(40))
    cpath = Path(R.checkpoint_path(out))
    before = out.read_bytes(), cpath.read_bytes()

    def untouched():
        assert (out.read_bytes(), cpath.read_bytes()) == before
        assert sorted(p.name for p in tmp_path.iterdir()) == ["run.h5", "run.h5.ckpt", "scene.toml"]

    # once as a real process: stderr is that one line, nothing else (no warnings)
    r = run_cli(["run", "scene.toml"], tmp_path)
    assert r.returncode == 2 and r.stdout == ""
    line = one_line(r.stderr)
    assert line.startswith("squirmsim: error: output.path: run.h5 exists") and "--overwrite" in line
    untouched()
    cases = [
        (["run", "scene.toml"], "output.path", "exists"),
        (["run", "scene.toml", "--resume", "--set", "time.seed=1"], "--resume", "different scene"),
        (["run", "scene.toml", "--resume", "--set", "species.squirmer.beta=-1"], "--resume", "different scene"),
        (["run", "scene.toml", "--resume", "--set", "output.fields_every=10"], "--resume", "different scene"),
        (["run", "scene.toml", "--resume", "-o", "other.h5"], "--resume", "does not exist"),
        (["resume", "other.h5"], "other.h5", "no such trajectory"),
    ]
    for args, key, what in cases:
        r = invoke(*args)
        assert r.exit_code == 2, (args, r.output)
        line = one_line(r.stderr)
        assert line.startswith(f"squirmsim: error: {key}") and what in line, (args, line)
        untouched()
    shutil.copyfile(ref, tmp_path / "done.h5")
    r = invoke("resume", "done.h5")
    assert r.exit_code == 2 and "complete" in one_line(r.stderr)
    assert (tmp_path / "done.h5").read_bytes() == ref.read_bytes()
    (tmp_path / "done.h5").unlink()
    # --overwrite replaces the interrupted run (and drops its checkpoint)
    r = invoke("run", "scene.toml", "--overwrite")
    assert r.exit_code == 0, r.output
    assert_same_file(out, ref)
    assert_clean_finish(out)


HOLD_OPEN = """
import sys, time, h5py
f = h5py.File(sys.argv[1], "a", libver="latest")  # plain write mode, as while opening or cutting back
print("ready", flush=True)
time.sleep(60)
"""


@pytest.mark.slow
def test_killed_while_file_open_outside_swmr(tmp_path, signal_reference, monkeypatch):
    """A writer killed while it held the file outside SWMR mode leaves a mark that no reader
    accepts: `info` says so in one line, `resume` clears it (the writer is dead) and ends
    identical."""
    text, ref = signal_reference
    write_scene(tmp_path, text)
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "run.h5"
    R.run(load_scene(tmp_path / "scene.toml"), path=out, progress=Interrupt(57))
    proc = subprocess.Popen([sys.executable, "-c", HOLD_OPEN, str(out)], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
    finally:
        proc.kill()
        proc.wait()
    assert is_open_for_write(out)
    keep = tmp_path / "killed.h5"
    shutil.copyfile(out, keep)
    shutil.copyfile(R.checkpoint_path(out), str(keep) + ".ckpt")
    # no live run holds the file's writer lock, so info and analyze clear the mark (as
    # h5clear -s) and read the committed frames; resume handles it too (below)
    r = invoke("info", "run.h5")
    assert r.exit_code == 0 and "checkpoint at step 57" in r.stdout, r.output
    shutil.copyfile(keep, out)
    r = invoke("analyze", "msd", "run.h5", "--species", "squirmer", "-o", str(tmp_path / "an"), "--no-figures")
    assert r.exit_code == 0, r.output
    shutil.copyfile(keep, out)
    # both ways of resuming clear the mark (run --resume holds the file's lock meanwhile)
    for args in (["resume", "run.h5"], ["run", "scene.toml", "--resume"]):
        r = invoke(*args)
        assert r.exit_code == 0, r.output
        assert "resumed at step 57" in r.stdout
        assert_same_file(out, ref)
        assert_clean_finish(out)
        shutil.copyfile(keep, out)
        shutil.copyfile(str(keep) + ".ckpt", R.checkpoint_path(out))
        assert killed_outside_swmr(out) == killed_outside_swmr(keep)
