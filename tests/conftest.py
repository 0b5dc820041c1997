"""Shared factories of the test suite: the small squirmer-and-tracer scene most run and
resume tests use, writing it, comparing two output files bit for bit, and launching the
CLI as a separate process. Test modules import them (``from .conftest import ...``);
fixtures that build on them stay with the tests that need them.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import h5py
import numpy as np

from squirmsim.io.h5md import is_open_for_write

REPO = Path(__file__).resolve().parents[1]

# ----------------------------------------------------------------------------- scenes

# Time-dependent gait with random beat phases: a resumed `squirmsim resume` re-parses the
# stored scene, so the phases must regenerate from the seed exactly.
GAIT = "{ period = 1.0, U = { mean = 1.0, sin = [0.5], cos = [0.0] }, B2 = { mean = 1.0, sin = [0.0], cos = [0.5] } }"


def scene_text(
    *,
    kT=0.0,
    steps=40,
    every=5,
    checkpoint_every=7,
    fields_every=10,
    integrator="auto",
    gait='"steady"',
    beta=1.0,
    count=4,
    seed=3,
    path="run.h5",
    squirmer_extra="",
):
    """A 12³ box (24³ grid, loose tolerance) of `count` rigid squirmers and 6 tracers: the
    scene of most run, resume, CLI and sweep tests. A keyword given as None leaves its key
    (or, for kT, the [thermal] section; for gait, its phase too) to the scene's default."""

    def line(key, value):
        return "" if value is None else f"{key} = {value}\n"

    thermal = "" if kT is None else f"[thermal]\nkT = {kT!r}\n\n"
    motion = "" if gait is None else f'gait = {gait}\nphase = "random"\n'
    fields = "" if fields_every is None else f"fields_every = {fields_every}\nfields_stride = 2\n"
    return f"""\
[domain]
box = 12.0
grid = 24

[fluid]
viscosity = 1.0

{thermal}[[species]]
name = "squirmer"
radius = 1.0
count = {count}
{squirmer_extra}swim_speed = 1.0
beta = {beta!r}
rigid = true
{motion}
[[species]]
name = "tracer"
radius = 0.8
count = 6
rigid = false

[time]
dt = 0.05
steps = {steps}
{line("seed", seed)}{line("integrator", None if integrator is None else f'"{integrator}"')}
[output]
path = "{path}"
every = {every}
checkpoint_every = {checkpoint_every}
{fields}
[solver]
tolerance = 1e-2
"""


def write_scene(folder: Path, text: str) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    p = folder / "scene.toml"
    p.write_text(text)
    return p


# ----------------------------------------------------------------------------- comparison


def contents(path) -> dict:
    """Every dataset (hard links included, by each of their paths) and every attribute."""
    out = {}
    with h5py.File(path, "r") as f:

        def walk(g, prefix):
            for k, v in sorted(g.attrs.items()):
                out[f"{prefix}@{k}"] = np.asarray(v)
            for key, obj in g.items():
                name = f"{prefix}/{key}"
                if isinstance(obj, h5py.Group):
                    walk(obj, name)
                else:
                    out[name] = np.asarray(obj[()])
                    for k, v in sorted(obj.attrs.items()):
                        out[f"{name}@{k}"] = np.asarray(v)

        walk(f, "")
    return out


def assert_same_file(got, want):
    a, b = contents(got), contents(want)
    assert sorted(a) == sorted(b), set(a) ^ set(b)
    assert any(k.startswith("/particles/") for k in a) and any(k.startswith("/parameters") for k in a)
    bad = [k for k in a if a[k].dtype != b[k].dtype or a[k].shape != b[k].shape or a[k].tobytes() != b[k].tobytes()]
    assert not bad, f"differ: {bad[:8]}"


def assert_clean_finish(path):
    """Closed cleanly (plain h5py opens it) and nothing of the run is left beside it."""
    path = Path(path)
    assert not is_open_for_write(path)
    h5py.File(path, "r").close()
    left = sorted(p.name for p in path.parent.iterdir() if p.name.startswith(path.name) and p != path)
    assert left == [], left


# ----------------------------------------------------------------------------- processes


def cli(*args):
    return [sys.executable, "-m", "squirmsim.cli", *map(str, args)]


def env():
    return dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]))
