"""Mutation testing by hand (issue 22, item 4): plant one bug at a time, run the tests that
ought to catch it, and record whether they do.

    nice -n 10 python benchmarks/mutants.py [--only 1,4,7] [--tree] [--no-baseline]
        [--timeout 600] [--extra tests/test_mutation_gaps.py ...] [--out benchmarks/results/mutants.md]

1. The repository's committed files (`git archive HEAD`) are unpacked into a temporary
   directory, plus the `--extra` files from the working tree (by default the new tests,
   tests/test_mutation_gaps.py). `--tree` copies the working tree instead (its tracked
   files as they are and the untracked ones git does not ignore: uncommitted work, e.g.
   a test file that needs code not yet committed).
2. Baseline: each distinct test selection runs once on the unmutated copy and must pass
   (a selection that fails or selects nothing there says nothing about a mutant). This
   also fills the copy's Numba cache (NUMBA_CACHE_DIR in the temporary directory).
3. Each mutant (the fifteen of the issue, then three probes that survived a first run
   and are killed by tests/test_mutation_gaps.py since) is one exact edit (file, old
   snippet, new snippet); "pattern not found" (the code moved) is reported, never
   guessed at. The edit is made in the copy, the named tests run there with
   `python -m pytest -q -x -p no:cacheprovider`, PYTHONPATH and the working directory
   set to the copy (checked: `squirmsim.__file__` is the copy's), and the file is put
   back with its original time stamp. Each mutant gets its own copy of the baseline
   Numba cache with the mutated module's kernels removed (and those of the modules that
   inline its kernels), so no stale kernel hides the bug.
4. killed (the tests failed: the first failure is named), survived (they passed),
   timeout, or error (pytest could not run: rc 2-5). The table goes to --out.
"""

from __future__ import annotations

import argparse
import io
import os
import re
import shutil
import subprocess
import sys
import tarfile
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PYTEST = [sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider"]


@dataclass
class Mutant:
    name: str
    file: str  # path in the repository; "a|b": the first of these holding the snippet (code that moves)
    old: str
    new: str
    description: str
    tests: list[str]  # pytest arguments: files, node ids, -k expressions
    invalidate: tuple[str, ...] = ()  # further modules whose cached kernels inline this file's
    note: str = ""  # why a survivor is equivalent, benign, or covered elsewhere
    extra_needed: tuple[str, ...] = field(default=())  # test files the selection needs (skipped if absent)


MUTANTS = [
    Mutant(
        "fast-pairs-self-term",
        "squirmsim/fcm/fast_pairs.py",
        "        if self_terms:\n            _add_closed_form(0.0, 0.0, 0.0, q, i, True, terms, C, Cp, Cm)\n"
        "        home = _home_cell(Y, i, box, nc)",
        "        home = _home_cell(Y, i, box, nc)",
        "the cell-list path (sources x particles > DIRECT_SEARCH_PAIRS) drops each forced small particle's self term",
        [
            "tests/test_fast.py::test_correction_continuous_at_contact_and_decays",
            "tests/test_fast.py::test_fast_matches_oracle",
            "tests/test_fast.py::test_pair_corrections_are_needed",
            "tests/test_fast.py::test_fast_matches_full_model",
            "tests/test_fast.py::test_predictor_sees_forced_small_particles",
            "tests/test_engine_contract.py::test_pair_search_direct_or_cell_list",
        ],
        note="survived every test before the engine contract: none crossed DIRECT_SEARCH_PAIRS (500 000 "
        "sources x particles), so the cell-list path never ran. tests/test_engine_contract.py runs both sides "
        "of the threshold",
    ),
    Mutant(
        "contacts-min-image",
        "squirmsim/physics/steric.py",
        "            dd -= b.box * np.floor(dd / b.box + 0.5)\n            keep",
        "            keep",
        "ContactSubsteps' pair filter measures the plain difference, not the minimum image",
        ["tests/test_mutation_gaps.py", "tests/test_barrier.py", "-k", "boundary or pressed"],
    ),
    Mutant(
        "barrier-range-constant",
        "squirmsim/physics/steric.py",
        "    R = rng_factor * s\n    ratio = math.sqrt(r2) / s",
        "    R = 1.1 * s\n    ratio = math.sqrt(r2) / s",
        "the sub-stepped barrier's range is the default 1.1 whatever steric.range says",
        ["tests/test_mutation_gaps.py", "tests/test_barrier.py", "-k", "range or pressed"],
    ),
    Mutant(
        "squirming-B2-sign",
        "squirmsim/physics/squirmers.py",
        "    G = ((4.0 / 3.0) * math.pi * eta * a**2 * B2)",
        "    G = (-(4.0 / 3.0) * math.pi * eta * a**2 * B2)",
        "the B2 mode's forcing G has the wrong sign (pushers made pullers), its self-strain K with it",
        ["tests/test_squirmers.py", "-k", "flow_field or groups"],
    ),
    Mutant(
        "cg-tolerance-x100",
        "squirmsim/fcm/engine.py",
        "CG_TOLERANCE_FACTOR = 10.0",
        "CG_TOLERANCE_FACTOR = 1000.0",
        "the rigidity CG stops at 100x its tolerance",
        ["tests/test_fcm.py", "-k", "rigidity or hard_case"],
    ),
    Mutant(
        "brownian-sqrt2",
        "squirmsim/fcm/noise.py",
        "self.amp = N * math.sqrt(2.0 * self.kT / (V * self.dt))",
        "self.amp = N * math.sqrt(self.kT / (V * self.dt))",
        "the random flow's amplitude loses its sqrt(2): <VV> = (kT/dt) M",
        ["tests/test_brownian.py", "-k", "fdt_free_normalisation or fourier_spectrum_normalisation"],
    ),
    Mutant(
        "drifter-no-drift",
        "squirmsim/integrate/steppers.py",
        "    Ym = Y + 0.5 * dt * V0\n",
        "    Ym = Y + 0.0 * dt * V0\n",
        "the drifter does not move: the corrector is evaluated at Y (Euler-Maruyama, no kT div M)",
        ["tests/test_brownian.py", "-k", "drifter_corrector_gives_thermal_drift"],
    ),
    Mutant(
        "fast-self-mobility-images",
        "squirmsim/fcm/fast.py",
        "mu = (1.0 - 2.8372974794806 * x + 4.0 * x**3)",
        "mu = (1.0 + 4.0 * x**3)",
        "the fast method's small-particle noise uses the unbounded self-mobility (no Hasimoto image sum)",
        ["tests/test_fast.py", "-k", "small_particles_self_diffusion"],
    ),
    Mutant(
        "philox-key-order",
        "squirmsim/rng.py",
        "c0, c1, c2, c3 = (hi1 ^ c1 ^ k0) & _MASK, lo1, (hi0 ^ c3 ^ k1) & _MASK, lo0",
        "c0, c1, c2, c3 = (hi1 ^ c1 ^ k1) & _MASK, lo1, (hi0 ^ c3 ^ k0) & _MASK, lo0",
        "Philox's two key words swapped in the round",
        ["tests/test_rng.py", "-k", "known_answers or reference_layout"],
        invalidate=("noise",),  # noise.draw_colour inlines philox4x32
    ),
    Mutant(
        "resume-step-off-by-one",
        "squirmsim/run.py",
        'sim.set_state(int(st["step"]), st["Y"], st["p"], st["S"])',
        'sim.set_state(int(st["step"]) + 1, st["Y"], st["p"], st["S"])',
        "a resumed run continues one step later than its checkpoint",
        ["tests/test_resume.py", "-k", "signal_interrupt_then_resume"],
    ),
    Mutant(
        "checkpoint-drops-predictor",
        "squirmsim/io/checkpoint.py",
        "for k, v in (predictor or {}).items():",
        "for k, v in {}.items():",
        "checkpoints lose the predictor state (rigidity warm start history, step-averaged barrier force)",
        ["tests/test_resume.py", "-k", "signal_interrupt_then_resume"],
    ),
    Mutant(
        "msd-lag-off-by-one",
        "squirmsim/analysis/msd.py",
        "lags=np.arange(kmax + 1) * scene.frame_dt",
        "lags=np.arange(1, kmax + 2) * scene.frame_dt",
        "the MSD's time lags start at one frame instead of zero",
        ["tests/test_analysis.py", "-k", "msd or ballistic"],
    ),
    Mutant(
        "tail-exponent-sign",
        "squirmsim/analysis/tails.py",
        "exponent=float(-coef[1]),",
        "exponent=float(coef[1]),",
        "the power-law tail's exponent reported with the fitted slope's sign",
        ["tests/test_analysis.py", "-k", "power_law"],
    ),
    Mutant(
        "kurtosis-minus-3",
        "squirmsim/analysis/kurtosis.py",
        "m4.mean(axis=-1) / var.mean(axis=-1) ** 2 - 3.0",
        "m4.mean(axis=-1) / var.mean(axis=-1) ** 2",
        "the kurtosis without its -3 (not excess kurtosis)",
        ["tests/test_analysis.py", "-k", "kurtosis"],
    ),
    Mutant(
        "cells-too-small",
        "squirmsim/fcm/neighbours.py|squirmsim/physics/neighbours.py",
        "n = np.maximum(1.0, np.floor(np.asarray(box, float) / reach))",
        "n = np.maximum(1.0, np.floor(2.0 * np.asarray(box, float) / reach))",
        "the cell list's cells are half the reach: pairs two cells apart are missed",
        ["tests/test_neighbours.py"],
        invalidate=("steric", "fast_pairs", "placement"),  # they inline neighbours' _min_image
    ),
    # probes beyond the fifteen: survivors of a first run, killed by tests/test_mutation_gaps.py since
    Mutant(
        "barrier-cutoff-constant",
        "squirmsim/physics/steric.py",
        "self.cutoff = self.range * 2.0 * self.a_ref",
        "self.cutoff = 1.1 * 2.0 * self.a_ref",
        "the neighbour search's cut-off ignores steric.range (pairs of the largest particles beyond 1.1 missed)",
        ["tests/test_mutation_gaps.py", "tests/test_barrier.py", "-k", "range or pressed"],
    ),
    Mutant(
        "contacts-moved-velocity",
        "squirmsim/physics/steric.py",
        "            moved[idx] = (out[idx] - Y[idx]) / dt\n",
        "            moved[idx] = V[idx]\n",
        "the velocity ContactSubsteps returns (the trajectory file's) is the solve's, not the one that moved the pair",
        ["tests/test_mutation_gaps.py", "tests/test_barrier.py", "-k", "boundary or pressed"],
    ),
    Mutant(
        "contacts-no-approach-margin",
        "squirmsim/physics/steric.py",
        "< b.range * s + 2.0 * vmax * dt + 0.05 * b.radii.min()",
        "< b.range * s + 0.05 * b.radii.min()",
        "the pair filter drops its margin for the step's motion: a pair entering the range is not sub-stepped",
        ["tests/test_mutation_gaps.py", "tests/test_barrier.py", "-k", "entering or pressed"],
    ),
]


def _git(*args) -> bytes:
    return subprocess.run(["git", "-C", str(REPO), *args], check=True, capture_output=True).stdout


def unpack_head(dest: Path, extra: list[str]) -> list[str]:
    """HEAD's tracked files into dest, plus the extra working-tree files that exist."""
    with tarfile.open(fileobj=io.BytesIO(_git("archive", "HEAD"))) as t:
        t.extractall(dest, filter="data")
    copied = []
    for rel in extra:
        src = REPO / rel
        if src.exists():
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / rel)
            copied.append(rel)
    return copied


def copy_tree(dest: Path) -> None:
    """The working tree instead: its tracked files as they are now and the untracked ones git
    does not ignore (another engineer's uncommitted work included)."""
    names = _git("ls-files", "-z", "--cached", "--others", "--exclude-standard").split(b"\0")
    for rel in sorted({n.decode() for n in names if n}):
        src = REPO / rel
        if src.is_file():
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / rel)


def env_for(src: Path, cache: Path) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(src)
    env["NUMBA_CACHE_DIR"] = str(cache)
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    env.pop("NUMBA_DISABLE_JIT", None)
    return env


def check_import(src: Path, env: dict) -> None:
    out = subprocess.run(
        [sys.executable, "-c", "import squirmsim; print(squirmsim.__file__)"],
        cwd=src,
        env=env,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    if not Path(out).resolve().is_relative_to(src.resolve()):
        raise SystemExit(f"the subprocess imports squirmsim from {out}, not from the copy {src}")


def run_tests(src: Path, env: dict, tests: list[str], timeout: float):
    """(status, first failure or message, seconds)."""
    t0 = time.perf_counter()
    try:
        p = subprocess.run(PYTEST + tests, cwd=src, env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return "timeout", f"over {timeout:.0f} s", time.perf_counter() - t0
    dt = time.perf_counter() - t0
    text = p.stdout + p.stderr
    if p.returncode == 0:
        return "survived", "", dt
    if p.returncode == 1:
        m = re.search(r"^(?:FAILED|ERROR) (\S+)", text, re.M)
        return "killed", m.group(1) if m else "(failure not named)", dt
    tail = " ".join(text.strip().splitlines()[-2:])[-200:]
    return "error", f"pytest rc {p.returncode}: {tail}", dt


def drop_cached(cache: Path, modules) -> None:
    """Remove the cached kernels of the named modules (files '<module>.<function>-...')."""
    for mod in modules:
        for f in cache.rglob(f"{mod}.*"):
            if f.suffix in (".nbi", ".nbc"):
                f.unlink()


def selection(m: Mutant, src: Path) -> list[str]:
    """The mutant's pytest arguments, with the optional test files that the copy holds first."""
    return [f for f in m.extra_needed if (src / f).exists()] + list(m.tests)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", default="", help="comma-separated mutant numbers (1-based) or names")
    ap.add_argument("--no-baseline", action="store_true", help="skip the unmutated runs (and the warm cache)")
    ap.add_argument("--timeout", type=float, default=600.0, help="seconds per pytest run")
    ap.add_argument(
        "--extra",
        nargs="*",
        default=["tests/test_mutation_gaps.py"],
        help="working-tree files copied over HEAD's (those that exist)",
    )
    ap.add_argument(
        "--tree",
        action="store_true",
        help="mutate a copy of the working tree (tracked and untracked files) instead of HEAD",
    )
    ap.add_argument("--out", default=str(REPO / "benchmarks" / "results" / "mutants.md"))
    ap.add_argument("--keep", action="store_true", help="keep the temporary copy")
    args = ap.parse_args(argv)

    chosen = list(enumerate(MUTANTS, 1))
    if args.only:
        want = set(args.only.split(","))
        chosen = [(i, m) for i, m in chosen if str(i) in want or m.name in want]

    t_start = time.perf_counter()
    tmp = Path(tempfile.mkdtemp(prefix="squirmsim-mutants-"))
    src = tmp / "src"
    src.mkdir()
    base_cache = tmp / "numba-base"
    base_cache.mkdir()
    try:
        commit = _git("rev-parse", "--short", "HEAD").decode().strip()
        if args.tree:
            copy_tree(src)
            copied = []
            commit = f"the working tree (uncommitted changes included) over {commit}"
        else:
            copied = unpack_head(src, args.extra)
            commit = f"HEAD {commit}"
        print(f"{commit} copied into {src}; extra files: {', '.join(copied) or 'none'}", flush=True)
        env = env_for(src, base_cache)
        check_import(src, env)

        baseline = {}
        if not args.no_baseline:
            for _, m in chosen:
                key = tuple(selection(m, src))
                if key in baseline:
                    continue
                status, why, dt = run_tests(src, env, list(key), args.timeout)
                baseline[key] = (status, why, dt)
                ok = "passes" if status == "survived" else f"FAILS ({status}: {why})"
                print(f"baseline {' '.join(key)}: {ok}, {dt:.1f} s", flush=True)

        rows = []
        for i, m in chosen:
            candidates = [src / f for f in m.file.split("|")]
            path = next((c for c in candidates if c.exists() and c.read_text().count(m.old) == 1), candidates[0])
            original = path.read_text() if path.exists() else ""
            count = original.count(m.old)
            tests = selection(m, src)
            base = baseline.get(tuple(tests))
            if count != 1:
                found = "pattern not found" if count == 0 else f"pattern found {count} times"
                rows.append((i, m, found, "", 0.0, tests, m.file))
                print(f"[{i}] {m.name}: {found} in {m.file}", flush=True)
                continue
            if base is not None and base[0] != "survived":
                rows.append((i, m, "baseline fails", base[1], 0.0, tests, path.relative_to(src).as_posix()))
                print(f"[{i}] {m.name}: skipped, its tests fail unmutated", flush=True)
                continue
            cache = tmp / f"numba-{i}"
            shutil.copytree(base_cache, cache)
            drop_cached(cache, (path.stem, *m.invalidate))
            menv = env_for(src, cache)
            pristine = tmp / "pristine"
            shutil.copy2(path, pristine)
            st = os.stat(path)
            try:
                path.write_text(original.replace(m.old, m.new))
                os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000_000))  # a new stamp for Numba
                check_import(src, menv)
                status, why, dt = run_tests(src, menv, tests, args.timeout)
            finally:
                shutil.copy2(pristine, path)  # the original text and time stamp
                shutil.rmtree(cache, ignore_errors=True)
            rows.append((i, m, status, why, dt, tests, path.relative_to(src).as_posix()))
            print(f"[{i}] {m.name}: {status} {why} ({dt:.1f} s)", flush=True)
        total = time.perf_counter() - t_start
    finally:
        if args.keep:
            print(f"kept {tmp}")
        else:
            shutil.rmtree(tmp, ignore_errors=True)

    write_table(Path(args.out), rows, commit, copied, baseline, total, args)
    killed = sum(r[2] == "killed" for r in rows)
    print(f"{killed}/{len(rows)} killed in {total:.0f} s; table in {args.out}")
    return 0


# What the mutants' tests showed beyond the mutants: real behaviour, recorded as a strict xfail.
FINDINGS = [
    "ContactSubsteps sized each sub-step by the stiffness of the pairs within range + 0.05 only "
    "(squirmsim/physics/steric.py, `_substep_forces`): a pair the filter lists (its margin covers the step's "
    "motion) but that starts beyond that band had rate 0, so its first sub-step was the whole remaining dt and "
    "the midpoint landed inside the barrier. Two unit spheres 0.075 (a_i + a_j) beyond the range, closing 0.8 "
    "radii a step (the preflight allows 1; dt*rate = 74): thrown apart to r = 3.43 instead of stopping at the "
    "force balance r = 2.07 (closing 0.4 a step from 0.055-0.075 beyond: into the barrier to r = 2.01-1.96, "
    "below the balance). Fixed: a sub-step ends no later than such a pair reaches the range (`_entry_time`); "
    "held by tests/test_mutation_gaps.py::test_pair_from_beyond_the_stiffness_band_is_resolved (5 cases, each "
    "failing without the fix).",
]


def write_table(out: Path, rows, commit, copied, baseline, total, args) -> None:
    out.parent.mkdir(parents=True, exist_ok=True)
    lines = [
        "# Mutants (benchmarks/mutants.py)",
        "",
        f"{commit}, extra files from the working tree: {', '.join(copied) or 'none'}. "
        f"Command: `nice -n 10 python benchmarks/mutants.py{' --tree' if args.tree else ''}"
        f"{' --only ' + args.only if args.only else ''}`; "
        f"total {total:.0f} s (baseline runs included: {'no' if args.no_baseline else 'yes'}).",
        "",
        f"{sum(r[2] == 'killed' for r in rows)} of {len(rows)} killed.",
        "",
        "| # | mutant | edit | tests run | result | killed by | s | note |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for i, m, status, why, dt, run, where in rows:
        tests = " ".join(run).replace("|", "\\|")
        killer = why.replace("|", "\\|") if status == "killed" else ""
        note = m.note if status != "killed" else ""
        if status not in ("killed", "survived"):
            note = (why + "; " + note).strip("; ")
        edit = f"`{where}`: {m.description}"
        lines.append(f"| {i} | {m.name} | {edit} | `{tests}` | **{status}** | {killer} | {dt:.0f} | {note} |")
    lines += ["", "Findings:", ""] + [f"- {f}" for f in FINDINGS]
    if baseline:
        lines += ["", "Baseline (unmutated copy, which also fills the Numba cache):", ""]
        for key, (status, why, dt) in baseline.items():
            lines.append(f"- `{' '.join(key)}`: {'passes' if status == 'survived' else status + ' ' + why}, {dt:.0f} s")
    out.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    sys.exit(main())
