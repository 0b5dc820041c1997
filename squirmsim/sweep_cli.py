"""`squirmsim sweep`: the click layer over squirmsim.sweep (mounted by squirmsim.cli)."""

from __future__ import annotations

import sys

import click


@click.command("sweep")
@click.argument("scene", type=click.Path(dir_okay=False))
@click.option(
    "--vary",
    "varies",
    multiple=True,
    metavar="KEY=V1,V2,...",
    help="A scene key and its values (TOML values, as --set); repeat for a Cartesian product.",
)
@click.option("--seeds", default=1, show_default=True, type=int, help="Seeds per combination: time.seed + 0 .. N-1.")
@click.option("-o", "--output", "out_dir", required=True, help="Sweep folder: one trajectory per run, sweep.json.")
@click.option("--set", "sets", multiple=True, metavar="KEY=VALUE", help="Override a scene key for every run.")
@click.option(
    "--workers",
    type=int,
    default=None,
    help="Local worker processes, one run each at a time (default 1); each run gets cores // workers threads.",
)
@click.option(
    "--threads",
    type=click.IntRange(1),
    default=None,
    help="Threads per run (default: the host's cores over the runs it executes at once).",
)
@click.option(
    "--scheduler",
    default=None,
    metavar="ADDRESS",
    help="Use the workers of an existing Dask scheduler (tcp://host:port) instead of a local cluster.",
)
@click.option(
    "--slurm",
    "slurm_jobs",
    type=click.IntRange(0),
    default=None,
    metavar="JOBS",
    help="Run on Slurm through dask-jobqueue (settings: dask config jobqueue.slurm), JOBS batch jobs.",
)
def sweep_cmd(scene, varies, seeds, out_dir, sets, workers, threads, scheduler, slurm_jobs):
    """Run SCENE over the product of --vary values and --seeds seeds, on Dask.

    Idempotent: run the same command again to skip complete runs, resume interrupted ones
    from their checkpoints and retry failed ones. Exit status 0 when every run is done, 3
    when some failed (each is listed with its error), 2 on bad input.
    """
    from .sweep import (
        SweepError,
        check_cluster_options,
        echo_err,
        main_client,
        parse_vary,
        prepare,
        run_sweep,
    )

    def fail(msg, status=2):
        click.echo(f"squirmsim: error: {msg}", err=True)
        sys.exit(status)

    held = {}

    def connect():
        held["client"], held["cluster"], per_run = main_client(workers, scheduler, slurm_jobs)
        return held["client"], per_run

    try:
        check_cluster_options(workers, scheduler, slurm_jobs)
        parsed = [parse_vary(v) for v in varies]
        prep = prepare(scene, parsed, seeds, out_dir, sets)  # every run's scene, before any worker starts
        res = run_sweep(prep, connect, threads=threads, echo=echo_err)
    except SweepError as e:
        fail(str(e))
    except KeyboardInterrupt:
        fail(f"interrupted; run the same command again to continue the sweep in {out_dir}", 130)
    finally:
        for what in ("client", "cluster"):
            if held.get(what) is not None:
                held[what].close()
    if not res.ok:
        sys.exit(3)
