"""Resources and absurd steps as bad input (issue 13, item 9), scene notes and units (item 5).

A scene whose buffers cannot fit is refused before anything is allocated (the refusal
runs in about the time of reading the scene, so nothing of 34 TiB was asked for); a time
step that moves a particle further than its radius is refused with the largest dt that
would not; a seed outside the 64-bit Philox key is refused. One line, exit 2, no file.
"""

from __future__ import annotations

import math
import re
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from squirmsim import cli as cli_module
from squirmsim import preflight
from squirmsim.scene import parse_scene

BASE = """\
[domain]
box = {box}
grid = "auto"

[fluid]
viscosity = 1.0e-3

[thermal]
kT = {kT}

[[species]]
name = "sphere"
radius = {a}
count = {n}
force = [0.0, 0.0, {F}]
rigid = {rigid}

[time]
dt = {dt}
steps = 10
seed = {seed}

[output]
path = "{out}"
checkpoint_every = 0
"""


def _scene(tmp_path, **kw):
    v = dict(box=20.0, kT=0.0, a=1.0, n=4, F=-1.0, rigid="true", dt=2.5e-4, seed=0, out=str(tmp_path / "out.h5"))
    v.update(kw)
    p = tmp_path / "scene.toml"
    p.write_text(BASE.format(**v))
    return p


def _invoke(*args):
    return CliRunner().invoke(cli_module.main, [str(a) for a in args])


@pytest.mark.parametrize("cmd", ["validate", "run"])
def test_scene_too_big_for_memory_is_refused_before_allocating(tmp_path, cmd):
    p = _scene(tmp_path, box=115.0, a=0.01, F=-1e-6, rigid="false")
    t0 = time.perf_counter()
    r = _invoke(cmd, p)
    assert time.perf_counter() - t0 < 30
    assert r.exit_code == 2, r.output
    line = r.stderr.strip()
    assert r.stderr.count("\n") == 1 and line.startswith("squirmsim: error: solver.tolerance: ")
    assert "TiB of memory" in line and "available" in line and "Traceback" not in r.output
    assert not (tmp_path / "out.h5").exists()


def test_memory_estimate_matches_the_model():
    """The preflight sum is the model's own memory_bytes (same buffers, before allocating)."""
    from squirmsim.model import Model

    sc = parse_scene(BASE.format(box=20.0, kT=0.01, a=1.0, n=4, F=-1.0, rigid="true", dt=2.5e-4, seed=0, out="x.h5"))
    m = Model(sc)
    assert preflight.buffer_bytes(sc, m.grid) == m.memory_bytes()


def test_absurd_dt_with_settling_spheres_is_refused_with_the_largest_dt(tmp_path):
    p = _scene(tmp_path, dt=1e10)
    r = _invoke("run", p)
    assert r.exit_code == 2 and not (tmp_path / "out.h5").exists()
    line = r.stderr.strip()
    assert line.startswith("squirmsim: error: time.dt: ") and "further than its own radius" in line
    # own settling speed 1/(6 pi eta a) = 53.05, plus the other spheres' (the flow they drag)
    v = 2 / (6 * math.pi * 1e-3)
    dt_max = float(line.rsplit("would not is ", 1)[1].split()[0])
    assert dt_max == pytest.approx(1.0 / v, rel=1e-2)
    # the largest dt passes, twice it does not
    assert preflight.largest_dt(parse_scene(p.read_text()))[0] == pytest.approx(1 / v)
    assert _invoke("validate", p, "--no-timing", "--set", f"time.dt={0.99 / v}").exit_code == 0
    assert _invoke("validate", p, "--no-timing", "--set", f"time.dt={2.0 / v}").exit_code == 2


def test_brownian_step_larger_than_the_radius_is_refused(tmp_path):
    # kT = 1 pN um, a = 1, eta = 1e-3: D = 53.05; a^2 / (6 D) = 3.1e-3
    p = _scene(tmp_path, kT=1.0, F=0.0, n=1, dt=0.01)
    r = _invoke("validate", p, "--no-timing")
    assert r.exit_code == 2 and "rms step" in r.stderr
    D = 1.0 / (6 * math.pi * 1e-3)
    assert float(r.stderr.rsplit("would not is ", 1)[1].split()[0]) == pytest.approx(1 / (6 * D), rel=1e-2)


def test_seed_outside_the_philox_key_is_refused(tmp_path):
    p = _scene(tmp_path)
    for seed in (2**64, 2**70):
        r = _invoke("validate", p, "--no-timing", "--set", f"time.seed={seed}")
        assert r.exit_code == 2 and r.stderr.startswith("squirmsim: error: time.seed: must be below 2^64")
    assert _invoke("validate", p, "--no-timing", "--set", f"time.seed={2**64 - 1}").exit_code == 0


def test_position_outside_the_box_is_wrapped_with_a_note(tmp_path):
    text = BASE.format(
        box=40.0, kT=0.0, a=1.0, n=2, F=-1.0, rigid="true", dt=2.5e-4, seed=0, out=str(tmp_path / "o.h5")
    ).replace("count = 2", "positions = [[45.0, 1.0, 2.0], [10.0, 10.0, 10.0]]")
    sc = parse_scene(text)
    np.testing.assert_allclose(sc.species[0].positions[0], [5.0, 1.0, 2.0])
    assert len(sc.notes) == 1 and "species.sphere.positions: 1 row outside the box" in sc.notes[0]
    assert "(45, 1, 2) -> (5, 1, 2)" in sc.notes[0]
    p = tmp_path / "s.toml"
    p.write_text(text)
    r = _invoke("validate", p, "--no-timing")
    assert r.exit_code == 0 and "squirmsim: note: species.sphere.positions: 1 row outside" in r.stderr
    inside = parse_scene(text.replace("45.0", "5.0"))
    assert inside.notes == []


def test_units_are_parsed_printed_and_stored(tmp_path):
    text = BASE.format(box=20.0, kT=0.0, a=1.0, n=4, F=-1.0, rigid="true", dt=2.5e-4, seed=0, out="o.h5")
    from squirmsim.scene import scene_to_toml

    sc = parse_scene(text + '\n[units]\nlength = "µm"\ntime = "s"\n')
    assert (sc.units.length, sc.units.time) == ("µm", "s")
    again = parse_scene(scene_to_toml(sc))
    assert again.units == sc.units
    assert parse_scene(text).units.stated is False
    p = tmp_path / "u.toml"
    p.write_text(text + '\n[units]\nlength = "µm"\ntime = "s"\n')
    r = _invoke("validate", p, "--no-timing")
    assert r.exit_code == 0 and "relaxes at" in r.stdout and "/s: dt*rate" in r.stdout
    p.write_text(text)
    r = _invoke("validate", p, "--no-timing")
    assert "per time unit: dt*rate" in r.stdout and "/time" not in r.stdout
    p.write_text(text + "\n[units]\nlength = 3\n")
    r = _invoke("validate", p, "--no-timing")
    assert r.exit_code == 2 and "units.length" in r.stderr


def _size(text: str) -> float:
    num, unit = text.split("(~", 1)[1].split(")", 1)[0].split()
    return float(num) * {"B": 1, "KiB": 1024, "MiB": 1024**2, "GiB": 1024**3}[unit]


@pytest.mark.parametrize(
    "steps, every, extra",
    [
        (10, 3, ""),  # off-cadence last frame
        (40, 1, '\n[[species]]\nname = "tracer"\nradius = 0.5\ncount = 30\nrigid = false\n'),  # two species
    ],
)
def test_validate_output_size_within_20_percent_of_the_file(tmp_path, steps, every, extra):
    text = BASE.format(
        box=20.0, kT=0.0, a=1.0, n=4, F=-1.0, rigid="true", dt=2.5e-4, seed=0, out=str(tmp_path / "out.h5")
    )
    text = text.replace("steps = 10", f"steps = {steps}").replace(
        "checkpoint_every = 0", f"checkpoint_every = 0\nevery = {every}"
    )
    text += "\n[solver]\ntolerance = 1e-2\n" + extra
    p = tmp_path / "s.toml"
    p.write_text(text)
    r = _invoke("validate", p, "--no-timing")
    assert r.exit_code == 0, r.output
    line = next(x for x in r.stdout.splitlines() if x.startswith("output"))
    r = _invoke("run", p)
    assert r.exit_code == 0, r.output
    real = (tmp_path / "out.h5").stat().st_size
    assert abs(_size(line) / real - 1) < 0.2, (line, real)
    frames = steps // every + 1 + (steps % every > 0)
    assert f"{frames} frames" in line


def test_every_command_shares_the_error_format(tmp_path):
    """click's own errors (unknown command, bad option value) print like squirmsim's."""
    for args in (["nonsense"], ["validate"], ["run", "x.toml", "--bogus"], ["analyze", "msd", "--blocks", "0", "x.h5"]):
        r = _invoke(*args)
        assert r.exit_code == 2, (args, r.output)
        assert r.stderr.startswith("squirmsim: error: ") and r.stderr.count("\n") == 1, (args, r.stderr)
        assert "Usage:" not in r.output
    r = _invoke("--help")
    assert r.exit_code == 0 and "Usage:" in r.stdout


def test_validate_cost_and_memory_follow_a_run():
    """Issue 20 (8): validate's cost per step and memory are what a run's steps take.

    The old cost was one timed second step, which still carries one-time work (2-3x a
    run's step on the paper scenes' fast method); the memory was the grid buffers alone
    (16 MiB of a 260 MiB process for the quick start). Here the quick-start scene (the
    fast method), short: validate's median step against the median of 20 steps of a
    second simulation after the same warm-up, within 1.5x either way (medians of ~35 ms
    steps, as load on the 2 shared cores moves both; up to 3 pairs if a burst of load
    spoils one); the memory estimate (the process before the model + its buffers)
    against the resident memory after stepping, within 1.5x.
    """
    from squirmsim import report
    from squirmsim.simulation import Simulation

    quick = Path(__file__).resolve().parents[1] / "configs" / "quickstart.toml"
    sets = ["time.steps=40", 'output.path="unused.h5"']
    base = report.rss_bytes()
    sim = Simulation(quick, overrides=sets)
    estimate = base + sim.model.memory_bytes()
    _, predicted, n = report.step_cost(sim)
    assert n == report.TIMED_STEPS
    resident = report.rss_bytes()
    assert estimate / 1.5 < resident < 1.5 * estimate, f"estimate {estimate}, resident after steps {resident}"

    def run_steps():
        other = Simulation(quick, overrides=sets)
        times = []
        with other.threads():
            other.step(report.WARMUP_STEPS)
            for _ in range(20):
                t0 = time.perf_counter()
                other.step()
                times.append(time.perf_counter() - t0)
        return float(np.median(times))

    tries = []
    for _ in range(3):  # a burst of load on the shared cores can spoil one pair: up to 3 pairs
        measured = run_steps()
        tries.append((predicted, measured))
        if 1 / 1.5 < predicted / measured < 1.5:
            break
        _, predicted, _ = report.step_cost(Simulation(quick, overrides=sets))
    assert 1 / 1.5 < predicted / measured < 1.5, f"(validate's median step, a run's median step): {tries}"


def test_validate_states_the_fast_methods_own_grid_criterion(tmp_path):
    """Issue 20 (10): on the fast method validate's 'needs h <=' is the fast grid's, which
    its h meets (it printed the full model's 0.6073 beside h = 1.597)."""
    quick = Path(__file__).resolve().parents[1] / "configs" / "quickstart.toml"
    r = _invoke("validate", quick, "--no-timing")
    assert r.exit_code == 0, r.output
    h = float(re.search(r"h = ([\d.]+)", r.stdout).group(1))
    need = re.search(r"tolerance .*\((fast method, set by squirmer: )needs h <= ([\d.]+)", r.stdout)
    assert need and h <= float(need.group(2)), r.stdout
    r = _invoke("validate", quick, "--no-timing", "--set", 'solver.method="fcm"')
    need = re.search(r"tolerance +[\d.e-]+ \(needs h <= ([\d.]+)", r.stdout)
    h = float(re.search(r"h = ([\d.]+)", r.stdout).group(1))
    assert need and h <= float(need.group(1)), r.stdout


def test_fast_method_memory_is_its_own_grids():
    """Issue 20 (8): the preflight sum for `solver.method = "fast"` is for the fast grid (the
    large species' alone), not the full model's: within 25 % of the engine's own
    memory_bytes, and a scene of tiny tracers, whose full-model grid no machine holds,
    is not refused for it."""
    from squirmsim.model import Model
    from squirmsim.scene import load_scene

    quick = Path(__file__).resolve().parents[1] / "configs" / "quickstart.toml"
    sc = load_scene(quick)
    need, grid = preflight.memory_needed(sc)
    m = Model(sc)
    assert grid == m.engine.grid
    assert 1 / 1.25 < need / m.memory_bytes() < 1.25, (need, m.memory_bytes())
    tiny = load_scene(quick, ["species.tracer.radius=0.02"])
    assert preflight.buffer_bytes(tiny, preflight.memory_needed(tiny, None)[1]) < 2**30
    full = load_scene(quick, ["species.tracer.radius=0.02", 'solver.method="fcm"'])
    with pytest.raises(Exception, match="of memory"):
        preflight.check_memory(full)
    preflight.check_memory(tiny)  # the fast grid fits
