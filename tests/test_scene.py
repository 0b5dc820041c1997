"""Scene layer: TOML schema, validation messages, resolution, placement, round trip."""

import copy
import math
import time
from pathlib import Path

import numpy as np
import pytest
import tomli_w

from squirmsim import placement
from squirmsim.scene import CHLAMYDOMONAS, load_scene, parse_scene, scene_to_toml
from squirmsim.scene_types import SceneError

CONFIGS = Path(__file__).resolve().parents[1] / "configs"

BASE = {
    "domain": {"box": 20.0},
    "fluid": {"viscosity": 1.0e-3},
    "species": [
        {"name": "tracer", "radius": 1.0, "count": 10, "rigid": False},
        {"name": "sw", "radius": 2.0, "count": 3, "swim_speed": 10.0, "beta": 0.5},
    ],
    "time": {"dt": 1.0e-3, "steps": 10},
}


def scene_of(doc=None, **kw):
    return parse_scene(tomli_w.dumps(BASE if doc is None else doc), **kw)


def brute_overlaps(x, r, box, factor=1.0):
    """Independent O(N^2) check: number of pairs closer than factor (a_i + a_j)."""
    d = x[:, None, :] - x[None, :, :]
    d -= box * np.round(d / box)
    dist = np.sqrt((d**2).sum(-1))
    np.fill_diagonal(dist, np.inf)
    return int((dist < factor * (r[:, None] + r[None, :])).sum() // 2)


# ---------------------------------------------------------------------------- error paths


def _set(path, value):
    """Mutation: set doc[path] (dotted, species by index) to value; None deletes."""

    def apply(doc):
        *head, last = path.split(".")
        node = doc
        for p in head:
            node = node[int(p)] if isinstance(node, list) else node.setdefault(p, {})
        if value is None:
            del node[last]
        else:
            node[last] = value

    return apply


ERRORS = [
    # (id, mutation, key, words in the problem)
    ("unknown-key", _set("species.0.radus", 1.0), "species.tracer.radus", "did you mean 'radius'"),
    ("unknown-table", _set("solvr", {"threads": 1}), "solvr", "did you mean 'solver'"),
    ("unknown-nested", _set("time.stpes", 3), "time.stpes", "steps"),
    ("bool-not-number", _set("species.0.radius", True), "species.tracer.radius", "not a boolean"),
    ("string-not-number", _set("domain.box", "big"), "domain.box", "must be a number"),
    ("float-not-integer", _set("time.steps", 1.5), "time.steps", "integer"),
    ("not-a-bool", _set("species.0.rigid", 1), "species.tracer.rigid", "true or false"),
    ("radius-zero", _set("species.0.radius", 0.0), "species.tracer.radius", "> 0"),
    ("box-negative", _set("domain.box", [20.0, -1.0, 20.0]), "domain.box[1]", "> 0"),
    ("box-length", _set("domain.box", [20.0, 20.0]), "domain.box", "[Lx, Ly, Lz]"),
    ("grid-zero", _set("domain.grid", 0), "domain.grid", ">= 1"),
    ("grid-bad", _set("domain.grid", "fine"), "domain.grid", '"auto"'),
    ("dt-zero", _set("time.dt", 0.0), "time.dt", "> 0"),
    ("steps-zero", _set("time.steps", 0), "time.steps", ">= 1"),
    ("viscosity-missing", _set("fluid.viscosity", None), "fluid.viscosity", "missing"),
    ("box-missing", _set("domain.box", None), "domain.box", "missing"),
    ("dt-missing", _set("time.dt", None), "time.dt", "missing"),
    ("name-missing", _set("species.1.name", None), "species[1].name", "missing"),
    ("name-bad", _set("species.1.name", "my sw"), "species[1].name", "letters"),
    ("name-duplicate", _set("species.1.name", "tracer"), "species[1].name", "duplicate"),
    ("no-species", _set("species", None), "species", "at least one"),
    ("count-and-fraction", _set("species.0.volume_fraction", 0.01), "species.tracer.count", "not both"),
    ("count-nor-fraction", _set("species.0.count", None), "species.tracer.count", "volume_fraction"),
    (
        "fraction-range",
        lambda d: (_set("species.0.count", None)(d), _set("species.0.volume_fraction", 1.5)(d)),
        "species.tracer.volume_fraction",
        "< 1",
    ),
    (
        "fraction-too-small",
        lambda d: (_set("species.0.count", None)(d), _set("species.0.volume_fraction", 1e-6)(d)),
        "species.tracer.volume_fraction",
        "less than one particle",
    ),
    ("steps-and-duration", _set("time.duration", 1.0), "time.steps", "not both"),
    ("steps-nor-duration", _set("time.steps", None), "time.steps", "exactly one"),
    (
        "duration-too-short",
        lambda d: (_set("time.steps", None)(d), _set("time.duration", 1e-4)(d)),
        "time.duration",
        "shorter than one time step",
    ),
    (
        "positions-row-shape",
        _set("species.0.positions", [[1.0, 2.0, 3.0], [1.0, 2.0]]),
        "species.tracer.positions[1]",
        "3 numbers",
    ),
    ("positions-not-rows", _set("species.0.positions", 5), "species.tracer.positions", '"random"'),
    (
        "positions-count",
        _set("species.0.positions", [[1.0, 1.0, 1.0], [5.0, 5.0, 5.0]]),
        "species.tracer.positions",
        "2 rows but count is 10",
    ),
    (
        "positions-overlap-periodic",
        lambda d: (
            _set("species.0.positions", [[0.5, 5.0, 5.0]])(d),
            _set("species.0.count", 1)(d),
            _set("species.1.count", 2)(d),
            _set("species.1.positions", [[10.0, 10.0, 10.0], [18.0, 5.0, 5.0]])(d),
        ),
        "species.tracer.positions",
        "tracer[0] and sw[1] overlap",
    ),
    ("positions-file-missing", _set("species.0.positions", "nowhere.npy"), "species.tracer.positions", "nowhere.npy"),
    ("positions-file-type", _set("species.0.positions", "pos.txt"), "species.tracer.positions", ".npy or .csv"),
    ("orientations-file-missing", _set("species.1.orientations", "ori.csv"), "species.sw.orientations", "ori.csv"),
    (
        "orientations-zero",
        _set("species.1.orientations", [[1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0]]),
        "species.sw.orientations",
        "row 1 is a zero vector",
    ),
    ("orientations-count", _set("species.1.orientations", [[1.0, 0.0, 0.0]]), "species.sw.orientations", "3 particles"),
    ("force-length", _set("species.0.force", [0.0, 1.0]), "species.tracer.force", "3 numbers"),
    ("swim-speed-negative", _set("species.1.swim_speed", -1.0), "species.sw.swim_speed", ">= 0"),
    (
        "integrator-unknown",
        _set("time.integrator", "euler-maruyma"),
        "time.integrator",
        "did you mean 'euler-maruyama'",
    ),
    ("gait-unknown", _set("species.1.gait", "chlamy"), "species.sw.gait", "did you mean 'chlamydomonas'"),
    ("gait-type", _set("species.1.gait", 3), "species.sw.gait", "must be"),
    ("gait-no-U", _set("species.1.gait", {"period": 0.02, "B2": {"mean": 1.0}}), "species.sw.gait.U", "missing"),
    (
        "gait-period",
        _set("species.1.gait", {"period": 0.0, "U": {"mean": 1.0}, "B2": {"mean": 1.0}}),
        "species.sw.gait.period",
        "> 0",
    ),
    (
        "gait-series-key",
        _set("species.1.gait", {"period": 1.0, "U": {"mean": 1.0, "sine": [1.0]}, "B2": {"mean": 1.0}}),
        "species.sw.gait.U.sine",
        "did you mean 'sin'",
    ),
    (
        "gait-coefficient-type",
        _set("species.1.gait", {"period": 1.0, "U": {"mean": 1.0, "sin": [1.0, "x"]}, "B2": {"mean": 1.0}}),
        "species.sw.gait.U.sin[1]",
        "number",
    ),
    (
        "gait-B2-mean-zero",
        _set("species.1.gait", {"period": 1.0, "U": {"mean": 1.0}, "B2": {"mean": 0.0}}),
        "species.sw.gait.B2.mean",
        "nonzero",
    ),
    ("phase-unknown", _set("species.1.phase", "half"), "species.sw.phase", "half-shifted"),
    (
        "match-unknown-species",
        _set("thermal.match_diffusivity", {"species": "tracr", "D0": 0.34}),
        "thermal.match_diffusivity.species",
        "did you mean 'tracer'",
    ),
    (
        "match-D0-missing",
        _set("thermal.match_diffusivity", {"species": "tracer"}),
        "thermal.match_diffusivity.D0",
        "missing",
    ),
    (
        "kT-and-match",
        _set("thermal", {"kT": 0.004, "match_diffusivity": {"species": "tracer", "D0": 0.34}}),
        "thermal.match_diffusivity",
        "not both",
    ),
    ("kT-negative", _set("thermal.kT", -1e-3), "thermal.kT", ">= 0"),
    ("tolerance-zero", _set("solver.tolerance", 0.0), "solver.tolerance", "> 0"),
    ("tolerance-large", _set("solver.tolerance", 0.2), "solver.tolerance", "<= 0.1"),
    ("fft-planning", _set("solver.fft_planning", "patient"), "solver.fft_planning", "estimate"),
    ("threads-negative", _set("solver.threads", -1), "solver.threads", ">= 0"),
    ("steric-range", _set("steric.range", 1.0), "steric.range", "> 1"),
    ("steric-strength", _set("steric.strength", "strong"), "steric.strength", '"auto"'),
    ("overlap-stop", _set("steric.overlap_stop", 1.2), "steric.overlap_stop", "< 1"),
    ("seed-negative", _set("time.seed", -1), "time.seed", ">= 0"),
    ("output-every", _set("output.every", 0), "output.every", ">= 1"),
    ("output-path", _set("output.path", ""), "output.path", "non-empty"),
    ("not-a-table", _set("time", 5), "time", "must be a table"),
    (
        "cannot-pack-jammed",
        lambda d: (
            _set("species.0.count", None)(d),
            _set("species.0.volume_fraction", 0.45)(d),
            _set("domain.box", 10.0)(d),
            _set("species.1.count", 1)(d),
        ),
        "species.tracer.volume_fraction",
        "cannot be packed",
    ),
    (
        "cannot-pack-refused",
        lambda d: (_set("species.0.count", 1200)(d), _set("domain.box", 10.0)(d)),
        "species.tracer.count",
        "above 0.55",
    ),
]


@pytest.mark.parametrize("mutate, key, words", [e[1:] for e in ERRORS], ids=[e[0] for e in ERRORS])
def test_error(mutate, key, words, tmp_path):
    doc = copy.deepcopy(BASE)
    mutate(doc)
    with pytest.raises(SceneError) as err:
        scene_of(doc, base_dir=tmp_path)
    assert err.value.key == key, str(err.value)
    assert str(err.value).startswith(key + ": ")
    assert words in err.value.problem, str(err.value)


def test_error_bad_toml_syntax():
    with pytest.raises(SceneError) as err:
        parse_scene("[domain]\nbox = 20.0\n[fluid]\nviscosity = = 1\n", source="bad.toml")
    assert err.value.key == "bad.toml"
    assert "line 4" in err.value.problem and "column" in err.value.problem


def test_error_scene_file_missing(tmp_path):
    with pytest.raises(SceneError) as err:
        load_scene(tmp_path / "nope.toml")
    assert err.value.key.endswith("nope.toml") and "not found" in err.value.problem


@pytest.mark.parametrize(
    "override, key, words",
    [
        ("time.steps", "overrides", "key.path=value"),  # the argument; the CLI says --set
        ("species.tracr.count=3", "species.tracr", "did you mean 'tracer'"),
        ("species.7.count=3", "species.7", "there are 2"),
        ("domain.box.x=3", "domain.box", "not a table"),
        ("time.stpes=3", "time.stpes", "did you mean 'steps'"),
        ("species.tracer.radius=-1", "species.tracer.radius", "> 0"),
    ],
)
def test_error_override(override, key, words):
    with pytest.raises(SceneError) as err:
        scene_of(overrides=[override])
    assert err.value.key == key and words in err.value.problem, str(err.value)


# ---------------------------------------------------------------------------- resolution


def test_defaults():
    s = scene_of(source="runs/my_scene.toml")
    assert s.domain.box == (20.0, 20.0, 20.0) and s.domain.grid is None
    assert s.thermal.kT == 0.0 and s.steric.strength is None and s.steric.range == 1.1
    assert s.output.path == "my_scene.h5" and s.output.every == 10 and s.solver.tolerance == 1e-4
    assert s.time.seed == 0 and s.time.integrator == "auto"
    assert scene_of().output.path == "squirmsim.h5"
    tracer, sw = s.species
    assert tracer.positions.shape == (10, 3) and tracer.orientations is None and tracer.phases is None
    assert sw.positions.shape == (3, 3) and np.allclose(np.linalg.norm(sw.orientations, axis=1), 1.0)
    assert np.all(sw.phases == 0.0)  # synchronous
    assert np.all((tracer.positions >= 0) & (tracer.positions < 20.0))


def test_volume_fraction_to_count():
    doc = copy.deepcopy(BASE)
    doc["domain"]["box"] = [115.0, 115.0, 57.5]
    del doc["species"][0]["count"]
    doc["species"][0]["volume_fraction"] = 0.0035
    s = scene_of(doc)
    assert s.species[0].count == round(0.0035 * 115 * 115 * 57.5 / (4 / 3 * math.pi)) == 635


def test_duration_to_steps():
    s = scene_of(overrides=["time.duration=0.25"])  # replaces the file's steps
    assert s.time.steps == 250
    s = scene_of(overrides=["time.duration=0.0104"])
    assert s.time.steps == 10  # round(duration / dt)


def test_grid_forms():
    assert scene_of(overrides=["domain.grid=32"]).domain.grid == (32, 32, 32)
    assert scene_of(overrides=["domain.grid=[16, 32, 64]"]).domain.grid == (16, 32, 64)


def test_match_diffusivity():
    s = scene_of(overrides=['thermal.match_diffusivity={ species = "tracer", D0 = 0.34 }'])
    assert s.thermal.kT == pytest.approx(6 * math.pi * 1e-3 * 1.0 * 0.34, rel=1e-15)
    assert (s.thermal.match_species, s.thermal.match_D0) == ("tracer", 0.34)


def test_overrides():
    s = scene_of(
        overrides=[
            "species.tracer.count=4",
            "species.1.radius=1.5",
            "output.path=x.h5",
            "time.integrator=euler",
            'species.sw.gait="chlamydomonas"',
        ]
    )
    assert s.species[0].count == 4 and s.species[1].radius == 1.5
    assert s.output.path == "x.h5" and s.time.integrator == "euler"
    assert s.species[1].gait == CHLAMYDOMONAS
    # one of an exclusive pair replaces the other
    assert scene_of(overrides=["species.tracer.volume_fraction=0.01"]).species[0].count == 19


def test_given_positions_wrapped_and_kept(tmp_path):
    doc = copy.deepcopy(BASE)
    doc["species"][1]["positions"] = [[-1.0, 0.0, 25.0], [5.0, 5.0, 5.0], [12.0, 12.0, 12.0]]
    s = scene_of(doc)
    assert np.array_equal(s.species[1].positions[0], [19.0, 0.0, 5.0])
    x = np.concatenate([sp.positions for sp in s.species])
    r = np.concatenate([np.full(sp.count, sp.radius) for sp in s.species])
    assert brute_overlaps(x, r, 20.0, factor=1.1) == 0  # random ones placed around them


def test_chlamydomonas_coefficients():
    g = CHLAMYDOMONAS
    assert g.period == 0.0189
    w = 2 * math.pi / g.period

    def series(f, t):
        return f.mean + sum(
            s * math.sin((k + 1) * w * t) + c * math.cos((k + 1) * w * t) for k, (s, c) in enumerate(zip(f.sin, f.cos))
        )

    for t in np.linspace(0.0, 2 * g.period, 13)[1:] + 1.234e-4:
        U = (
            49.54
            + 122.24 * math.sin(w * t)
            - 34.724 * math.cos(w * t)
            - 8.44 * math.sin(2 * w * t)
            - 12.76 * math.cos(2 * w * t)
        )
        B2 = (
            4.5347
            + 91.4529 * math.sin(w * t + 0.1666)
            + 64.0530 * math.cos(w * t + 1.7373)
            - 92.6420 * math.sin(2 * w * t + 2.0054)
            - 84.7192 * math.cos(2 * w * t + 3.5761)
            - 5.9849 * math.sin(3 * w * t - 1.7125)
            - 10.4545 * math.cos(3 * w * t - 0.9154)
        )
        assert abs(series(g.U, t) - U) < 1e-12
        assert abs(series(g.B2, t) - B2) < 1e-12


def test_phases():
    rng = placement.rng_for(0, placement.PHASES)
    assert np.array_equal(placement.random_phases(5, rng, "half-shifted"), [0, np.pi, 0, np.pi, 0])
    p = scene_of(overrides=["species.sw.phase=random"]).species[1].phases
    assert p.shape == (3,) and np.all((p >= 0) & (p < 2 * np.pi)) and len(set(p)) == 3


# ---------------------------------------------------------------------------- round trip


def test_round_trip(tmp_path):
    np.save(tmp_path / "sw.npy", np.array([[1.0, 1.0, 1.0], [10.0, 3.0, 7.0], [-4.0, 15.0, 15.0]]))
    (tmp_path / "ori.csv").write_text("px,py,pz\n1,0,0\n0,2,0\n0.3,0.4,0.5\n")
    doc = copy.deepcopy(BASE)
    doc["domain"] = {"box": [20.0, 20.0, 30.0], "grid": 48}
    doc["thermal"] = {"match_diffusivity": {"species": "tracer", "D0": 0.34}}
    del doc["species"][0]["count"]
    doc["species"][0].update(volume_fraction=0.01, force=[0.0, 0.0, -0.1])
    doc["species"][1].update(
        positions="sw.npy",
        orientations="ori.csv",
        phase="random",
        gait={"period": 0.02, "U": {"mean": 2, "sin": [1.0]}, "B2": {"mean": 1.0, "cos": [0.5, 0.25]}},
    )
    doc["species"].append(
        {
            "name": "sw2",
            "radius": 1.5,
            "count": 4,
            "swim_speed": 5.0,
            "gait": "chlamydomonas",
            "phase": "half-shifted",
            "positions": [[15.0, 15.0, 2.0], [15.0, 2.0, 15.0], [2.0, 15.0, 15.0], [8.0, 8.0, 25.0]],
        }
    )
    doc["time"] = {"dt": 2e-3, "duration": 0.5, "seed": 7, "integrator": "midpoint"}
    doc["steric"] = {"strength": 3.5}
    (tmp_path / "rt.toml").write_text(tomli_w.dumps(doc))
    s = load_scene(tmp_path / "rt.toml")
    text = scene_to_toml(s)
    s2 = parse_scene(text)
    assert s2 == s
    assert scene_to_toml(s2) == text
    assert s2.time.steps == 250 and s2.output.path == "rt.h5" and s2.steric.strength == 3.5
    assert "sw.npy" not in text and "ori.csv" not in text  # inlined
    assert s2.species[1].orientations_source == "inline"
    # quickstart and sedimentation too
    for name in ("quickstart.toml", "sedimentation.toml"):
        s = load_scene(CONFIGS / name)
        assert parse_scene(scene_to_toml(s)) == s


def test_equality_sees_arrays():
    a, b = scene_of(), scene_of()
    assert a == b
    b.species[0].positions = b.species[0].positions + 1e-9
    assert a != b


# ---------------------------------------------------------------------------- placement


def test_reproducible_from_seed():
    a, b = scene_of(), scene_of()
    c = scene_of(overrides=["time.seed=1"])
    for sa, sb, sc in zip(a.species, b.species, c.species):
        assert np.array_equal(sa.positions, sb.positions)
        assert not np.array_equal(sa.positions, sc.positions)
    assert np.array_equal(a.species[1].orientations, b.species[1].orientations)
    assert not np.array_equal(a.species[1].orientations, c.species[1].orientations)
    # orientations come from a per-species stream: more tracers do not change them
    d = scene_of(overrides=["species.tracer.count=11"])
    assert np.array_equal(a.species[1].orientations, d.species[1].orientations)


def test_place_phi30_monodisperse():
    L, a = 20.0, 1.0
    n = round(0.30 * L**3 / (4 / 3 * math.pi * a**3))
    r = np.full(n, a)
    t = time.perf_counter()
    x = placement.random_positions(L, r, placement.rng_for(3, placement.POSITIONS))
    elapsed = time.perf_counter() - t
    print(f"phi = 30 %, N = {n}: placed in {elapsed:.2f} s")
    assert x.shape == (n, 3) and np.all((x >= 0) & (x < L))
    assert brute_overlaps(x, r, L) == 0
    assert elapsed < 10


def test_place_paper_mixture():
    r = np.r_[np.full(1255, 1.0), np.full(451, 5.0)]
    t = time.perf_counter()
    x = placement.random_positions(115.0, r, placement.rng_for(0, placement.POSITIONS))
    elapsed = time.perf_counter() - t
    print(f"1255 + 451 spheres in 115^3: placed in {elapsed:.2f} s")
    assert brute_overlaps(x, r, 115.0, factor=1.1) == 0  # the gap held at this density
    assert elapsed < 5


def test_place_around_fixed():
    fixed = np.array([[0.5, 0.5, 0.5], [5.0, 5.0, 5.0]])
    x = placement.random_positions(
        10.0, np.ones(40), placement.rng_for(0, 1), fixed_positions=fixed, fixed_radii=[2.0, 2.0]
    )
    allx = np.vstack([fixed, x])
    assert brute_overlaps(allx, np.r_[2.0, 2.0, np.ones(40)], 10.0) == 0


def test_find_overlap_matches_brute_force():
    rng = np.random.default_rng(1)
    x = rng.random((300, 3)) * 12.0
    r = rng.choice([0.3, 0.6], 300)
    hit = placement.find_overlap(x, r, 12.0)
    assert (hit is None) == (brute_overlaps(x, r, 12.0) == 0)
    x = rng.random((50, 3)) * 30.0
    assert (placement.find_overlap(x, np.full(50, 0.5), 30.0) is None) == (
        brute_overlaps(x, np.full(50, 0.5), 30.0) == 0
    )


def test_random_orientations_uniform():
    p = placement.random_orientations(20000, placement.rng_for(0, placement.ORIENTATIONS))
    assert np.allclose(np.linalg.norm(p, axis=1), 1.0)
    assert np.all(np.abs(p.mean(axis=0)) < 0.03)  # ~ 4 sigma for a uniform sphere
    assert np.allclose(np.cov(p.T), np.eye(3) / 3, atol=0.01)


@pytest.mark.parametrize("name", ["quickstart.toml", "sedimentation.toml"])
def test_shipped_configs(name):
    s = load_scene(CONFIGS / name)
    for sp in s.species:  # settling per step stays below 0.05 radii
        speed = np.linalg.norm(sp.force) / (6 * math.pi * s.viscosity * sp.radius)
        assert speed * s.time.dt <= 0.05 * sp.radius
    assert s.output.path == Path(name).with_suffix(".h5").name
