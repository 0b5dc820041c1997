"""Human-readable reports: `squirmsim validate` (what a scene resolves to and costs) and `info`."""

from __future__ import annotations

import math
import os
import time

import numpy as np

from .fcm import accuracy
from .scene_types import Scene


def _fmt_bytes(n):
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.1f} {unit}" if unit != "B" else f"{n} B"
        n /= 1024


def rss_bytes() -> int:
    """This process's resident memory now (/proc/self/statm; elsewhere its peak so far)."""
    try:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):  # pragma: no cover - not Linux
        return peak_rss_bytes()


def peak_rss_bytes() -> int:
    """This process's peak resident memory so far (getrusage: KiB on Linux, bytes on macOS)."""
    import resource
    import sys

    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return int(peak) * (1 if sys.platform == "darwin" else 1024)


def kernels_to_compile() -> tuple[int, int]:
    """(squirmsim's cached Numba kernels without a compiled version in Numba's on-disk cache, all of them).

    Reads the cache's index files (they carry the source's timestamp: an edited module's
    kernels count as uncached). Kernels only ever called from other kernels are compiled
    into their callers and never cached on their own (about a quarter), so a warm cache
    is not (0, n); a cold one (first run after installing or updating, or a new
    NUMBA_CACHE_DIR) is (n, n). (0, 0) when this Numba's cache cannot be read."""
    import sys

    from . import model  # noqa: F401 - imports the engines and their kernels
    from .fcm import fast  # noqa: F401

    try:
        from numba.core.dispatcher import Dispatcher
    except ImportError:  # pragma: no cover - a Numba without it: say nothing
        return 0, 0
    cold = total = 0
    for name, mod in list(sys.modules.items()):
        if not (name == "squirmsim" or name.startswith("squirmsim.")) or mod is None:
            continue
        for obj in list(vars(mod).values()):
            cache = getattr(obj, "_cache", None) if isinstance(obj, Dispatcher) else None
            if cache is None or type(cache).__name__ != "FunctionCache":
                continue
            total += 1
            try:
                cold += not cache._cache_file._load_index()
            except Exception:  # a private API changed: count it as not cached
                cold += 1
    return cold, total


def compile_note() -> str | None:
    """A line to print before the first step when Numba's cache is cold, else None."""
    try:
        cold, total = kernels_to_compile()
    except Exception:  # pragma: no cover - never let a note stop a run
        return None
    if total and cold > total / 2:
        return (
            "compiling the kernels (Numba's cache is empty or out of date: the first run after installing or "
            "updating squirmsim, ~1 min once; later runs load them from the cache in about a second)"
        )
    return None


def describe(scene: Scene, timing: bool = True) -> str:
    from . import preflight
    from .simulation import Simulation

    preflight.check(scene)  # before the model allocates anything
    base = rss_bytes()  # the interpreter, numpy, Numba, FFTW, h5py: there before any buffer
    sim = Simulation(scene)
    integ, model = sim.integrator, sim.model
    box = model.box
    grid = model.grid
    h = box / np.asarray(grid)
    tol = scene.solver.tolerance
    V = float(np.prod(box))
    L = []
    L.append(
        f"scene      {scene.source or '(text)'}"
        + (
            f"   units: length {scene.units.length or '-'}, time {scene.units.time or '-'}"
            if scene.units.stated
            else "   units: none stated (numbers in scene units)"
        )
    )
    lu = f" {scene.units.length}" if scene.units.length else ""
    how = " (fast method: its own)" if scene.solver.method == "fast" else " (auto)" if scene.domain.grid is None else ""
    L.append(
        f"box        {' x '.join(f'{x:g}' for x in box)}{lu}   grid {' x '.join(map(str, grid))}{how}"
        f"   h = {' , '.join(f'{x:.4g}' for x in h)}{lu}"
    )
    h_max, by = _spacing_needed(scene)
    L.append(f"tolerance  {tol:g} ({by}needs h <= {h_max:.4g}{lu})   threads {model.threads}")
    phi_all = sum(s.count * 4 / 3 * math.pi * s.radius**3 for s in scene.species) / V
    L.append(
        f"species    {sum(s.count for s in scene.species)} particles, phi = {100 * phi_all:.3f} % in all"
        f"   (sigma/h: of the coarsest spacing, {h.max():.4g}{lu})"
    )
    for s in scene.species:
        phi = s.count * 4 / 3 * math.pi * s.radius**3 / V
        sD, sT = accuracy.sigma_delta(s.radius), accuracy.sigma_theta(s.radius)
        m = [accuracy.support_halfwidth(sD, hh, tol) for hh in h]
        line = (
            f"  {s.name:<12} N = {s.count:<6d} a = {f'{s.radius:g}{lu}':<8} phi = {100 * phi:.3f} %  "
            f"sigma_D/h = {sD / h.max():.2f}"
        )
        if s.rigid or s.swims:
            line += f"  sigma_T/h = {sT / h.max():.2f}"
        line += f"  support {'x'.join(str(2 * k + 1) for k in m)}"
        L.append(line)
    L += _physics_lines(scene, model)
    L += _fast_method(scene, model)
    steps = scene.time.steps
    tu = f" {scene.units.time}" if scene.units.time else ""
    L.append(
        f"time       dt = {scene.time.dt:g}{tu}, {steps} steps (t = {steps * scene.time.dt:g}{tu}), "
        f"integrator {integ}, seed {scene.time.seed}"
    )
    frames, size = output_estimate(scene, model.grid)
    L.append(
        f"output     {scene.output.path}: {frames} frames (~{_fmt_bytes(size)})"
        f"{', fields every ' + str(scene.output.fields_every) if scene.output.fields_every else ', no fields'}"
        f", checkpoint every {scene.output.checkpoint_every}"
    )
    buffers = model.memory_bytes()
    if timing:
        cost = _timing(sim)
        L.append(
            f"memory     ~{_fmt_bytes(peak_rss_bytes())} peak, measured over the timed steps (this process: "
            f"{_fmt_bytes(buffers)} grid buffers and Gaussian tables, the rest Python, Numba's kernels, "
            f"FFTW plans and scratch)"
        )
        L.append(cost)
    else:
        L.append(
            f"memory     ~{_fmt_bytes(base + buffers)} ({_fmt_bytes(buffers)} grid buffers and Gaussian tables "
            f"+ {_fmt_bytes(base)} for Python, Numba and the libraries; a run's scratch comes on top: "
            f"validate without --no-timing measures the peak)"
        )
    return "\n".join(L)


def _physics_lines(scene: Scene, model) -> list[str]:
    """`validate`'s physics block: what the scene switches on, and how."""
    ph = model.physics
    box, grid = model.box, model.grid
    L = ["physics"]
    rigidity = (
        f"on: {ph.rigid} rigid spheres, CG to {model.engine.cg_tolerance:g}" if ph.rigid else "off (no rigid particles)"
    )
    L.append(f"  rigidity      {rigidity}")
    if scene.domain.film:
        nx, ny, nz = grid
        L.append(
            f"  walls         stress-free at z = 0 and z = {box[2]:g}: mirror images, solved on the doubled "
            f"box {box[0]:g} x {box[1]:g} x {2 * box[2]:g} (grid {nx}x{ny}x{2 * nz}); barrier at each wall"
        )
    if ph.swimmers:
        sq = [s for s in scene.species if s.swims]
        desc = ", ".join(
            f"{s.name}: U = {s.swim_speed:g}, beta = {s.beta:g}, gait {s.gait.kind}{'' if s.flow else ', no flow'}"
            for s in sq
        )
        L.append(f"  swimming      on: {ph.swimmers} swimmers ({ph.squirmers} with squirming modes); {desc}")
    else:
        L.append("  swimming      off (no species swims)")
    if ph.brownian:
        du = scene.units.of("diffusivity")
        Ds = ", ".join(
            f"{s.name}: D = {model.diffusivity(s.radius):.4g}{' ' + du if du else ''}" for s in scene.species
        )
        src = (
            f" (matched D0 = {scene.thermal.match_D0:g} for {scene.thermal.match_species})"
            if scene.thermal.match_species
            else ""
        )
        if scene.domain.film:  # the mobility depends on the height: no one D per species
            Ds = "in a film D depends on the distance to the walls (docs/film.md)"
        else:
            Ds = f"periodic-box diffusivities {Ds}"
        L.append(f"  brownian      on: kT = {scene.thermal.kT:.6g}{src}; {Ds}")
    else:
        L.append("  brownian      off (kT = 0)")
    if ph.steric:
        b = model.barrier
        L.append(
            f"  steric        on: F_ref = {b.strength:.4g}, range {b.range:g} (a_i+a_j), "
            f"stop below {b.overlap_stop:g} (a_i+a_j)"
        )
        L.append(_stiffness(scene, b))
    else:
        L.append("  steric        off")
    L.append(f"  forces        {'on' if ph.forces else 'off'}")
    return L


def _spacing_needed(scene: Scene) -> tuple[float, str]:
    """(largest grid spacing meeting the tolerance for the method in use, what sets it).

    The full model resolves every particle's Gaussians; the fast method only the large
    species' (rigid or swimming) or solver.fast_width's, with one Gaussian factor
    (fcm.fast.fast_spacing)."""
    from .model import envelopes, fast_spacing_of

    if scene.solver.method == "fast":
        h, large = fast_spacing_of(scene)
        by = ", ".join(large) if large else f"solver.fast_width = {scene.solver.fast_width:g}"
        return h, f"fast method, set by {by}: "
    return accuracy.max_spacing([(sg, d) for _, _, sg, d in envelopes(scene)], scene.solver.tolerance), ""


def _frames_written(steps: int, every: int) -> int:
    """Frames at multiples of `every`, and the last step always (run.py's rule)."""
    return steps // every + 1 + (1 if steps % every else 0)


def output_estimate(scene: Scene, grid) -> tuple[int, int]:
    """(frames, bytes) of the trajectory the scene will write (HDF5 chunks included)."""
    from .io.h5md import SpeciesInfo, estimate_size
    from .scene import scene_to_toml

    out = scene.output
    frames = _frames_written(scene.time.steps, out.every)
    fframes = _frames_written(scene.time.steps, out.fields_every) if out.fields_every else 0
    species = [SpeciesInfo.from_scene(s) for s in scene.species]
    size = estimate_size(
        species, frames, scene_to_toml(scene), grid if out.fields_every else None, out.fields_stride, fframes
    )
    return frames, size


def _fast_method(scene, model) -> list[str]:
    """solver.method = "fast": which species set the grid, which are coupled spectrally, the approximation."""
    if scene.solver.method != "fast":
        return []
    from .fcm.fast import classify
    from .model import envelopes, species_kinds

    e = getattr(model.engine, "inner", model.engine)  # a film's: the engine of its doubled box
    tol = scene.solver.tolerance
    large, small = classify(species_kinds(scene), scene.solver.fast_width)
    env = envelopes(scene)
    by = (
        f"the large species {', '.join(large)}"
        if large
        else f"solver.fast_width = {scene.solver.fast_width:g} (no species is rigid or swimming)"
    )

    def grid_of(names):
        h = accuracy.max_spacing([(sg, d) for n, _, sg, d in env if n in names], tol)
        return "x".join(map(str, accuracy.auto_grid(scene.domain.box, h)))

    full = grid_of({s.name for s in scene.species})
    L = [
        (
            f"method     fast: grid {'x'.join(map(str, e.grid))} set by {by} "
            f"(the full model needs {full}); spectrally coupled: {', '.join(small) or 'none'}"
        )
    ]
    L.append(
        "  grids each species alone would need (full-model criterion): "
        + ", ".join(f"{s.name} {grid_of({s.name})}" for s in scene.species if s.count > 0)
    )
    L.append(
        f"  small particles: velocities from the grid's spectrum with their own Gaussian (Gaussian gridding, "
        f"tau = {e.tau:.4g}); forces spread with Sigma = {e.Sigma:.4g} + potential dipole, "
        f"pair corrections within {e.pair_cutoff:.4g}"
        + (f" (small targets {e.pair_cutoffs[e.isml].max():.4g})" if e.isml.size else "")
    )
    nr = int(e.coarse.rigid.sum())
    if nr:
        how = (
            f"a dense {5 * nr}x{5 * nr} matrix (periodic Theta-Theta kernel)"
            if e.coarse.dense_rigidity is not None
            else f"solves on the {'x'.join(map(str, e.coarse.coarse.stokes.grid))} Theta grid"
            if e.coarse.coarse is not None
            else "solves on the grid"
        )
        L.append(f"  rigidity CG products: {how}")
    if model.noise is not None:
        mu, m = e.small_mobility
        share = ", ".join(sorted({f"{float(x):.3f}" for x in m / mu}))
        L.append(
            f"  approximation: small particles' Brownian increments are the grid's random flow at their "
            f"Gaussian (share {share} of the self-mobility) plus an independent remainder: their noise "
            f"correlations shorter than the grid's resolution (tracer-tracer, tracer-swimmer near contact) "
            f"and the drift of those are dropped"
        )
    else:
        L.append("  no approximation at kT = 0: every velocity is the full model's to the tolerance")
    return L


def _stiffness(scene, barrier) -> str:
    """The stiffest pair of species in the barrier, and what it asks of the time step."""
    from .physics.steric import stability_line

    sp = [s for s in scene.species if s.count]
    pairs = [
        (a.name, a.radius, b.name, b.radius) for i, a in enumerate(sp) for b in sp[i:] if not (a is b and a.count < 2)
    ]
    return stability_line(pairs, barrier, scene.viscosity, scene.time.dt, scene.units.per("time"))


WARMUP_STEPS = 2  # the first: JIT (or Numba's cache), FFTW plans, tables; the second: the predictors' history
TIMED_STEPS = 5
TIMED_BUDGET_S = 5.0  # stop timing after this many seconds (at least one step)


def step_cost(sim, steps: int = TIMED_STEPS, budget_s: float = TIMED_BUDGET_S) -> tuple[float, float, int]:
    """(first step's seconds, median seconds per step after WARMUP_STEPS, steps timed).

    Measured, not modelled: the real scene's steps, as a run takes them. The first two
    steps carry one-time work (compilation or loading of the kernels, FFT planning, the
    rigidity predictors' first history), which made a single timed second step 2-3x a
    run's step (issue 20); the median of the next few is a run's steady step."""
    with sim.threads():
        t0 = time.perf_counter()
        sim.step()
        first = time.perf_counter() - t0
        for _ in range(WARMUP_STEPS - 1):
            sim.step()
        times: list[float] = []
        start = time.perf_counter()
        while len(times) < max(1, steps) and (not times or time.perf_counter() - start < budget_s):
            t0 = time.perf_counter()
            sim.step()
            times.append(time.perf_counter() - t0)
    return first, float(np.median(times)), len(times)


def _timing(sim) -> str:
    scene, model = sim.scene, sim.model
    first, dt, n = step_cost(sim)
    total = dt * scene.time.steps
    return (
        f"cost       {dt:.3g} s per step measured (median of {n} steps after {WARMUP_STEPS} warm-up steps; "
        f"CG iterations {model.cg_iterations}); whole run ~{_minutes(total)} on {model.threads} thread(s), "
        f"plus the first step's one-time work (here {first:.3g} s: more while Numba compiles, on a first run)"
    )


def _minutes(s: float) -> str:
    return f"{s / 60:.1f} min" if s >= 60 else f"{s:.0f} s"


def trajectory_info(path) -> str:
    import tomli

    from .io.h5md import open_trajectory
    from .units import Units

    with open_trajectory(path, recover=True) as t:
        s = t.summary()
        text = t.scene_toml
    resolved = s.get("resolved", {})  # what "auto" resolved to (files of older versions: none)
    units = Units.from_scene_text(text)
    tu = f" {units.time}" if units.time else ""
    lu = f" {units.length}" if units.length else ""
    L = [f"file       {path} ({_fmt_bytes(os.path.getsize(path))})"]
    steps_total = None
    try:
        d = tomli.loads(text)
        steps_total = int(d["time"]["steps"])
        given = d["time"].get("integrator")
        integ = resolved.get("integrator", given)
        L.append(
            f"scene      seed {d['time'].get('seed')}, dt {d['time']['dt']}{tu}, {steps_total} steps, "
            f"integrator {integ}{' (auto)' if given == 'auto' and integ != given else ''}"
        )
        grid = d.get("domain", {}).get("grid")
        if "grid" in resolved:
            grid = "x".join(map(str, resolved["grid"])) + (" (auto)" if grid == "auto" else "")
        method = resolved.get("method", d.get("solver", {}).get("method", "fcm"))
        L.append(f"method     {method}, grid {grid}")
    except Exception:  # a foreign or damaged parameter block: report what is there
        L.append("scene      (stored scene unreadable)")
    for sp in s["species"]:
        L.append(
            f"species    {sp['name']}: {sp['count']} particles, radius {sp.get('radius')}{lu}, "
            f"{sp['frames']} frames, steps {sp['first_step']}..{sp['last_step']}"
        )
    last = max((sp["last_step"] for sp in s["species"] if sp["last_step"] is not None), default=None)
    L += _status_lines(path, s, steps_total, last)
    if s.get("fields"):
        L.append(f"fields     {s['fields']}")
    return "\n".join(L)


def _status_lines(path, s: dict, steps_total, last) -> list[str]:
    """`info`'s status and writer lines: complete, running or resumable, and from where."""
    from .run import WriterLock, checkpoint_path

    L: list[str] = []
    ck = checkpoint_path(path)
    got = "no frames yet" if last is None else f"frames up to step {last}"
    if steps_total:
        got += f" of {steps_total}" + (f" ({100 * last / steps_total:.0f} %)" if last is not None else "")
    alive = WriterLock.held(path) if s.get("open_for_write") else False
    if steps_total is not None and last is not None and last >= steps_total:
        L.append(f"status     complete: {got}")
    elif os.path.exists(ck):
        from .io import checkpoint

        try:
            at = f"checkpoint at step {checkpoint.read(ck)['step']}"
        except (OSError, KeyError, ValueError):
            at = f"checkpoint {ck} unreadable"
        if alive:  # nothing to resume while it runs
            L.append(f"status     running: {got}, last {at} (if it is killed, `squirmsim resume {path}` goes on there)")
        else:
            L.append(f"status     incomplete: {got}, {at}; continue with `squirmsim resume {path}`")
    elif alive:
        L.append(
            f"status     running: {got}, no checkpoint yet (if it is killed before its first one, "
            f"`squirmsim resume {path}` starts it over)"
        )
    else:
        L.append(
            f"status     incomplete: {got}, no checkpoint (killed before the first one, or "
            f"stopped by an error); `squirmsim resume {path}` reruns it from step 0"
        )
    if s.get("open_for_write"):
        L.append(
            "writer     "
            + (
                "a run is writing this file now"
                if alive
                else "the run writing this file was killed (the file is still marked open)"
                if alive is False
                else "the file is marked open for writing: a run is writing it now, or was killed"
            )
        )
    return L
