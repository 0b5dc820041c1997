"""End to end: `squirmsim run` writes a trajectory that `squirmsim analyze` turns into the right answer.

Brownian tracers alone (kT from match_diffusivity): the MSD fit must give the periodic-box
Stokes–Einstein D = kT mu (model.md §2, §5). 24 tracers x 3 directions x 300 steps;
the analysis's block standard error is ~5 % of D, so a 20 % error in the drift, the noise
amplitude or the unwrapping is caught at > 4 standard errors.
"""

import json
import math

from click.testing import CliRunner

from squirmsim.analysis.cli import analyze
from squirmsim.run import run
from squirmsim.scene import parse_scene

SCENE = """
[domain]
box = 12.0
[fluid]
viscosity = 1.0
[thermal]
match_diffusivity = { species = "tracer", D0 = 1.0 }
[[species]]
name = "tracer"
radius = 1.0
count = 24
rigid = false
[steric]
enabled = true
[time]
dt = 0.002
steps = 300
seed = 11
[output]
path = "x.h5"
every = 2
[solver]
tolerance = 1e-3
"""


def test_run_then_analyze_gives_stokes_einstein(tmp_path):
    sc = parse_scene(SCENE)
    traj = tmp_path / "brownian.h5"
    res = run(sc, path=traj)
    assert res.frames == 151
    out = tmp_path / "analysis"
    r = CliRunner().invoke(analyze, ["msd", str(traj), "-o", str(out), "--no-figures"])
    assert r.exit_code == 0, r.output
    msd = json.loads((out / "summary.json").read_text())["msd"]
    L, a = 12.0, 1.0
    x = a / L
    D_ref = 1.0 * (1 - 2.837297 * x + 4 * x**3)  # D0 = kT/(6 pi eta a) = 1, periodic correction
    assert msd["d_eff_se"] < 0.1 * D_ref
    assert abs(msd["d_eff"] - D_ref) < 4 * msd["d_eff_se"], (msd["d_eff"], msd["d_eff_se"], D_ref)
    assert math.isfinite(msd["tau"])


def test_squirmer_run_writes_orientations_fields_and_xdmf(tmp_path):
    import h5py
    import numpy as np

    from squirmsim.io.xdmf import check_xdmf

    txt = """
[domain]
box = 12.0
[fluid]
viscosity = 1.0
[[species]]
name = "sq"
radius = 1.5
count = 3
swim_speed = 1.0
beta = -1.0
[[species]]
name = "tracer"
radius = 0.75
count = 5
rigid = false
[time]
dt = 0.01
steps = 4
[output]
path = "x.h5"
every = 1
fields_every = 2
fields_stride = 2
[solver]
tolerance = 1e-3
"""
    sc = parse_scene(txt)
    traj = tmp_path / "sq.h5"
    run(sc, path=traj)
    assert check_xdmf(tmp_path / "sq.xdmf") == []
    with h5py.File(traj, "r") as f:
        p = f["particles/sq/orientation/value"][()]
        assert p.shape == (5, 3, 3)
        assert np.allclose(np.linalg.norm(p, axis=2), 1.0, atol=1e-12)
        assert "orientation" not in f["particles/tracer"]
        u = f["fields/velocity/value"]
        assert u.shape[0] == 3 and u.shape[1] == 3
        assert u.shape[2] == (int(f["fields/velocity"].attrs["grid_shape"][0]) + 1) // 2
        assert np.all(np.isfinite(u[()])) and np.abs(u[()]).max() > 0.1  # squirmers stir at ~U
