"""Files that are not readable trajectories (issue 20, items 1-3 and 10): damaged ones
(cut short by an interrupted copy or a full disk, a zeroed tail), other programs' files,
and what `info` says about what made a file and about a live run.

The hang these guard against: a SWMR reader (which squirmsim used for any file that a
plain open refused, a short file included) retries a metadata block that fails its
checksum 100 times, sleeping 1 ns, 2 ns, 4 ns, ... in between, inside one C call (Ctrl-C
waits for it): on a file cut in half that is ~2^100 ns. Every command must answer a
damaged file within seconds with one line naming it, exit status 2, and leave it as it was.
"""

from __future__ import annotations

import json
import os
import struct
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest

from squirmsim import run as R
from squirmsim.io.h5md import _lookup3, _superblock, open_trajectory
from squirmsim.scene import load_scene, scene_to_toml

from .test_resume import REPO, Interrupt, invoke, one_line, scene_text, write_scene

# the CLI in a child process, every case in one interpreter (one start-up), each case
# timed; the parent's timeout catches a hang that the child could not report
CHILD = r"""
import json, sys, time
from click.testing import CliRunner
from squirmsim.cli import main
out = []
for args in json.loads(sys.argv[1]):
    t0 = time.monotonic()
    r = CliRunner().invoke(main, args)
    out.append(dict(args=args, code=r.exit_code, stdout=r.stdout, stderr=r.stderr,
                    exc=None if r.exception is None or isinstance(r.exception, SystemExit) else repr(r.exception),
                    seconds=time.monotonic() - t0))
print(json.dumps(out))
"""


def run_child(cases, cwd, timeout=60):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]))
    cmd = [sys.executable, "-c", CHILD, json.dumps(cases)]
    r = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A small finished run (10 particles, 11 frames, ~0.8 MB) and its scene."""
    root = tmp_path_factory.mktemp("finished")
    sc = write_scene(root, scene_text(steps=10, every=1, checkpoint_every=5, fields_every=0))
    R.run(load_scene(sc), path=root / "run.h5")
    return root / "run.h5"


def mark_open(path) -> None:
    """Set the superblock's open-for-write mark, as a run that is killed leaves it."""
    sb, _ = _superblock(path)
    sb = sb[:11] + b"\x05" + sb[12:]
    with open(path, "r+b") as fh:
        fh.write(sb + struct.pack("<I", _lookup3(sb)))


def damaged_copies(src, folder) -> list[str]:
    data = src.read_bytes()
    names = []
    for pct in (10, 50, 90):  # cut short, as an interrupted copy or a full disk leaves it
        names.append(f"cut{pct}.h5")
        (folder / names[-1]).write_bytes(data[: len(data) * pct // 100])
    names.append("zeroed.h5")  # the last 64 KiB zeroed (the last chunk holds the frames' steps)
    (folder / names[-1]).write_bytes(data[: -(64 << 10)] + bytes(64 << 10))
    names.append("killed_cut50.h5")  # a copy, cut short, of a file whose run was killed or still going
    (folder / names[-1]).write_bytes(data)
    mark_open(folder / names[-1])
    blob = (folder / names[-1]).read_bytes()
    (folder / names[-1]).write_bytes(blob[: len(blob) // 2])
    names.append("killed_head.h5")  # only its first 2 KB: the root group is lost, not "another program's file"
    (folder / names[-1]).write_bytes(blob[:2000])
    return names


def test_damaged_file_answers_at_once_in_one_line_and_stays_untouched(tmp_path, finished):
    names = damaged_copies(finished, tmp_path)
    before = {n: (tmp_path / n).read_bytes() for n in names}
    cases = []
    for n in names:
        cases += [["info", n], ["analyze", "msd", n, "-o", "an", "--no-figures"], ["analyze", "all", n, "-o", "an"]]
        cases += [["resume", n]]
    t0 = time.monotonic()
    results = run_child(cases, tmp_path)
    wall = time.monotonic() - t0
    lines = {}
    for res in results:
        args, name = res["args"], next(a for a in res["args"] if a.endswith(".h5"))
        assert res["exc"] is None, res
        assert res["code"] == 2, res
        assert res["seconds"] < 10, res  # before the fix: minutes to forever
        line = one_line(res["stderr"])
        assert line.startswith(f"squirmsim: error: {name}: damaged ("), (args, line)
        assert "copy it again" in line and f"squirmsim run SCENE -o {name} --overwrite" in line, line
        assert res["stdout"] == "", res
        assert lines.setdefault(name, line) == line, (args, line)  # one phrasing in every command
    assert "cut short: " in lines["cut50.h5"] and "cut short: " in lines["killed_cut50.h5"]
    assert "no frame is readable" in lines["cut90.h5"]  # the index is there, the frames' chunks are not
    assert "zeroed or garbled" in lines["zeroed.h5"]
    for n in names:
        assert (tmp_path / n).read_bytes() == before[n], n
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(names)  # nothing written beside them
    assert wall < 120


def test_intact_copy_still_reads(tmp_path, finished):
    """The checks refuse nothing intact: a finished file, and one marked open (killed run)."""
    data = finished.read_bytes()
    (tmp_path / "ok.h5").write_bytes(data)
    (tmp_path / "killed.h5").write_bytes(data)
    mark_open(tmp_path / "killed.h5")
    for n in ("ok.h5", "killed.h5"):
        with open_trajectory(tmp_path / n) as t:
            assert t.n_frames() == 11
            np.testing.assert_array_equal(t.steps(), np.arange(11))


def foreign_files(folder) -> dict[str, str]:
    (folder / "empty.h5").write_bytes(b"")
    (folder / "text.h5").write_text("step,x,y,z\n0,1,2,3\n")
    with h5py.File(folder / "other.h5", "w") as f:  # another program's HDF5 file
        f["data"] = np.arange(3)
    with h5py.File(folder / "h5md_only.h5", "w") as f:  # H5MD with no particles
        f.create_group("h5md").attrs["version"] = [1, 1]
    return {
        "empty.h5": "not an HDF5 file (it is empty)",
        "text.h5": "not an HDF5 file",
        "other.h5": "not a squirmsim trajectory (no /h5md group)",
        "h5md_only.h5": "not a squirmsim trajectory (no /particles group)",
    }


def test_foreign_files_get_one_phrasing_in_every_command(tmp_path, monkeypatch):
    want = foreign_files(tmp_path)
    monkeypatch.chdir(tmp_path)
    for name, problem in want.items():
        before = (tmp_path / name).read_bytes()
        for args in (["info", name], ["analyze", "msd", name, "-o", "an", "--no-figures"], ["resume", name]):
            r = invoke(*args)
            assert r.exit_code == 2, (args, r.output)
            assert one_line(r.stderr) == f"squirmsim: error: {name}: {problem}", (args, r.stderr)
        assert (tmp_path / name).read_bytes() == before


def test_stored_scene_and_info_name_what_auto_resolved_to(tmp_path, monkeypatch):
    """integrator = "auto", grid = "auto": the file records the integrator, method and grid
    the run used (/parameters attributes, a comment in the stored scene), `info` shows them,
    and the stored scene still equals the scene file: resume and run --resume accept it."""
    text = scene_text(steps=12, every=2, checkpoint_every=4, fields_every=0).replace("grid = 24", 'grid = "auto"')
    sc = write_scene(tmp_path, text)
    monkeypatch.chdir(tmp_path)
    scene = load_scene(sc)
    assert scene.time.integrator == "auto" and scene.domain.grid is None
    res = R.run(scene, path=tmp_path / "run.h5", progress=Interrupt(5))
    assert res.interrupted
    with h5py.File(tmp_path / "run.h5", "r") as f:
        attrs = dict(f["parameters"].attrs)
        stored = f["parameters/scene"].asstr()[()]
    grid = tuple(int(n) for n in attrs["grid"])
    assert attrs["integrator"] == "midpoint" and attrs["method"] == "fcm" and len(grid) == 3
    assert f"integrator midpoint, method fcm, grid {' x '.join(map(str, grid))}" in stored.splitlines()[1]
    assert 'integrator = "auto"' in stored and 'grid = "auto"' in stored  # the scene as given
    assert R._same_scene(stored, scene_to_toml(scene))
    r = invoke("info", "run.h5")
    assert r.exit_code == 0, r.output
    assert "integrator midpoint (auto)" in r.stdout, r.stdout
    assert f"method     fcm, grid {'x'.join(map(str, grid))} (auto)" in r.stdout, r.stdout
    r = invoke("run", "scene.toml", "--resume")  # the scene file, "auto" and all
    assert r.exit_code == 0 and "resumed at step" in r.stdout, r.output
    r = invoke("resume", "run.h5")  # from the stored scene, comment and all
    assert r.exit_code == 2 and "is complete" in one_line(r.stderr), r.output


def test_resume_overwrite_message_says_it_once(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    write_scene(tmp_path, scene_text(steps=4))
    r = invoke("run", "scene.toml", "--resume", "--overwrite")
    assert r.exit_code == 2
    line = one_line(r.stderr)
    assert line == "squirmsim: error: --resume continues the output and --overwrite replaces it: give one of them"


def test_info_on_a_live_run_without_checkpoint(tmp_path, monkeypatch):
    """A run still going with no checkpoint yet: `info` says so, not "resume from step 0"."""
    monkeypatch.chdir(tmp_path)
    sc = write_scene(tmp_path, scene_text(steps=40))
    scene = load_scene(sc)
    from squirmsim.io.h5md import SpeciesInfo

    locks = []
    w = R._create_trajectory(
        tmp_path / "run.h5",
        R.checkpoint_path(tmp_path / "run.h5"),
        locks,
        box=12.0,
        species=[SpeciesInfo.from_scene(s) for s in scene.species],
        scene_toml=scene_to_toml(scene),
    )
    try:
        w.write_frame(0, 0.0, np.zeros((10, 3)), np.zeros((10, 3), int), np.zeros((10, 3)), np.ones((10, 3)))
        r = invoke("info", "run.h5")
        status = next(ln for ln in r.stdout.splitlines() if ln.startswith("status"))
        assert r.exit_code == 0 and "running" in status and "no checkpoint yet" in status, r.stdout
        assert "starts it over" in status and "from step 0" not in status, status
        assert "a run is writing this file now" in r.stdout
    finally:
        w.close()
        for lock in locks:
            lock.release()
