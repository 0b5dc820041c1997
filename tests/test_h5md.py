"""H5MD trajectory writer/reader, crash safety, MDAnalysis interoperability, XDMF."""

import os
import random
import signal
import subprocess
import sys
import textwrap
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import h5py
import numpy as np
import pytest

from squirmsim.io.h5md import (
    SpeciesInfo,
    TrajectoryWriter,
    clear_open_flags,
    is_open_for_write,
    open_trajectory,
)
from squirmsim.io.xdmf import check_xdmf, write_xdmf

REPO = Path(__file__).resolve().parents[1]
BOX = np.array([20.0, 24.0, 28.0])
SCENE = '[time]\ndt = 0.01\nsteps = 50\nseed = 7\n\n[output]\nevery = 10\n\n[[species]]\nname = "tracer"\n'
SPECIES = [
    SpeciesInfo("tracer", 5, 1.0, False, dict(swim_speed=0.0, beta=0.0, rigid=True, flow=True)),
    SpeciesInfo("squirmer", 3, 2.5, True, dict(swim_speed=10.0, beta=-1.0, rigid=True, flow=False)),
]
N = sum(s.count for s in SPECIES)
GRID, STRIDE = (8, 6, 4), 2


def make_frames(n_frames, every=10, seed=0):
    rng = np.random.default_rng(seed)
    frames = []
    for k in range(n_frames):
        o = rng.normal(size=(N, 3))
        frames.append(
            dict(
                step=every * k,
                time=0.01 * every * k,
                positions=rng.random((N, 3)) * BOX,
                images=rng.integers(-3, 4, (N, 3)),
                velocities=rng.normal(size=(N, 3)),
                orientations=o / np.linalg.norm(o, axis=1, keepdims=True),
            )
        )
    return frames


def write_file(path, frames, fields_every=2):
    rng = np.random.default_rng(1)
    fields = []
    with TrajectoryWriter(
        path,
        box=BOX,
        species=SPECIES,
        scene_toml=SCENE,
        field_shape=GRID,
        field_stride=STRIDE,
        observables=["polar_order"],
    ) as w:
        for k, fr in enumerate(frames):
            w.write_frame(**fr)
            w.write_observable("polar_order", fr["step"], fr["time"], 0.1 * k)
            w.write_observable("cg_iterations", fr["step"], fr["time"], 3 + k)  # created lazily
            if k % fields_every == 0:
                u = rng.normal(size=(3, *GRID))
                w.write_field(fr["step"], fr["time"], u)
                fields.append(u)
    return fields


@pytest.fixture
def traj(tmp_path):
    frames = make_frames(6)
    path = tmp_path / "run.h5"
    fields = write_file(path, frames)
    return path, frames, fields


def stacked(frames, key, sl):
    return np.stack([fr[key][sl] for fr in frames])


def test_round_trip(traj):
    path, frames, fields = traj
    sl = {"tracer": slice(0, 5), "squirmer": slice(5, 8)}
    with open_trajectory(path) as t:
        assert t.species == SPECIES
        np.testing.assert_array_equal(t.box, BOX)
        assert t.scene_toml == SCENE
        assert t.n_frames() == t.n_frames("tracer") == 6
        np.testing.assert_array_equal(t.steps("squirmer"), [fr["step"] for fr in frames])
        np.testing.assert_allclose(t.times(), [fr["time"] for fr in frames])
        for name, s in sl.items():
            np.testing.assert_array_equal(t.positions(name), stacked(frames, "positions", s))
            np.testing.assert_array_equal(t.images(name), stacked(frames, "images", s))
            np.testing.assert_array_equal(t.velocities(name), stacked(frames, "velocities", s))
            np.testing.assert_array_equal(
                t.unwrapped(name), stacked(frames, "positions", s) + stacked(frames, "images", s) * BOX
            )
        np.testing.assert_array_equal(t.orientations("squirmer"), stacked(frames, "orientations", sl["squirmer"]))
        with pytest.raises(KeyError):
            t.orientations("tracer")
        # frame selections: int, negative step, unsorted indices; global arrays
        all_pos = stacked(frames, "positions", slice(None))
        np.testing.assert_array_equal(t.positions(None), all_pos)
        np.testing.assert_array_equal(t.positions("tracer", -1), frames[-1]["positions"][:5])
        np.testing.assert_array_equal(t.positions(None, slice(None, None, -2)), all_pos[::-2])
        np.testing.assert_array_equal(t.positions(None, [4, 1, 4]), all_pos[[4, 1, 4]])
        assert np.isnan(t.orientations()[:, :5]).all()
        chunks = list(t.iter_chunks("squirmer", "unwrapped", chunk_frames=4))
        assert [c.start for c in chunks] == [0, 4] and [len(c.steps) for c in chunks] == [4, 2]
        np.testing.assert_array_equal(np.concatenate([c.data for c in chunks]), t.unwrapped("squirmer"))

        fs = t.fields()["velocity"]
        assert len(fs) == 3 and fs.shape == (3, 4, 3, 2) and fs.stride == STRIDE
        np.testing.assert_array_equal(fs.steps, [0, 20, 40])
        np.testing.assert_allclose(fs.spacing, BOX / GRID * STRIDE)
        assert fs[1].dtype == np.float32
        np.testing.assert_array_equal(fs[1], fields[1][:, ::2, ::2, ::2].astype(np.float32))

        obs = t.observables
        np.testing.assert_allclose(obs["polar_order"].values, 0.1 * np.arange(6))
        np.testing.assert_array_equal(obs["cg_iterations"].values, 3 + np.arange(6))
        assert obs["cg_iterations"].values.dtype == np.int64

        s = t.summary()
        assert [d["name"] for d in s["species"]] == ["tracer", "squirmer"]
        assert s["species"][1]["count"] == 3 and s["species"][1]["swimming"]
        assert s["frames"] == 6 and s["step_range"] == [0, 50]
        assert s["scene"] == {"seed": 7, "steps": 50, "dt": 0.01}
        assert s["fields"]["velocity"]["frames"] == 3 and not s["open_for_write"]
        assert "particles/squirmer/orientation/value" in s["datasets"]
        assert "particles/tracer/orientation/value" not in s["datasets"]
        assert s["file_size"] == path.stat().st_size


def test_layout(traj):
    path, _, _ = traj
    with h5py.File(path, "r") as f:
        assert list(f["h5md"].attrs["version"]) == [1, 1]
        assert f["h5md/creator"].attrs["name"] == "squirmsim"
        assert "version" in f["h5md/creator"].attrs and "name" in f["h5md/author"].attrs
        # the all-particles view first (MDAnalysis reads the first group), then scene order
        assert list(f["particles"]) == ["all", "tracer", "squirmer"]
        view = f["particles/all"]
        assert [n.decode() for n in view.attrs["view_of"]] == ["tracer", "squirmer"]
        for el in ("position", "image", "velocity"):
            assert view[el]["value"].is_virtual and view[el]["value"].shape == (6, N, 3)
            np.testing.assert_array_equal(view[el]["value"][:, 5:], f[f"particles/squirmer/{el}/value"][:])
            np.testing.assert_array_equal(view[el]["value"][:, :5], f[f"particles/tracer/{el}/value"][:])
        np.testing.assert_allclose(f["observables/dt/value"][:], 0.1)
        g = f["particles/squirmer"]
        assert g["box"].attrs["dimension"] == 3
        assert [b.decode() for b in g["box"].attrs["boundary"]] == ["periodic"] * 3
        np.testing.assert_array_equal(g["box/edges/value"][:], np.tile(BOX, (6, 1)))
        assert g["position/value"].dtype == np.float64 and g["image/value"].dtype == np.int32
        assert g["position/value"].chunks is not None and g["position/value"].maxshape[0] is None
        assert g["species"].attrs["radius"] == 2.5 and g["species"].attrs["beta"] == -1.0
        assert f["fields/velocity/value"].dtype == np.float32
        assert f["fields/velocity"].attrs["stride"] == STRIDE
        assert f["parameters/scene"].asstr()[()] == SCENE


def test_no_silent_overwrite(traj):
    path, frames, _ = traj
    with pytest.raises(FileExistsError):
        TrajectoryWriter(path, box=BOX, species=SPECIES, scene_toml=SCENE)
    with open_trajectory(path) as t:
        assert t.n_frames() == 6  # untouched
    TrajectoryWriter(path, box=BOX, species=SPECIES, scene_toml=SCENE, mode="w").close()
    with open_trajectory(path) as t:
        assert t.n_frames() == 0 and t.summary()["step_range"] is None


def test_mdanalysis_reads_every_particle_and_dt(traj):
    """The README's recipe: every particle of a two-species file, and the frame interval."""
    mda = pytest.importorskip("MDAnalysis")
    import warnings

    path, frames, _ = traj
    # H5MDReader has no topology of its own (it looks for /particles/trajectory) and our
    # files carry no units (those of the scene, unknown to MDAnalysis): convert_units=False.
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # e.g. "Reader has no dt information"
        u = mda.Universe.empty(N, trajectory=True).load_new(str(path), format="H5MD", convert_units=False)
        assert u.trajectory.dt == pytest.approx(0.1)
        assert len(u.trajectory) == 6 and u.atoms.n_atoms == N
        for ts, fr in zip(u.trajectory, frames):
            np.testing.assert_allclose(ts.positions, fr["positions"], rtol=1e-6)
            np.testing.assert_allclose(ts.velocities, fr["velocities"], rtol=1e-6)
            np.testing.assert_allclose(ts.dimensions, [*BOX, 90, 90, 90])
            assert ts.time == pytest.approx(fr["time"]) and ts.data["step"] == fr["step"]


def test_single_species_file_has_no_view(tmp_path):
    one = [SPECIES[0]]
    with TrajectoryWriter(tmp_path / "one.h5", box=BOX, species=one, scene_toml=SCENE) as w:
        for fr in make_frames(2):
            w.write_frame(fr["step"], fr["time"], fr["positions"][:5], fr["images"][:5], fr["velocities"][:5])
    with h5py.File(tmp_path / "one.h5", "r") as f:
        assert list(f["particles"]) == ["tracer"]
    with open_trajectory(tmp_path / "one.h5") as t:
        assert [s.name for s in t.species] == ["tracer"] and t.n_frames() == 2


def test_view_follows_truncation_and_append(traj, tmp_path):
    path, frames, _ = traj
    copy = tmp_path / "copy.h5"
    copy.write_bytes(path.read_bytes())
    w = TrajectoryWriter.open_append(copy)
    w.truncate_after(15)
    w.close()
    with h5py.File(copy, "r") as f:
        assert f["particles/all/position/value"].shape == (2, N, 3)
        assert f["observables/dt/value"].shape == (2,)
    with open_trajectory(copy) as t:
        assert [s.name for s in t.species] == ["tracer", "squirmer"] and t.n_frames() == 2


def test_truncate_and_append(traj):
    path, frames, _ = traj
    w = TrajectoryWriter.open_append(path)
    assert w.n_frames == 6 and w.last_step == 50
    w.truncate_after(25)
    assert w.n_frames == 3 and w.last_step == 20
    with pytest.raises(ValueError):
        w.write_frame(**frames[1])  # step 10 <= 20
    more = make_frames(5, seed=3)[3:]  # steps 30, 40
    for fr in more:
        w.write_frame(**fr)
        w.write_observable("polar_order", fr["step"], fr["time"], -1.0)
    w.close()
    with open_trajectory(path) as t:
        np.testing.assert_array_equal(t.steps(), [0, 10, 20, 30, 40])
        np.testing.assert_array_equal(t.positions(None, slice(3, None)), stacked(more, "positions", slice(None)))
        np.testing.assert_array_equal(t.positions(None, slice(0, 3)), stacked(frames[:3], "positions", slice(None)))
        np.testing.assert_array_equal(t.fields()["velocity"].steps, [0, 20])
        np.testing.assert_allclose(t.observables["polar_order"].values, [0, 0.1, 0.2, -1, -1])
        np.testing.assert_array_equal(t.observables["cg_iterations"].steps, [0, 10, 20])


WRITER = textwrap.dedent("""
    import sys, numpy as np
    from squirmsim.io.h5md import SpeciesInfo, TrajectoryWriter
    n, path = 4000, sys.argv[1]
    sp = [SpeciesInfo("a", n, 1.0, False), SpeciesInfo("b", n, 2.0, True)]
    base = np.arange(2 * n * 3, dtype=float).reshape(-1, 3) * 1e-3
    w = TrajectoryWriter(path, box=50.0, species=sp, scene_toml="", field_shape=24,
                         observables=["x"])
    for step in range(10**9):
        p = (base + step) % 50.0
        w.write_frame(step, 0.5 * step, p, np.full(p.shape, step), p, p)
        w.write_observable("x", step, 0.5 * step, float(step))
        if step % 3 == 0:
            w.write_field(step, 0.5 * step, np.full((3, 24, 24, 24), step, dtype=float))
        if step == 2:
            print("ready", flush=True)
""")


def _check_consistent(path):
    """What a killed writer must leave: a readable file with complete frames."""
    with h5py.File(path, "r", swmr=True) as f:
        for top in ("particles", "fields", "observables"):

            def visit(name, g):
                if isinstance(g, h5py.Group) and "value" in g:
                    lengths = [g[k].shape[0] for k in ("step", "time", "value")]
                    # at most the one frame being written when killed is incomplete
                    assert max(lengths) - min(lengths) <= 1, (top, name, lengths)

            f[top].visititems(visit)
    with open_trajectory(path) as t:
        n = t.n_frames()
        assert n >= 3
        steps = t.steps()
        np.testing.assert_array_equal(steps, np.arange(n))
        base = np.arange(2 * 4000 * 3, dtype=float).reshape(-1, 3) * 1e-3
        for k in (0, n - 1):
            np.testing.assert_array_equal(t.positions(None, k), (base + k) % 50.0)
            np.testing.assert_array_equal(t.images("b", k), k)
        fs = t.fields()["velocity"]
        assert fs.steps[-1] <= n - 1  # written after its frame
        np.testing.assert_array_equal(fs[len(fs) - 1], fs.steps[-1])
        obs = t.observables["x"]
        np.testing.assert_array_equal(obs.values, obs.steps)
        return n


def test_sigkill_leaves_readable_file(tmp_path):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]))
    rnd = random.Random(1234)
    for trial in range(6):
        path = tmp_path / f"killed{trial}.h5"
        proc = subprocess.Popen(
            [sys.executable, "-c", WRITER, str(path)],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            assert proc.stdout.readline().strip() == "ready", proc.stderr.read()
            if trial == 0:  # SWMR: a reader may follow the live run
                with open_trajectory(path) as t:
                    assert t.n_frames() >= 3
            time.sleep(rnd.uniform(0.0, 0.4))
        finally:
            proc.send_signal(signal.SIGKILL)
            proc.wait()
        assert proc.returncode == -signal.SIGKILL
        n = _check_consistent(path)
        assert is_open_for_write(path)

    # resume after the last crash: refuse without recover, then append and close cleanly
    with pytest.raises(OSError):
        TrajectoryWriter.open_append(path)
    with TrajectoryWriter.open_append(path, recover=True) as w:
        assert w.n_frames == n and w.last_step == n - 1
        p = (np.arange(2 * 4000 * 3, dtype=float).reshape(-1, 3) * 1e-3 + n) % 50.0
        w.write_frame(n, 0.5 * n, p, np.full(p.shape, n), p, p)
    assert not is_open_for_write(path)
    with h5py.File(path, "r") as f:  # plain (non-SWMR) open works again
        assert f["particles/a/position/value"].shape[0] == n + 1


def test_clear_open_flags_lets_mdanalysis_read_killed_file(tmp_path):
    mda = pytest.importorskip("MDAnalysis")
    path = tmp_path / "k.h5"
    w = TrajectoryWriter(path, box=BOX, species=SPECIES, scene_toml=SCENE)
    for fr in make_frames(3):
        w.write_frame(**fr)
    w._f.flush()
    # what SIGKILL leaves: a file still marked open; copy it while the writer holds it
    killed = tmp_path / "killed.h5"
    killed.write_bytes(path.read_bytes())
    w.close()
    assert is_open_for_write(killed)
    with pytest.raises(OSError):
        h5py.File(killed, "r")
    assert clear_open_flags(killed) and not is_open_for_write(killed)
    assert not clear_open_flags(killed)
    u = mda.Universe.empty(N, trajectory=True).load_new(str(killed), format="H5MD", convert_units=False)
    assert len(u.trajectory) == 3


def test_xdmf(traj, tmp_path):
    path, frames, _ = traj
    out = write_xdmf(path)
    assert out == path.with_suffix(".xdmf")
    assert check_xdmf(out) == []
    root = ET.parse(out).getroot()
    (temporal,) = [g for g in root.iter("Grid") if g.get("CollectionType") == "Temporal"]
    steps = temporal.findall("Grid")
    assert [float(g.find("Time").get("Value")) for g in steps] == [fr["time"] for fr in frames]
    for k, g in enumerate(steps):
        blocks = {b.get("Name"): b for b in g.findall("Grid")}
        assert list(blocks) == ["velocity", "tracer", "squirmer"]
        # the field shown at a frame is the latest snapshot (fields every 2nd frame)
        assert blocks["velocity"].find("Information").get("Value") == str(20 * (k // 2))
        topo = blocks["velocity"].find("Topology")
        assert topo.get("TopologyType") == "3DCoRectMesh" and topo.get("Dimensions") == "4 3 2"
        for name, n in (("tracer", 5), ("squirmer", 3)):
            b = blocks[name]
            assert b.find("Topology").get("TopologyType") == "Polyvertex"
            assert b.find("Topology").get("NumberOfElements") == str(n)
            attrs = {a.get("Name") for a in b.findall("Attribute")}
            assert attrs == ({"radius", "orientation"} if name == "squirmer" else {"radius"})


def test_check_xdmf_finds_bad_references(traj, tmp_path):
    path, _, _ = traj
    (tmp_path / "elsewhere").mkdir()
    out = write_xdmf(path, tmp_path / "elsewhere" / "run.xdmf")
    assert check_xdmf(out) == []  # the H5 reference is relative to the XDMF file
    text = out.read_text()
    bad = tmp_path / "elsewhere" / "bad.xdmf"
    bad.write_text(text.replace("/particles/tracer/radius", "/particles/tracer/nope", 1))
    assert any("no such dataset" in p for p in check_xdmf(bad))
    bad.write_text(text.replace("</Xdmf>", ""))
    with pytest.raises(ET.ParseError):
        check_xdmf(bad)


def test_open_append_can_cut_back_in_the_same_open(traj, tmp_path):
    """keep_through does what truncate_after does, without a second stretch outside SWMR."""
    path, _, _ = traj
    a, b = tmp_path / "a.h5", tmp_path / "b.h5"
    a.write_bytes(path.read_bytes())
    b.write_bytes(path.read_bytes())
    with TrajectoryWriter.open_append(a, keep_through=25) as w:
        assert w.n_frames == 3 and w.last_step == 20 and w._f.swmr_mode
    w = TrajectoryWriter.open_append(b)
    w.truncate_after(25)
    w.close()
    with open_trajectory(a) as ta, open_trajectory(b) as tb:
        np.testing.assert_array_equal(ta.steps(), tb.steps())
        np.testing.assert_array_equal(ta.positions(), tb.positions())
        assert ta.observables.keys() == tb.observables.keys()
        for k in ta.observables:
            np.testing.assert_array_equal(ta.observables[k].steps, tb.observables[k].steps)
        np.testing.assert_array_equal(ta.fields()["velocity"].steps, tb.fields()["velocity"].steps)
