"""The Python API (issue 12): Simulation, load_scene, observers, the run loop they share.

Every comparison with a file is bit for bit: the CLI's run and `Simulation.step` are the
same loop, so they must give the same numbers, not close ones.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import numba
import numpy as np
import pytest

import squirmsim
from squirmsim import Simulation, load_scene
from squirmsim.integrate import INTEGRATORS, SteppableModel, Stepper
from squirmsim.io.h5md import open_trajectory
from squirmsim.scene import INTEGRATORS as SCENE_INTEGRATORS
from squirmsim.scene import scene_to_toml
from squirmsim.scene_types import SceneError

ROOT = Path(__file__).resolve().parents[1]

# two swimmers and two passive tracers: orientations, rotation and the barrier all move
SCENE = {
    "domain": {"box": 8.0},
    "fluid": {"viscosity": 1.0},
    "species": [
        {
            "name": "swimmer",
            "radius": 1.0,
            "count": 2,
            "swim_speed": 0.5,
            "beta": -1.0,
            "positions": [[2.0, 2.0, 2.0], [5.0, 5.5, 6.0]],
            "orientations": [[1.0, 0.0, 0.0], [0.0, 0.6, 0.8]],
        },
        {"name": "tracer", "radius": 0.5, "count": 2, "rigid": False, "force": [0.0, 0.0, -0.3]},
    ],
    "time": {"dt": 0.05, "steps": 12, "seed": 3},
    "output": {"every": 3, "checkpoint_every": 4, "path": "api.h5"},
    "solver": {"tolerance": 1e-3},
}


def _toml(d) -> str:
    import tomli_w

    return tomli_w.dumps(d)


def test_scene_sources_agree(tmp_path):
    """A TOML path, the same dict, and the resolved Scene give the same scene and the same steps."""
    path = tmp_path / "s.toml"
    path.write_text(_toml(SCENE))
    from_path, from_dict = load_scene(path), load_scene(SCENE)
    assert scene_to_toml(from_path) == scene_to_toml(from_dict)
    sims = [Simulation(path), Simulation(SCENE), Simulation(from_dict)]
    for s in sims:
        s.step(3)
    for s in sims[1:]:
        for name in ("swimmer", "tracer"):
            assert np.array_equal(s.positions(name), sims[0].positions(name))
            assert np.array_equal(s.orientations(name), sims[0].orientations(name))
    assert sims[0].time == pytest.approx(0.15) and sims[0].step_index == 3


def test_overrides_and_numpy_values():
    swimmer = dict(SCENE["species"][0], positions=np.array(SCENE["species"][0]["positions"]))
    sc = load_scene({**SCENE, "species": [swimmer, SCENE["species"][1]]}, ["species.tracer.count=3", "time.steps=5"])
    assert sc.species[1].count == 3 and sc.time.steps == 5
    with pytest.raises(SceneError) as e:
        load_scene(SCENE, ["time.steps"])
    assert e.value.key == "overrides" and "--" not in str(e.value)
    with pytest.raises(SceneError) as e:
        load_scene({**SCENE, "time": {"dt": 0.05, "steps": -1}})
    assert e.value.key == "time.steps"


def test_step_matches_the_written_trajectory(tmp_path):
    """step(n) reaches the positions, velocities and orientations the run writes, bit for bit;
    positions are unwrapped, velocities are those of the step just taken."""
    out = tmp_path / "run.h5"
    res = Simulation(SCENE).run(out)
    assert res.steps_done == 12 and res.frames == 5 and not res.interrupted
    sim = Simulation(SCENE)
    with open_trajectory(out) as t:
        steps = t.steps("tracer")
        for k, n in enumerate(steps):
            sim.step(n - sim.step_index)
            for name in ("swimmer", "tracer"):
                assert np.array_equal(sim.positions(name), t.unwrapped(name)[k]), (name, n)
            assert np.array_equal(sim.orientations("swimmer"), t.orientations("swimmer")[k])
            if k:  # the file stores a step's velocity with the frame the step leaves
                sim2 = Simulation(SCENE)
                sim2.step(n + 1)
                assert np.array_equal(
                    sim2.velocities(), np.concatenate([t.velocities(name)[k] for name in ("swimmer", "tracer")])
                )
    assert sim.positions().shape == (4, 3)
    assert np.allclose(np.linalg.norm(sim.orientations("swimmer"), axis=1), 1.0)
    with pytest.raises(KeyError, match="no species 'nope'"):
        sim.positions("nope")
    with pytest.raises(RuntimeError, match="no step"):
        Simulation(SCENE).velocities()


def test_observers_fire_at_their_steps_in_step_and_run(tmp_path):
    sim = Simulation(SCENE)
    seen, every3 = [], []
    sim.observe(lambda s: seen.append(s.step_index))
    cb = sim.observe(lambda s: every3.append((s.step_index, s.positions("tracer"))), every=3)
    sim.step(7)
    assert seen == list(range(1, 8)) and [n for n, _ in every3] == [3, 6]
    sim.unobserve(cb)
    sim.step(2)
    assert [n for n, _ in every3] == [3, 6] and seen[-1] == 9
    with pytest.raises(ValueError):
        sim.observe(print, every=0)
    # in run: the same steps, and the state each observer sees is the file's frame
    run_sim = Simulation(SCENE)
    got = {}
    run_sim.observe(lambda s: got.setdefault(s.step_index, s.positions("tracer")), every=3)
    run_sim.run(tmp_path / "obs.h5")
    assert sorted(got) == [3, 6, 9, 12]
    with open_trajectory(tmp_path / "obs.h5") as t:
        for k, n in enumerate(t.steps("tracer")):
            if n in got:
                assert np.array_equal(got[n], t.unwrapped("tracer")[k])
    with pytest.raises(RuntimeError, match="stepped already"):
        sim.run(tmp_path / "no.h5")


def test_interrupted_api_run_resumes_bit_identically(tmp_path):
    """An observer that sends SIGTERM stops run() with a checkpoint; Simulation.run(resume=True)
    finishes a file identical to an uninterrupted one."""
    ref, out = tmp_path / "ref.h5", tmp_path / "out.h5"
    Simulation(SCENE).run(ref)
    sim = Simulation(SCENE)
    sim.observe(lambda s: os.kill(os.getpid(), signal.SIGTERM) if s.step_index == 6 else None)
    res = sim.run(out)
    assert res.interrupted and res.step == 6 and os.path.exists(res.checkpoint)
    res2 = Simulation(SCENE).run(out, resume=True)
    assert res2.start_step == 6 and res2.step == 12
    import h5py

    with h5py.File(ref, "r") as a, h5py.File(out, "r") as b:
        names = []
        a["particles"].visititems(lambda n, o: names.append(n) if isinstance(o, h5py.Dataset) else None)
        assert len(names) > 6
        for n in names:
            assert np.array_equal(a["particles"][n][...], b["particles"][n][...]), n


def test_library_errors_name_arguments_not_flags(tmp_path):
    with pytest.raises(SceneError) as e:
        Simulation(SCENE).run(tmp_path / "none.h5", resume=True)
    assert e.value.key == "resume" and "--" not in str(e.value)
    Simulation(SCENE).run(tmp_path / "x.h5")
    with pytest.raises(SceneError) as e:
        Simulation(SCENE).run(tmp_path / "x.h5")
    assert e.value.key == "output.path" and "overwrite=True" in str(e.value) and "--" not in str(e.value)
    # the CLI says the same in its own words
    (tmp_path / "s.toml").write_text(_toml(SCENE))
    r = subprocess.run(
        [sys.executable, "-m", "squirmsim.cli", "run", "s.toml", "-o", "x.h5"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    assert r.returncode == 2 and "--overwrite" in r.stderr and "overwrite=True" not in r.stderr
    src = "\n".join(p.read_text() for p in (ROOT / "squirmsim").rglob("*.py") if p.name != "cli.py")
    assert not re.search(r"SceneError\(\s*\"--", src)


def test_threads_are_scoped():
    """Building and stepping a simulation leaves numba's process-wide thread count alone."""
    before = numba.get_num_threads()
    inside = []
    sim = Simulation({**SCENE, "solver": {"tolerance": 1e-3, "threads": 1}})
    assert numba.get_num_threads() == before and sim.model.threads == 1
    sim.observe(lambda s: inside.append(numba.get_num_threads()))
    sim.step(2)
    assert inside == [1, 1] and numba.get_num_threads() == before


def test_import_is_light_and_has_no_side_effects_beyond_omp_wait():
    code = (
        "import os, sys; os.environ.pop('OMP_WAIT_POLICY', None); os.environ['GOMP_SPINCOUNT'] = '7'; "
        "env = dict(os.environ); import squirmsim; "
        "assert 'numba' not in sys.modules and 'pyfftw' not in sys.modules, 'heavy import'; "
        "changed = {k for k in set(env) | set(os.environ) if env.get(k) != os.environ.get(k)}; "
        "assert changed == {'OMP_WAIT_POLICY'}, changed; assert os.environ['GOMP_SPINCOUNT'] == '7'; "
        "os.environ.pop('GOMP_SPINCOUNT'); import importlib; importlib.reload(squirmsim); "
        "assert os.environ['GOMP_SPINCOUNT'] == '3000'; print(squirmsim.__version__)"
    )
    r = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(ROOT)}
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == squirmsim.__version__


def test_one_integrator_registry_and_the_model_protocol():
    assert SCENE_INTEGRATORS == ("auto", *INTEGRATORS)
    sim = Simulation(SCENE)
    assert isinstance(sim.model, SteppableModel)
    assert all(isinstance(f, Stepper) for f in INTEGRATORS.values())


def test_docs_api_example_runs(tmp_path, monkeypatch, capsys):
    """The sweep in docs/api.md, executed as written (it asserts its own result); it
    prints plain numbers (NumPy 2 shows a NumPy scalar in a list as np.float64(...))."""
    text = (ROOT / "docs" / "api.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    example = next(b for b in blocks if "speed[force]" in b)
    monkeypatch.chdir(tmp_path)
    ns: dict = {}
    exec(compile(example, "docs/api.md", "exec"), ns)
    assert sorted(ns["speed"]) == [0.5, 1.0, 2.0] and ns["speed"][1.0] > 0
    assert all((tmp_path / f"settle_{f}.h5").is_file() for f in (0.5, 1.0, 2.0))
    printed = capsys.readouterr().out
    assert "lowest bead at steps 10, 20: [" in printed and "np." not in printed, printed


def test_one_version_source_and_typed_marker():
    import tomli

    py = tomli.loads((ROOT / "pyproject.toml").read_text())
    assert "version" not in py["project"] and "version" in py["project"]["dynamic"]
    assert py["tool"]["setuptools"]["dynamic"]["version"] == {"attr": "squirmsim.__version__"}
    assert (ROOT / "squirmsim" / "py.typed").is_file()
    assert "py.typed" in py["tool"]["setuptools"]["package-data"]["squirmsim"]
    assert re.search(rf"^## .*{re.escape(squirmsim.__version__)}", (ROOT / "CHANGELOG.md").read_text(), re.M)


def test_step_stops_cleanly_on_an_overlap():
    """RunError names the pair and the step; the state stays at the last good step
    (two tracers kicked 2 a rms per step against a negligible barrier, as in test_brownian)."""
    from squirmsim import RunError

    sim = Simulation(
        {
            "domain": {"box": 8.0, "grid": 18},
            "fluid": {"viscosity": 1.0},
            "thermal": {"kT": 1e9},
            "species": [
                {"name": "tracer", "radius": 1.0, "count": 2, "positions": [[2.0, 2.0, 2.0], [4.04, 2.0, 2.0]]}
            ],
            "steric": {"strength": 1e-6, "overlap_stop": 0.99},
            "time": {"dt": 1e-3, "steps": 200, "seed": 4},
            "output": {"path": "ov.h5"},
        }
    )
    seen = []
    sim.observe(lambda s: seen.append((s.step_index, s.positions())))
    with pytest.raises(RunError) as e:
        sim.step(200)
    assert "tracer[0]" in str(e.value) and "tracer[1]" in str(e.value) and "are kept" not in str(e.value)
    assert e.value.step == sim.step_index == len(seen)
    if seen:
        assert np.array_equal(seen[-1][1], sim.positions())
