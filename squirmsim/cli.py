"""Command line: a thin click layer over scene, model, run, io and analysis.

Exit status: 0 done; 2 bad input (one line naming the key or file); 3 a run that had to
stop (overlap, non-finite values: frames so far are kept); 75 interrupted by SIGTERM or
SIGINT after writing a checkpoint (continue with --resume).
"""

from __future__ import annotations

import math
import os
import sys
import time

import click

from . import __version__
from .clierrors import OneLineErrors
from .clierrors import fail as _fail

# The library names its arguments (resume=True); the user of the CLI typed flags.
_FLAG_KEYS = {"resume": "--resume", "overwrite": "--overwrite", "overrides": "--set"}


def _says(e) -> str:
    """A SceneError in the CLI's words."""
    key = _FLAG_KEYS.get(e.key, e.key)
    problem = e.problem.replace("overwrite=True", "--overwrite").replace("resume=True", "--resume")
    return f"{key}: {problem}" if key else problem


class _Progress:
    """A live bar on a terminal, a one-line status every `period` seconds otherwise."""

    def __init__(self, total_from: int, steps: int, period: float = 10.0):
        self.t0 = time.perf_counter()
        self.first = total_from
        self.steps = steps
        self.tty = sys.stderr.isatty()
        self.period = period
        self.last = self.t0

    def __call__(self, n, steps, info):
        now = time.perf_counter()
        if not self.tty and now - self.last < self.period and n < steps:
            return
        if self.tty and now - self.last < 0.2 and n < steps:
            return
        self.last = now
        done = n - self.first
        rate = done / max(now - self.t0, 1e-9)
        eta = (steps - n) / rate if rate > 0 else math.inf
        cg = info.get("cg", 0)
        if self.tty:
            w = 30
            fill = int(w * n / max(steps, 1))
            click.echo(
                f"\r[{'#' * fill}{'.' * (w - fill)}] {n}/{steps}  {rate:.2f} steps/s  ETA {_hms(eta)}  CG {cg}   ",
                err=True,
                nl=False,
            )
            if n >= steps:
                click.echo("", err=True)
        else:
            click.echo(
                f"step {n}/{steps} ({100 * n / max(steps, 1):.0f}%)  {rate:.2f} steps/s  "
                f"ETA {_hms(eta)}  CG iterations {cg}",
                err=True,
            )


def _hms(s):
    if not math.isfinite(s):
        return "--:--"
    s = int(s)
    return f"{s // 3600:d}:{s % 3600 // 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60:02d}:{s % 60:02d}"


def _load(scene_path, sets, output=None):
    from .scene import load_scene
    from .scene_types import SceneError

    sets = list(sets)
    if output:
        sets.append(f"output.path={_toml_str(output)}")
    try:
        sc = load_scene(scene_path, sets)
    except SceneError as e:
        _fail(_says(e))
    except KeyboardInterrupt:  # placing many particles can take a while
        _fail("interrupted while reading the scene; nothing was written", 130)
    for note in sc.notes:
        click.echo(f"squirmsim: note: {note}", err=True)
    return sc


def _toml_str(s):
    return '"' + str(s).replace("\\", "\\\\").replace('"', '\\"') + '"'


@click.group(cls=OneLineErrors, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="squirmsim")
def main():
    """Brownian tracers in squirmer suspensions by the force-coupling method."""


def _in_resume_terms(e, traj) -> str:
    """`resume TRAJ` answers in its own terms, not in those of `run --resume`."""
    msg = e.problem if e.key == "resume" else _says(e)
    msg = msg.replace(
        "start again with overwrite=True", "start it again with `squirmsim run SCENE -o " + str(traj) + " --overwrite`"
    )
    msg = msg.replace("overwrite=True", "--overwrite")
    return msg if msg.startswith(str(traj)) else f"{traj}: {msg}"


def _execute(scene, path=None, overwrite=False, resume=False, resume_cmd=False):
    from .io.h5md import WriteFailed
    from .run import EXIT_INTERRUPTED, RunError, run
    from .scene_types import SceneError

    _announce_compile(scene, path, overwrite, resume)
    first = {"n": None}

    def progress(n, steps, info):
        if first["n"] is None:
            first["n"] = _Progress(n - 1, steps)
        first["n"](n, steps, info)

    try:
        res = run(scene, path=path, overwrite=overwrite, resume=resume, progress=progress)
    except SceneError as e:
        _fail(_in_resume_terms(e, path) if resume_cmd else _says(e))
    except RunError as e:
        _fail(str(e), 3)
    except WriteFailed as e:  # disk full during a frame: complete frames kept, resume later
        # exit at once: HDF5's own cleanup would retry the failed flush on the way out
        click.echo(f"squirmsim: error: {e}", err=True)
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(3)
    except OSError as e:
        _fail(f"{e.filename or ''}: {e.strerror or e}".lstrip(": "))
    except KeyboardInterrupt:  # before the run's own SIGINT handling was in place
        _fail("interrupted before the run started; nothing was written", 130)
    st = res.stats
    if res.interrupted:
        if first["n"] is not None and first["n"].tty:
            click.echo("", err=True)  # end the progress bar's line
        click.echo(
            f"interrupted at step {res.step} of {scene.time.steps}: checkpoint {res.checkpoint}; "
            f"continue with `squirmsim resume {res.path}`",
            err=True,
        )
        sys.exit(EXIT_INTERRUPTED)
    avg = st["cg_iterations_sum"] / max(st["evaluations"], 1)
    how = ""
    if resume:
        how = (
            f" ({_no_checkpoint_reason(res.path)}: rerun from step 0)"
            if res.resumed_without_checkpoint
            else f" (resumed at step {res.start_step})"
        )
    click.echo(
        f"wrote {res.path}{how}: {res.frames} frames, {res.steps_done} steps in {res.wall_s:.1f} s "
        f"({res.steps_done / max(res.wall_s, 1e-9):.2f} steps/s, {st['integrator']}, "
        f"CG iterations mean {avg:.1f} max {st['cg_iterations_max']})"
    )


def _on_terminal() -> bool:
    return sys.stderr.isatty()


def _announce_compile(scene, path=None, overwrite=False, resume=False):
    """Say so before the first step when Numba will compile the kernels (a cold cache:
    ~1 min on a first run, which looks like a hang otherwise). On a terminal, as the
    progress bar (a log's stderr stays the status lines and errors it always was), and
    not before a run that will be refused: bad input stays one line."""
    from pathlib import Path

    from . import preflight
    from .report import compile_note
    from .scene_types import SceneError

    if not _on_terminal() or (Path(path or scene.output.path).exists() and not (overwrite or resume)):
        return
    try:
        preflight.check(scene)
    except SceneError:
        return
    note = compile_note()
    if note:
        click.echo(f"squirmsim: {note}", err=True)


_BEFORE_RUN: dict = {}

RUN_EPILOG = """\b
Exit status:
  0   done
  2   bad input (one line naming the key or file; nothing written or overwritten)
  3   a run that had to stop (particles overlapping, non-finite values, the disk full):
      the frames so far are kept
  75  stopped by SIGTERM/SIGINT after writing a checkpoint: continue with
      `squirmsim resume FILE`
"""


def _no_checkpoint_reason(path) -> str:
    frames = _BEFORE_RUN.get(str(path))
    if frames == 0:
        return "killed before its first frame, no checkpoint"
    return "no checkpoint"


def _frames_before(path) -> None:
    """Remember how many frames a file held before it was resumed (for the message)."""
    from .io.h5md import open_trajectory

    try:
        with open_trajectory(path) as t:
            _BEFORE_RUN[str(path)] = t.n_frames()
    except (OSError, KeyError, ValueError):
        pass


@main.command("run", epilog=RUN_EPILOG)
@click.argument("scene", type=click.Path(dir_okay=False))
@click.option(
    "-o",
    "--output",
    metavar="FILE",
    help="Trajectory file. Default: the scene's output.path, else SCENE's name with .h5 (in the current directory).",
)
@click.option(
    "--set", "sets", multiple=True, metavar="KEY=VALUE", help="Override a scene key, e.g. time.steps=100 (repeatable)."
)
@click.option("--overwrite", is_flag=True, help="Replace an existing output file.")
@click.option("--resume", is_flag=True, help="Continue an interrupted run from its checkpoint.")
def run_cmd(scene, output, sets, overwrite, resume):
    """Run SCENE (a TOML scene file) and write an H5MD trajectory."""
    if resume and overwrite:
        _fail("--resume continues the output and --overwrite replaces it: give one of them")
    sc = _load(scene, sets, output)
    if resume:
        _frames_before(output or sc.output.path)
    _execute(sc, overwrite=overwrite, resume=resume)


@main.command("resume")
@click.argument("traj", type=click.Path(dir_okay=False))
def resume_cmd(traj):
    """Continue the interrupted run that writes TRAJ, from its stored scene and checkpoint."""
    from pathlib import Path

    from .run import read_for_resume
    from .scene import parse_scene
    from .scene_types import SceneError

    if not Path(traj).is_file():
        _fail(f"{traj}: no such trajectory")
    from .io.h5md import NotReadable

    try:
        text, steps = read_for_resume(traj)
    except SceneError as e:  # a live run holds it
        _fail(_in_resume_terms(e, traj))
    except NotReadable as e:  # not HDF5, not a squirmsim trajectory, or damaged: it says which
        _fail(str(e))
    except (OSError, KeyError, ValueError) as e:
        _fail(f"{traj}: cannot read trajectory ({e})")
    try:
        sc = parse_scene(text, source=traj, base_dir=Path(traj).parent)
    except SceneError as e:
        _fail(f"{traj}: stored scene: {_says(e)}")
    _BEFORE_RUN[str(traj)] = len(steps)
    _execute(sc, path=traj, resume=True, resume_cmd=True)


@main.command("validate")
@click.argument("scene", type=click.Path(dir_okay=False))
@click.option(
    "--set",
    "sets",
    multiple=True,
    metavar="KEY=VALUE",
    help='Override a scene key as `run --set` does, e.g. solver.method="fast" (repeatable).',
)
@click.option(
    "--timing/--no-timing",
    default=True,
    help="Take a few steps of the scene to measure the cost per step and the peak memory (default: on).",
)
def validate_cmd(scene, sets, timing):
    """Check SCENE and report what it resolves to, what it needs and what a step costs.

    Writes nothing. Exit status 0, or 2 with one line naming the bad key."""
    from .report import describe
    from .scene_types import SceneError

    sc = _load(scene, sets)
    if timing:
        _announce_compile(sc, overwrite=True)
    try:
        click.echo(describe(sc, timing=timing))
    except SceneError as e:
        _fail(_says(e))


@main.command("info")
@click.argument("traj", type=click.Path(dir_okay=False))
def info_cmd(traj):
    """What a trajectory file holds, whether its run is complete, and how to resume it."""
    from pathlib import Path

    from .io.h5md import NotReadable
    from .report import trajectory_info

    if not Path(traj).is_file():
        _fail(f"{traj}: no such trajectory")
    try:
        click.echo(trajectory_info(traj))
    except NotReadable as e:  # not HDF5, not a squirmsim trajectory, or damaged: it says which
        _fail(str(e))
    except (OSError, KeyError, ValueError) as e:
        from .io.h5md import is_open_for_write

        try:
            marked = is_open_for_write(traj)
        except OSError:
            marked = False
        if marked:
            from .run import WriterLock

            if WriterLock.held(traj):
                _fail(
                    f"{traj}: a run is writing it and has it open outside SWMR mode for a moment "
                    f"(opening it, cutting it back); try again"
                )
            _fail(
                f"{traj}: marked open for writing by a run that was killed while opening it or "
                f"cutting it back, and unreadable until that mark is cleared: `squirmsim resume "
                f"{traj}` clears it and continues (or: h5clear -s {traj})"
            )
        _fail(f"{traj}: not a readable squirmsim trajectory ({e})")


def _mount_analysis():
    try:
        from .analysis.cli import analyze
    except ImportError as e:  # pragma: no cover - only if the analysis layer is broken
        why = str(e)  # `e` is unbound once the except clause ends

        @main.command("analyze")
        def analyze():
            _fail(f"analysis unavailable: {why}")

        return
    main.add_command(analyze, "analyze")


_mount_analysis()


def _mount_sweep():
    from .sweep.cli import sweep_cmd

    main.add_command(sweep_cmd, "sweep")


_mount_sweep()

if __name__ == "__main__":  # pragma: no cover
    main()
