"""Scene files: TOML -> `Scene` (validate, fill defaults, apply --set overrides) and back.

The schema is the one in docs/architecture.md. Every problem is a `SceneError` whose
key is the dotted path of the offending value (``species.tracer.radius``; a species
whose name is not known yet is ``species[1]``), so the CLI can print one line.

After parsing, a Scene is complete: counts, steps, kT and the output path are resolved,
and every species carries (N, 3) positions, unit orientations if it swims, and beat
phases, random ones drawn from the scene seed (see `squirmsim.placement`).

Details architecture.md leaves open, settled here:
- count >= 1; volume_fraction in (0, 1) and must round to >= 1 particle; with given
  positions, count/volume_fraction may be omitted, and if given must match the rows.
- Given positions outside [0, L) are wrapped into it, and the scene says so (`Scene.notes`,
  printed by the CLI); pairs closer than a_i + a_j (minimum image) are errors. Random ones
  keep >= gap (a_i + a_j) with gap = steric.range (1.1 when the barrier is off), falling
  back to a_i + a_j when that jams.
- Orientations of passive species (swim_speed = 0) are checked and then dropped.
- A --set of one key of an exclusive pair (count/volume_fraction, steps/duration,
  kT/match_diffusivity) removes the other one from the file; setting both is an error.
  Species addressed by name first, then by index.
- time.steps >= 1; 0 <= time.seed < 2^64 (the Philox key; larger seeds are refused, not
  folded); output.checkpoint_every = 0 means no checkpoints;
- [units] length/time are names only (labels and printouts), default none; "all" is not
  a species name (the trajectory's all-particles group);
  steric.overlap_stop in (0, 1); a custom gait needs U and B2 tables, U.mean > 0 and
  B2.mean != 0 when beta != 0; phases are radians, particle k beats at w t + phase_k.
- scene_to_toml writes match_diffusivity (not kT) when kT came from it, with kT as a
  comment, so that the parsed-back Thermal is identical.
"""

from __future__ import annotations

import difflib
import math
import re
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import tomli_w

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

from . import placement
from .integrate import integrator_names
from .scene_types import (
    Domain,
    FourierSeries,
    Gait,
    Output,
    Scene,
    SceneError,
    Solver,
    Species,
    Steric,
    Thermal,
    Time,
    Units,
)

__all__ = ["load_scene", "parse_scene", "scene_to_toml", "CHLAMYDOMONAS", "SceneError"]

# ---------------------------------------------------------------------------- schema

_KEYS = {
    "": ("domain", "fluid", "thermal", "species", "steric", "time", "output", "solver", "units"),
    "units": ("length", "time"),
    "domain": ("box", "grid", "walls"),
    "fluid": ("viscosity",),
    "thermal": ("kT", "match_diffusivity"),
    "match_diffusivity": ("species", "D0"),
    "species": (
        "name",
        "radius",
        "count",
        "volume_fraction",
        "positions",
        "force",
        "rigid",
        "swim_speed",
        "beta",
        "orientations",
        "flow",
        "gait",
        "phase",
    ),
    "gait": ("period", "U", "B2"),
    "series": ("mean", "sin", "cos"),
    "steric": ("enabled", "strength", "range", "overlap_stop", "scaling"),
    "time": ("dt", "steps", "duration", "seed", "integrator"),
    "output": ("path", "every", "fields_every", "fields_stride", "checkpoint_every"),
    "solver": (
        "tolerance",
        "threads",
        "cg_max_iterations",
        "fft_planning",
        "two_grid",
        "precision",
        "method",
        "fast_width",
    ),
}
INTEGRATORS = integrator_names()  # "auto" and the steppers registered in squirmsim.integrate
FFT_PLANNING = ("estimate", "measure")
TWO_GRID = ("auto", "off")
PRECISION = ("double", "single")
METHODS = ("fcm", "fast")  # fast: grid set by the large particles (fcm/fast.py)
WALLS = ("periodic", "stress-free")  # stress-free: a film between free-slip planes (fcm/walls.py)
GAITS = ("steady", "chlamydomonas")
_NAME = re.compile(r"[A-Za-z0-9_-]+")
# A --set of one key of these pairs replaces the other one given in the file.
_EXCLUSIVE = {
    "count": "volume_fraction",
    "volume_fraction": "count",
    "steps": "duration",
    "duration": "steps",
    "kT": "match_diffusivity",
    "match_diffusivity": "kT",
}
_REQUIRED = object()
SEED_LIMIT = 2**64  # Philox4x32-10's key is 64 bits (squirmsim.rng)


def _chlamydomonas() -> Gait:
    """model.md §3 (Guasto et al. 2010 as fitted in Delmotte's code), shapes per radius.

    Phased terms are expanded exactly: A sin(kwt + f) = A cos f sin kwt + A sin f cos kwt
    and A cos(kwt + f) = A cos f cos kwt - A sin f sin kwt.
    """

    def series(mean, terms):
        k_max = max(k for k, *_ in terms)
        s, c = [0.0] * k_max, [0.0] * k_max
        for k, kind, amp, phi in terms:
            if kind == "sin":
                s[k - 1] += amp * math.cos(phi)
                c[k - 1] += amp * math.sin(phi)
            else:
                c[k - 1] += amp * math.cos(phi)
                s[k - 1] -= amp * math.sin(phi)
        return FourierSeries(mean, tuple(s), tuple(c))

    U = series(
        49.54, [(1, "sin", 122.24, 0.0), (1, "cos", -34.724, 0.0), (2, "sin", -8.44, 0.0), (2, "cos", -12.76, 0.0)]
    )
    B2 = series(
        4.5347,
        [
            (1, "sin", 91.4529, 0.1666),
            (1, "cos", 64.0530, 1.7373),
            (2, "sin", -92.6420, 2.0054),
            (2, "cos", -84.7192, 3.5761),
            (3, "sin", -5.9849, -1.7125),
            (3, "cos", -10.4545, -0.9154),
        ],
    )
    return Gait(kind="chlamydomonas", period=0.0189, U=U, B2=B2)


CHLAMYDOMONAS = _chlamydomonas()


# ---------------------------------------------------------------------------- entry points


def load_scene(path, overrides: Iterable[str] = ()) -> Scene:
    """Read and resolve a scene file; files it names are relative to its folder."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise SceneError(str(path), "scene file not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise SceneError(str(path), f"cannot read scene file: {e}") from None
    return parse_scene(text, source=str(path), base_dir=path.parent, overrides=overrides)


def parse_scene(text: str, source: str = "", base_dir=".", overrides: Iterable[str] = (), place: bool = True) -> Scene:
    """Resolve a scene from TOML text. overrides: "key.path=value" strings (--set).
    place=False leaves what the file left random undrawn (positions None): for reading a
    scene as written, not for running it."""
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SceneError(source or "scene", f"invalid TOML: {e}") from None
    _apply_overrides(raw, overrides)
    scene = _resolve(raw, source, Path(base_dir), place)
    scene.text = text
    return scene


# ---------------------------------------------------------------------------- overrides


def _apply_overrides(raw: dict, overrides: Iterable[str]) -> None:
    """Set each "a.b.c=value" in the raw TOML tree; species by name or index.

    The value is parsed as a TOML value, or taken as a string when it is not one.
    Validation happens afterwards, exactly as for keys written in the file.
    """
    set_here: set[tuple[int, str]] = set()  # (id(table), key) set by an override
    for item in overrides:
        key, sep, text = item.partition("=")
        key = key.strip()
        parts = key.split(".")
        if not sep or not all(parts):
            raise SceneError("overrides", f"expected key.path=value, got {item!r}")
        value = _toml_value(text)
        node = raw
        for depth, part in enumerate(parts[:-1]):
            where = ".".join(parts[: depth + 1])
            if isinstance(node, list):  # the [[species]] array
                node = _species_entry(node, part, where)
                continue
            child = node.get(part)
            if child is None:
                child = node[part] = [] if where == "species" else {}
            if not isinstance(child, dict) and not (where == "species" and isinstance(child, list)):
                raise SceneError(where, f"is {_kind(child)}, not a table: cannot set {key}")
            node = child
        if isinstance(node, list):
            raise SceneError(key, "address one species, e.g. species.tracer.count or species.0.count")
        last = parts[-1]
        node[last] = value
        partner = _EXCLUSIVE.get(last)
        if partner in node and (id(node), partner) not in set_here:
            del node[partner]  # --set time.steps=10 on a scene that gives duration
        set_here.add((id(node), last))


def _toml_value(text: str):
    text = text.strip()
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def _species_entry(entries: list, part: str, where: str) -> dict:
    named = [e for e in entries if isinstance(e, dict) and e.get("name") == part]
    if named:
        return named[0]
    if part.isdigit():
        if int(part) < len(entries):
            return entries[int(part)]
        raise SceneError(where, f"no species with index {part} (there are {len(entries)})")
    names = [e.get("name") for e in entries if isinstance(e, dict) and isinstance(e.get("name"), str)]
    raise SceneError(where, f"no species named {part!r}" + _suggest(part, names))


# ---------------------------------------------------------------------------- value checks


def _kind(v) -> str:
    for t, word in (
        (bool, "a boolean"),
        (int, "an integer"),
        (float, "a number"),
        (str, "a string"),
        (list, "an array"),
        (dict, "a table"),
    ):
        if isinstance(v, t):
            return word
    return f"a {type(v).__name__}"


def _suggest(word: str, known) -> str:
    known = list(known)
    lower = {k.lower(): k for k in known}
    close = [lower[word.lower()]] if word.lower() in lower else difflib.get_close_matches(word, known, 1, 0.6)
    if close:
        return f" (did you mean '{close[0]}'?)"
    return f" (expected one of: {', '.join(known)})" if known else ""


def _show(v) -> str:
    """`kind (value)` for type errors, the value cut short."""
    text = repr(v)
    return f"{_kind(v)} ({text if len(text) <= 40 else text[:37] + '...'})"


def _rows(n: int) -> str:
    return f"{n} row" + ("" if n == 1 else "s")


def _number(v, key, *, gt=None, ge=None, lt=None, le=None) -> float:
    # bool is an int subclass in Python; `radius = true` must not read as 1.
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise SceneError(key, f"must be a number, not {_show(v)}")
    v = float(v)
    if not math.isfinite(v):
        raise SceneError(key, f"must be finite, got {v}")
    for bound, ok, op in (
        (gt, lambda b: v > b, ">"),
        (ge, lambda b: v >= b, ">="),
        (lt, lambda b: v < b, "<"),
        (le, lambda b: v <= b, "<="),
    ):
        if bound is not None and not ok(bound):
            raise SceneError(key, f"must be {op} {bound:g}, got {v:g}")
    return v


def _integer(v, key, *, ge=None) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise SceneError(key, f"must be an integer, not {_show(v)}")
    if ge is not None and v < ge:
        raise SceneError(key, f"must be >= {ge}, got {v}")
    return v


def _choice(v, key, choices) -> str:
    if not isinstance(v, str):
        raise SceneError(key, f"must be a string, not {_show(v)}")
    if v not in choices:
        raise SceneError(key, f"unknown value {v!r}" + _suggest(v, choices))
    return v


class _Table:
    """One TOML table with its dotted path; rejects unknown keys on creation."""

    def __init__(self, data, path: str, schema: str):
        if not isinstance(data, dict):
            raise SceneError(path, f"must be a table, not {_kind(data)}")
        self.data, self.path = data, path
        for k in data:
            if k not in _KEYS[schema]:
                raise SceneError(self.key(k), "unknown key" + _suggest(k, _KEYS[schema]))

    def key(self, k: str) -> str:
        return f"{self.path}.{k}" if self.path else k

    def __contains__(self, k):
        return k in self.data

    def get(self, k, default=_REQUIRED):
        if k in self.data:
            return self.data[k]
        if default is _REQUIRED:
            raise SceneError(self.key(k), "required key is missing")
        return default

    def number(self, k, default=_REQUIRED, **bounds) -> float:
        return _number(self.get(k, default), self.key(k), **bounds)

    def integer(self, k, default=_REQUIRED, **bounds) -> int:
        return _integer(self.get(k, default), self.key(k), **bounds)

    def boolean(self, k, default=_REQUIRED) -> bool:
        v = self.get(k, default)
        if not isinstance(v, bool):
            raise SceneError(self.key(k), f"must be true or false, not {_show(v)}")
        return v

    def choice(self, k, default, choices) -> str:
        return _choice(self.get(k, default), self.key(k), choices)


def _sub(table: _Table, k: str, schema: str) -> _Table:
    return _Table(table.get(k, {}), table.key(k), schema)


def _vector3(v, key) -> tuple[float, float, float]:
    if not isinstance(v, list) or len(v) != 3:
        raise SceneError(
            key,
            f"must be an array of 3 numbers, not {_kind(v)}" + (f" of length {len(v)}" if isinstance(v, list) else ""),
        )
    return tuple(_number(x, f"{key}[{i}]") for i, x in enumerate(v))


# ---------------------------------------------------------------------------- points


def _points(value, key: str, base_dir: Path):
    """(array or None, source) for positions/orientations: "random" | rows | file."""
    if value == "random":
        return None, "random"
    if isinstance(value, str):
        return _read_points(base_dir / value, key), str(base_dir / value)
    if isinstance(value, list):
        if not value:
            raise SceneError(key, "is an empty array")
        rows = [_vector3(row, f"{key}[{i}]") for i, row in enumerate(value)]
        return np.array(rows, dtype=float), "inline"
    raise SceneError(key, f'must be "random", an array of [x, y, z] rows or a .npy/.csv file name, not {_kind(value)}')


def _read_points(path: Path, key: str) -> np.ndarray:
    if path.suffix.lower() not in (".npy", ".csv"):
        raise SceneError(key, f"{path}: expected a .npy or .csv file")
    if not path.is_file():
        raise SceneError(key, f"file not found: {path}")
    try:
        if path.suffix.lower() == ".npy":
            arr = np.load(path, allow_pickle=False)
        else:
            try:
                arr = np.loadtxt(path, delimiter=",", comments="#", ndmin=2)
            except ValueError:  # a header line of column names
                arr = np.loadtxt(path, delimiter=",", comments="#", ndmin=2, skiprows=1)
        arr = np.asarray(arr, dtype=float)
    except (OSError, ValueError, TypeError) as e:
        raise SceneError(key, f"cannot read {path}: {e}") from None
    if arr.ndim != 2 or arr.shape[1] != 3 or len(arr) == 0:
        raise SceneError(key, f"{path}: expected N rows of 3 numbers, got shape {arr.shape}")
    bad = np.flatnonzero(~np.isfinite(arr).all(axis=1))
    if len(bad):
        raise SceneError(key, f"{path}: row {bad[0]} is not finite")
    return arr


def _xyz(x) -> str:
    return "(" + ", ".join(f"{v:g}" for v in x) + ")"


def _wrap(x: np.ndarray, box) -> np.ndarray:
    """Into [0, L): a position outside the box is its periodic image inside."""
    b = np.asarray(box)
    x = np.mod(x, b)
    return np.where(x >= b, 0.0, x)  # mod of a tiny negative number can round to L


def _unit_rows(p: np.ndarray, key: str) -> np.ndarray:
    norm = np.linalg.norm(p, axis=1)
    zero = np.flatnonzero(norm == 0.0)
    if len(zero):
        raise SceneError(key, f"row {zero[0]} is a zero vector (orientations must have a direction)")
    # Leave rows that are already unit untouched, so normalising is idempotent and a
    # written scene reads back bit-identical.
    return np.where(np.abs(norm - 1.0)[:, None] <= 1e-14, p, p / norm[:, None])


# ---------------------------------------------------------------------------- gait


def _gait(value, key: str, beta: float) -> Gait:
    if isinstance(value, str):
        if value == "steady":
            return Gait()
        if value == "chlamydomonas":
            return CHLAMYDOMONAS
        raise SceneError(key, f"unknown gait {value!r}" + _suggest(value, GAITS) + "; or a table { period, U, B2 }")
    t = _Table(value, key, "gait") if isinstance(value, dict) else None
    if t is None:
        raise SceneError(key, f'must be "steady", "chlamydomonas" or a table, not {_kind(value)}')
    period = t.number("period", gt=0)
    U, B2 = _series(t, "U"), _series(t, "B2")
    if U.mean <= 0:
        raise SceneError(t.key("U.mean"), f"must be > 0 (the shape is scaled to swim_speed), got {U.mean:g}")
    if B2.mean == 0 and beta != 0:
        raise SceneError(t.key("B2.mean"), "must be nonzero: the shape is scaled so that mean(B2)/mean(B1) = beta")
    return Gait(kind="fourier", period=period, U=U, B2=B2)


def _series(gait: _Table, k: str) -> FourierSeries:
    t = _Table(gait.get(k), gait.key(k), "series")

    def coefficients(name):
        v = t.get(name, [])
        if not isinstance(v, list):
            raise SceneError(t.key(name), f"must be an array of numbers, not {_kind(v)}")
        return tuple(_number(x, f"{t.key(name)}[{i}]") for i, x in enumerate(v))

    return FourierSeries(t.number("mean"), coefficients("sin"), coefficients("cos"))


# ---------------------------------------------------------------------------- resolve


def _resolve(raw: dict, source: str, base_dir: Path, place: bool = True) -> Scene:
    top = _Table(raw, "", "")
    # the tables in this order, so that the first bad key met is the one reported
    domain = _domain(_sub(top, "domain", "domain"))
    viscosity = _sub(top, "fluid", "fluid").number("viscosity", gt=0)
    notes: list[str] = []
    species, uses_fraction = _all_species(top.get("species", None), domain, base_dir, notes)
    scene = Scene(
        domain=domain,
        viscosity=viscosity,
        species=species,
        thermal=_thermal(_sub(top, "thermal", "thermal"), species, viscosity),
        steric=_steric(_sub(top, "steric", "steric")),
        time=_time(_sub(top, "time", "time")),
        output=_output(_sub(top, "output", "output"), source),
        solver=_solver(_sub(top, "solver", "solver")),
        source=source,
        units=_units(_sub(top, "units", "units")),
        notes=notes,
    )
    large = [s.name for s in species if s.count > 0 and (s.rigid or s.swims)]
    if scene.solver.fast_width is not None and large:
        raise SceneError(
            "solver.fast_width",
            f"is for scenes without a rigid or swimming species (here '{large[0]}' sets the fast method's width)",
        )
    if place:
        _fill_random(scene, uses_fraction)
    return scene


def _domain(dom) -> Domain:
    box_v = dom.get("box")
    if isinstance(box_v, list):
        if len(box_v) != 3:
            raise SceneError(dom.key("box"), f"must be a number or [Lx, Ly, Lz], got {len(box_v)} entries")
        box = tuple(_number(x, f"domain.box[{i}]", gt=0) for i, x in enumerate(box_v))
    else:
        box = (_number(box_v, "domain.box", gt=0),) * 3
    return Domain(box=box, grid=_grid(dom.get("grid", "auto")), walls=dom.choice("walls", "periodic", WALLS))


def _steric(st) -> Steric:
    strength = st.get("strength", "auto")
    if isinstance(strength, str) and strength != "auto":
        raise SceneError(st.key("strength"), f'must be "auto" or a positive number, got {strength!r}')
    return Steric(
        enabled=st.boolean("enabled", True),
        strength=None if strength == "auto" else _number(strength, st.key("strength"), gt=0),
        range=st.number("range", 1.1, gt=1),
        overlap_stop=st.number("overlap_stop", 0.7, gt=0, lt=1),
        scaling=st.choice("scaling", "largest", ("largest", "pair")),
    )


def _time(tt) -> Time:
    dt = tt.number("dt", gt=0)
    if ("steps" in tt) == ("duration" in tt):
        raise SceneError(
            tt.key("steps"), "give exactly one of steps and duration" + (", not both" if "steps" in tt else "")
        )
    if "steps" in tt:
        steps = tt.integer("steps", ge=1)
    else:
        steps = round(tt.number("duration", gt=0) / dt)  # architecture.md: round(duration/dt)
        if steps < 1:
            raise SceneError(tt.key("duration"), f"is shorter than one time step (dt = {dt:g})")
    seed = tt.integer("seed", 0, ge=0)
    if seed >= SEED_LIMIT:
        raise SceneError(
            tt.key("seed"), f"must be below 2^64 = {SEED_LIMIT} (the random generator's key is 64 bits), got {seed}"
        )
    return Time(dt=dt, steps=steps, seed=seed, integrator=tt.choice("integrator", "auto", INTEGRATORS))


def _output(ot, source: str) -> Output:
    default_path = f"{Path(source).stem}.h5" if source else "squirmsim.h5"
    path = ot.get("path", default_path)
    if not isinstance(path, str) or not path:
        raise SceneError(ot.key("path"), "must be a non-empty string")
    return Output(
        path=path,
        every=ot.integer("every", 10, ge=1),
        fields_every=ot.integer("fields_every", 0, ge=0),
        fields_stride=ot.integer("fields_stride", 1, ge=1),
        checkpoint_every=ot.integer("checkpoint_every", 1000, ge=0),
    )


def _solver(so) -> Solver:
    return Solver(
        tolerance=so.number("tolerance", 1e-4, gt=0, le=0.1),
        threads=so.integer("threads", 0, ge=0),
        cg_max_iterations=so.integer("cg_max_iterations", 200, ge=1),
        fft_planning=so.choice("fft_planning", "estimate", FFT_PLANNING),
        two_grid=so.choice("two_grid", "auto", TWO_GRID),
        precision=so.choice("precision", "double", PRECISION),
        method=so.choice("method", "fcm", METHODS),
        fast_width=_fast_width(so),
    )


def _fast_width(so):
    """solver.fast_width: "auto" (None: the large species' envelopes set the fast method's
    width) or a length, the width Σ where no species is rigid or swimming."""
    v = so.get("fast_width", "auto")
    if isinstance(v, str) and v != "auto":
        raise SceneError(so.key("fast_width"), f'must be "auto" or a positive length, got {v!r}')
    return None if v == "auto" else so.number("fast_width", gt=0)


def _units(un) -> Units:
    names = []
    for k in ("length", "time"):
        v = un.get(k, "")
        if not isinstance(v, str):
            raise SceneError(un.key(k), f'must be a string such as "µm" or "s", not {_kind(v)}')
        names.append(v.strip())
    return Units(*names)


def _grid(v):
    if v == "auto":
        return None
    if isinstance(v, list):
        if len(v) != 3:
            raise SceneError("domain.grid", f'must be "auto", an integer or [nx, ny, nz], got {len(v)} entries')
        return tuple(_integer(n, f"domain.grid[{i}]", ge=1) for i, n in enumerate(v))
    if isinstance(v, int) and not isinstance(v, bool):
        return (_integer(v, "domain.grid", ge=1),) * 3
    raise SceneError("domain.grid", f'must be "auto", an integer or [nx, ny, nz], got {v!r}')


def _all_species(entries, domain: Domain, base_dir, notes) -> tuple[list[Species], dict[str, bool]]:
    if entries is None or entries == []:
        raise SceneError("species", "at least one [[species]] table is required")
    if not isinstance(entries, list) or not all(isinstance(e, dict) for e in entries):
        raise SceneError("species", "must be an array of tables ([[species]])")
    species, uses_fraction, seen = [], {}, {}
    for i, data in enumerate(entries):
        name = data.get("name", _REQUIRED)
        if name is _REQUIRED:
            raise SceneError(f"species[{i}].name", "required key is missing")
        if not isinstance(name, str) or not _NAME.fullmatch(name):
            raise SceneError(f"species[{i}].name", f"must be a string of letters, digits, _ and -, got {name!r}")
        if name in seen:
            raise SceneError(f"species[{i}].name", f"duplicate species name {name!r} (also species[{seen[name]}])")
        if name == "all":
            raise SceneError(f"species[{i}].name", "'all' is reserved (the output's all-particles group)")
        seen[name] = i
        s, uses_fraction[name] = _species(_Table(data, f"species.{name}", "species"), domain, base_dir, notes)
        species.append(s)
    _check_given_overlaps(species, domain)
    return species, uses_fraction


def _species(t: _Table, domain: Domain, base_dir, notes) -> tuple[Species, bool]:
    box = domain.box
    radius = t.number("radius", gt=0)
    positions, pos_src = _points(t.get("positions", "random"), t.key("positions"), base_dir)
    if positions is not None:
        if domain.film:
            _check_inside_film(positions, radius, box[2], t.key("positions"))
        wrapped = _wrap(positions, box)
        if domain.film:  # z is not periodic between walls
            wrapped[:, 2] = positions[:, 2]
        moved = np.flatnonzero(np.any(wrapped != positions, axis=1))
        if moved.size:
            i = int(moved[0])
            notes.append(
                f"{t.key('positions')}: {_rows(moved.size)} outside the box [0, L) wrapped into "
                f"it (periodic images), e.g. row {i} {_xyz(positions[i])} -> {_xyz(wrapped[i])}"
            )
        positions = wrapped

    if "count" in t and "volume_fraction" in t:
        raise SceneError(t.key("count"), "give count or volume_fraction, not both")
    if "count" in t:
        count, how = t.integer("count", ge=1), "count is"
    elif "volume_fraction" in t:
        phi = t.number("volume_fraction", gt=0, lt=1)
        count = round(phi * float(np.prod(box)) / (4.0 / 3.0 * math.pi * radius**3))
        if count < 1:
            raise SceneError(t.key("volume_fraction"), f"{phi:g} is less than one particle in this box")
        how = "volume_fraction gives"
    elif positions is not None:
        count, how = len(positions), ""
    else:
        raise SceneError(t.key("count"), "missing: give count or volume_fraction (or positions)")
    if positions is not None and len(positions) != count:
        raise SceneError(t.key("positions"), f"has {_rows(len(positions))} but {how} {count}")

    swim_speed = t.number("swim_speed", 0.0, ge=0)
    beta = t.number("beta", 0.0)
    orientations, ori_src = _points(t.get("orientations", "random"), t.key("orientations"), base_dir)
    if orientations is not None:
        if len(orientations) != count:
            raise SceneError(
                t.key("orientations"), f"has {_rows(len(orientations))} but the species has {count} particles"
            )
        orientations = _unit_rows(orientations, t.key("orientations"))
    if swim_speed == 0.0:  # passive: the engine tracks no orientation (checked, then dropped)
        orientations, ori_src = None, "none"

    s = Species(
        name=t.data["name"],
        radius=radius,
        count=count,
        positions=positions,
        positions_source=pos_src,
        force=_vector3(t.get("force", [0.0, 0.0, 0.0]), t.key("force")),
        rigid=t.boolean("rigid", True),
        swim_speed=swim_speed,
        beta=beta,
        orientations=orientations,
        orientations_source=ori_src,
        flow=t.boolean("flow", True),
        gait=_gait(t.get("gait", "steady"), t.key("gait"), beta),
        phase=t.choice("phase", "synchronous", placement.PHASE_MODES),
    )
    return s, "volume_fraction" in t


def _check_inside_film(positions: np.ndarray, radius: float, Lz: float, key: str) -> None:
    """A centre closer to a wall than its radius is across it (h < a)."""
    h = np.minimum(positions[:, 2], Lz - positions[:, 2])
    bad = np.flatnonzero(h < radius)
    if bad.size:
        i = int(bad[0])
        raise SceneError(
            key,
            f"row {i} {_xyz(positions[i])} is across a wall: its centre is {h[i]:.6g} from the nearest "
            f"(z = 0 or z = {Lz:g}), less than the radius {radius:g}",
        )


def _check_given_overlaps(species: list[Species], domain: Domain) -> None:
    given = [s for s in species if s.positions is not None]
    if not given:
        return
    x = np.concatenate([s.positions for s in given])
    r = np.concatenate([np.full(s.count, s.radius) for s in given])
    box = domain.box
    if domain.film:  # twice the height: no minimum image across a wall
        box = (box[0], box[1], 2.0 * box[2])
    hit = placement.find_overlap(x, r, box)
    if hit is None:
        return
    i, j, dist = hit
    owners = [(s, k) for s in given for k in range(s.count)]
    (si, ki), (sj, kj) = owners[i], owners[j]
    raise SceneError(
        f"species.{si.name}.positions",
        f"{si.name}[{ki}] and {sj.name}[{kj}] overlap: distance {dist:.6g} < "
        f"a_i + a_j = {si.radius + sj.radius:g} (periodic minimum image)",
    )


def _thermal(t: _Table, species: list[Species], viscosity: float) -> Thermal:
    if "kT" in t and "match_diffusivity" in t:
        raise SceneError(t.key("match_diffusivity"), "give kT or match_diffusivity, not both")
    if "match_diffusivity" not in t:
        return Thermal(kT=t.number("kT", 0.0, ge=0))
    m = _sub(t, "match_diffusivity", "match_diffusivity")
    name = m.get("species")
    names = [s.name for s in species]
    if not isinstance(name, str):
        raise SceneError(m.key("species"), f"must be a species name, not {_kind(name)}")
    if name not in names:
        raise SceneError(m.key("species"), f"no species named {name!r}" + _suggest(name, names))
    D0 = m.number("D0", ge=0)
    a = species[names.index(name)].radius
    return Thermal(kT=6.0 * math.pi * viscosity * a * D0, match_species=name, match_D0=D0)


def _fill_random(scene: Scene, uses_fraction: dict[str, bool]) -> None:
    """Draw what the file left random, from the seed: positions (placed around the
    given ones, largest first), orientations and phases of swimming species."""
    seed, box, species = scene.time.seed, scene.domain.box, scene.species
    todo = [s for s in species if s.positions is None]
    if todo:
        fixed = [s for s in species if s.positions is not None]
        radii = np.concatenate([np.full(s.count, s.radius) for s in todo])
        gap = scene.steric.range if scene.steric.enabled else 1.1  # start outside the barrier
        try:
            x = placement.random_positions(
                box,
                radii,
                placement.rng_for(seed, placement.POSITIONS),
                gap=gap,
                fixed_positions=np.concatenate([s.positions for s in fixed]) if fixed else None,
                fixed_radii=np.concatenate([np.full(s.count, s.radius) for s in fixed]) if fixed else None,
                walls=scene.domain.film,
            )
        except placement.PackingError as e:
            if e.index is None:  # refused up front: blame the bulkiest random species
                culprit = max(todo, key=lambda s: s.count * s.radius**3)
            else:
                culprit = todo[int(np.searchsorted(np.cumsum([s.count for s in todo]), e.index, side="right"))]
            key = "volume_fraction" if uses_fraction[culprit.name] else "count"
            raise SceneError(f"species.{culprit.name}.{key}", e.problem) from None
        start = 0
        for s in todo:
            s.positions, start = x[start : start + s.count], start + s.count
    for i, s in enumerate(species):
        if not s.swims:
            continue
        if s.orientations is None:
            s.orientations = placement.random_orientations(s.count, placement.rng_for(seed, placement.ORIENTATIONS, i))
        s.phases = placement.random_phases(s.count, placement.rng_for(seed, placement.PHASES, i), s.phase)


# ---------------------------------------------------------------------------- write back


def results_keys(doc: dict) -> dict:
    """A resolved scene's TOML (as a dict) without the keys its method does not read, so that
    comparing two scenes (resume, sweeps) compares what fixes the results: the full model
    ignores solver.fast_width."""
    solver = doc.get("solver", {})
    if solver.get("method", "fcm") != "fast":
        solver.pop("fast_width", None)
    return doc


def as_written_now(text: str) -> str:
    """A stored resolved scene as this version writes it: keys added since it was stored
    come at their defaults, so comparing two scenes compares what fixes the results, not
    the version that wrote them. The text unchanged where it no longer parses."""
    try:  # random positions stay "random" when written: no need to draw them
        return scene_to_toml(parse_scene(text, place=False))
    except (SceneError, ValueError):
        return text


def scene_to_toml(scene: Scene) -> str:
    """The resolved scene as TOML: every default explicit, counts/steps/kT/seed
    resolved, given positions and orientations inlined; random ones stay "random"
    (they regenerate exactly from the seed). parse_scene() of it equals the scene."""
    box = scene.domain.box
    thermal = (
        {"match_diffusivity": {"species": scene.thermal.match_species, "D0": scene.thermal.match_D0}}
        if scene.thermal.match_species is not None
        else {"kT": scene.thermal.kT}
    )
    doc = {
        "domain": {
            "box": box[0] if len(set(box)) == 1 else list(box),
            "grid": "auto" if scene.domain.grid is None else list(scene.domain.grid),
            **({"walls": scene.domain.walls} if scene.domain.film else {}),
        },
        "fluid": {"viscosity": scene.viscosity},
        "thermal": thermal,
        "species": [_species_doc(s) for s in scene.species],
        "steric": {
            "enabled": scene.steric.enabled,
            "strength": "auto" if scene.steric.strength is None else scene.steric.strength,
            "range": scene.steric.range,
            "overlap_stop": scene.steric.overlap_stop,
            "scaling": scene.steric.scaling,
        },
        "time": {
            "dt": scene.time.dt,
            "steps": scene.time.steps,
            "seed": scene.time.seed,
            "integrator": scene.time.integrator,
        },
        "output": vars(scene.output).copy(),
        "solver": {k: ("auto" if v is None else v) for k, v in vars(scene.solver).items()},
    }
    if scene.units.stated:
        doc["units"] = {"length": scene.units.length, "time": scene.units.time}
    arrays: list[str] = []
    text = tomli_w.dumps(_compact(doc, arrays))
    for k, formatted in enumerate(arrays):  # tomli_w puts every number on its own line
        text = text.replace(f'"{_PLACEHOLDER}{k}@"', formatted, 1)
    if scene.thermal.match_species is not None:
        text = text.replace("\n[thermal", f"\n# kT = {scene.thermal.kT!r} (= 6 pi eta a D0)\n[thermal", 1)
    return "# squirmsim resolved scene\n" + text


def _species_doc(s: Species) -> dict:
    gait: object = s.gait.kind
    if s.gait.kind == "fourier":
        gait = {
            "period": s.gait.period,
            **{
                k: {"mean": f.mean, "sin": list(f.sin), "cos": list(f.cos)}
                for k, f in (("U", s.gait.U), ("B2", s.gait.B2))
            },
        }
    given_ori = s.orientations is not None and s.orientations_source != "random"
    return {
        "name": s.name,
        "radius": s.radius,
        "count": s.count,
        "positions": "random" if s.positions_source == "random" else s.positions.tolist(),
        "force": list(s.force),
        "rigid": s.rigid,
        "swim_speed": s.swim_speed,
        "beta": s.beta,
        "orientations": s.orientations.tolist() if given_ori else "random",
        "flow": s.flow,
        "gait": gait,
        "phase": s.phase,
    }


_PLACEHOLDER = "@squirmsim-array-"


def _compact(node, arrays: list[str]):
    """Replace numeric arrays (and arrays of numeric rows) by placeholders whose
    one-row-per-line text is substituted after tomli_w."""

    def numeric(v):
        return isinstance(v, (int, float)) and not isinstance(v, bool)

    def flat(v):
        return "[" + ", ".join(repr(float(x)) if isinstance(x, float) else repr(x) for x in v) + "]"

    if isinstance(node, dict):
        return {k: _compact(v, arrays) for k, v in node.items()}
    if isinstance(node, list) and node and all(numeric(x) for x in node):
        arrays.append(flat(node))
    elif isinstance(node, list) and node and all(isinstance(r, list) and all(numeric(x) for x in r) for r in node):
        arrays.append("[\n" + "".join(f"    {flat(r)},\n" for r in node) + "]")
    elif isinstance(node, list):
        return [_compact(v, arrays) for v in node]
    else:
        return node
    return f"{_PLACEHOLDER}{len(arrays) - 1}@"
