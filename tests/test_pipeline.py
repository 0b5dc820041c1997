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
    D_ref = 1.0 * (1 - 2.837297 * x + 4 * x ** 3)  # D0 = kT/(6 pi eta a) = 1, periodic correction
    assert msd["d_eff_se"] < 0.1 * D_ref
    assert abs(msd["d_eff"] - D_ref) < 4 * msd["d_eff_se"], (msd["d_eff"], msd["d_eff_se"], D_ref)
    assert math.isfinite(msd["tau"])
