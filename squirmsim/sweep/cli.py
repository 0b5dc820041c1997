"""`squirmsim sweep`: the click layer over the sweep driver (mounted by squirmsim.cli)."""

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
    when some failed (each is listed with its error), 2 on bad input, 75 stopped by
    SIGTERM or SIGINT (Ctrl-C): the runs going on wrote a checkpoint each, every run can
    be resumed by the same command.
    """
    import signal

    from .clusters import check_cluster_options, main_client
    from .driver import SweepStopped, echo_err, prepare, run_sweep, stop_on_sigterm
    from .plan import SweepError, parse_vary

    def fail(msg, status=2):
        click.echo(f"squirmsim: error: {msg}", err=True)
        sys.exit(status)

    held = {}

    def connect():
        held["client"], held["cluster"], per_run = main_client(workers, scheduler, slurm_jobs)
        return held["client"], per_run

    old_term = stop_on_sigterm()
    try:
        check_cluster_options(workers, scheduler, slurm_jobs)
        parsed = [parse_vary(v) for v in varies]
        prep = prepare(scene, parsed, seeds, out_dir, sets)  # every run's scene, before any worker starts
        res = run_sweep(prep, connect, threads=threads, echo=echo_err)
    except SweepError as e:
        fail(str(e))
    except (KeyboardInterrupt, SweepStopped) as e:  # before any run was started
        what = getattr(e, "signame", "SIGINT")
        fail(f"stopped by {what} before any run started; run the same command again to start the sweep", 75)
    finally:
        old_int = signal.signal(signal.SIGINT, signal.SIG_IGN)  # closing the cluster is not cut short
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        for what in ("client", "cluster"):
            if held.get(what) is not None:
                try:
                    held[what].close()
                except Exception:  # noqa: BLE001 - workers gone already: nothing left to close
                    pass
        signal.signal(signal.SIGTERM, old_term)
        signal.signal(signal.SIGINT, old_int)
    if res.stopped:
        sys.exit(75)
    if not res.ok:
        sys.exit(3)
