"""What every `analyze` subcommand shares: its error handling (one line, exit 2, a new
output folder removed), the TRAJ arguments and pooling options, --until, and the small
formatting helpers. Kept apart from cli.py so that the commands of cli.py and of
transport_cli.py use the same definitions without importing each other."""

from __future__ import annotations

import dataclasses
import functools
import math
import shutil
import warnings
from dataclasses import dataclass
from pathlib import Path

import click
import numpy as np

from ..clierrors import OneLineErrors
from . import tasks
from .pool import SeedPool
from .read import AnalysisError, TrajectoryFile, default_swimmer_species, default_tracer_species


def until_option(f):
    """--until T: drop the frames after T (with --skip: any window of a run, e.g. its halves).
    Goes below the command's pooling options (it amends their `pool` argument)."""

    @functools.wraps(f)
    def wrapper(*args, until, pool, **kwargs):
        return f(*args, pool=dataclasses.replace(pool, until=until), **kwargs)

    return click.option(
        "--until",
        type=click.FloatRange(min=0, min_open=True),
        default=None,
        help="Discard frames after this time, in the files' time unit (default: keep all); "
        "with --skip, e.g. --skip 0 --until T/2 and --skip T/2 compare a run's two halves.",
    )(wrapper)


class AnalyzeError(click.ClickException):
    """One-line error, exit status 2 (bad input, like a usage error)."""

    exit_code = 2

    def show(self, file=None):  # the format of every squirmsim error
        click.echo(f"squirmsim: error: {self.format_message()}", err=True)


class AnalyzeGroup(OneLineErrors):
    """`analyze FILE ...` is `analyze all FILE ...`."""

    def parse_args(self, ctx, args):
        if args and args[0] not in self.commands and not args[0].startswith("-"):
            args = ["all", *args]
        return super().parse_args(ctx, args)


def _check_out(out: Path):
    """-o must be a folder or a path one can create: checked before anything is read,
    computed or printed (a file there made every result print first, then fail)."""
    for p in (out, *out.parents):
        if p.exists():
            if not p.is_dir():
                what = "exists and is not a folder" if p == out else f"is inside {p}, which is a file"
                raise AnalyzeError(f"-o {out}: {what} (analyze writes a folder of tables, figures and summary.json)")
            return


def _errors_as_one_line(f):
    @functools.wraps(f)
    def wrapper(*args, **kwargs):
        out = Path(kwargs.get("out") or "analysis")
        _check_out(out)
        existed = out.exists()
        _NOTES.clear()
        try:
            with warnings.catch_warnings(), np.errstate(all="ignore"):
                # NaN and empty slices are turned into messages, not printed as warnings
                warnings.simplefilter("ignore", RuntimeWarning)
                result = f(*args, **kwargs)
            for note in _NOTES:  # after success only: a failure prints its one line alone
                click.echo(note, err=True)
            return result
        except AnalysisError as exc:
            _remove_if_new(out, existed)
            raise AnalyzeError(str(exc)) from None
        except BaseException:
            _remove_if_new(out, existed)
            raise

    return wrapper


def _remove_if_new(out: Path, existed: bool):
    if not existed and out.is_dir():
        shutil.rmtree(out, ignore_errors=True)


def _warn(what: str, lines):
    for line in lines:
        click.echo(f"{what}: warning: {line}", err=True)


def _species(traj, species):
    """--species, or the obvious one (said on screen), or an error naming the choices."""
    if species:
        return species
    with TrajectoryFile(traj[0]) as t:
        name, why = default_tracer_species(t)
    _NOTES.append(f"species: {name} ({why}; choose another with --species)")
    return name


_NOTES: list[str] = []


def _pm(x, se, units, kind):
    u = units.of(kind)
    err = f" ± {se:.2g}" if math.isfinite(se) else " (no error estimate)"
    return f"{x:.6g}{err}" + (f" {u}" if u else " (scene units)")


def _parse_floats(text: str | None, what: str):
    if text is None:
        return None
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise AnalysisError(f"{what}: expected comma-separated numbers, got {text!r}") from None
    if not values or any(not math.isfinite(v) or v <= 0 for v in values):
        raise AnalysisError(f"{what}: expected positive numbers, got {text!r}")
    return values


def _out_dir(path: str) -> Path:
    out = Path(path)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise AnalysisError(f"cannot create output directory {out}: {exc.strerror}") from None
    return out


def _swimmers(paths, name):
    if name:
        return name
    with TrajectoryFile(paths[0]) as t:
        return default_swimmer_species(t)


@dataclass(frozen=True)
class Pooling:
    """How files are read and pooled: burn-in skipped, errors across tracer blocks or seeds."""

    skip: float = 0.0
    seed_errors: bool = False
    until: float | None = None  # --until, on the commands that offer it (cliopts.until_option)

    def scene(self, traj, species, blocks) -> SeedPool:
        return SeedPool(traj, species, blocks, self.skip, self.seed_errors, self.until)


def pooling_options(f):
    """--skip and --errors, handed to the command as one `pool` argument."""

    @functools.wraps(f)
    def wrapper(*args, skip, errors, **kwargs):
        return f(*args, pool=Pooling(skip, errors == "seeds"), **kwargs)

    wrapper = click.option(
        "--errors",
        type=click.Choice(["blocks", "seeds"]),
        default="blocks",
        show_default=True,
        help="Standard errors from tracer blocks of every file, or across seeds "
        "(one block per file; needs >= 2 files).",
    )(wrapper)
    return click.option(
        "--skip",
        type=click.FloatRange(min=0),
        default=0.0,
        show_default=True,
        help="Discard frames before this time (burn-in), in the files' time unit.",
    )(wrapper)


# Shared options ------------------------------------------------------------------
def traj_args(f, dir_okay=False):
    f = pooling_options(f)
    f = click.argument("traj", nargs=-1, required=True, type=click.Path(dir_okay=dir_okay))(f)
    f = click.option(
        "-o",
        "--out",
        "out",
        default="analysis",
        show_default=True,
        help="Output directory (created; summary.json in it is merged).",
    )(f)
    f = click.option(
        "--species", default=None, help="Tracer species (default: the only species, or the only passive one)."
    )(f)
    f = click.option(
        "--blocks",
        default=8,
        show_default=True,
        type=click.IntRange(1),
        help="Tracer blocks per file for standard errors.",
    )(f)
    f = click.option("--no-figures", is_flag=True, help="Write tables and summary only.")(f)
    return f


def lag_option(f):
    return click.option(
        "--lags",
        default=None,
        help="Comma-separated time lags (multiples of the frame interval). "
        "Default: 3 log-spaced lags up to a quarter of the run.",
    )(f)


def _scene_and_lags(traj, species, blocks, lags, pool=None):
    scene = (pool or Pooling()).scene(traj, _species(traj, species), blocks)
    try:
        values = _parse_floats(lags, "--lags")
        ks = tasks.default_pdf_frame_lags(scene.min_frames) if values is None else scene.frame_lags(values)
    except Exception:
        scene.close()
        raise
    return scene, ks
