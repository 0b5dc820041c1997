"""Where the runs of a sweep execute: a local cluster, an existing scheduler, Slurm."""

from __future__ import annotations

import os
import signal

from .hosts import host_cores
from .plan import WAIT_TIMEOUT, SweepError


def quiet_workers() -> None:
    """Dask settings for workers that run squirmsim: no statistical profiler (its thread
    holds our frames, and with them HDF5 objects, at random moments; see execute_run)."""
    import dask

    dask.config.set({"distributed.worker.profile.enabled": False})
    os.environ["DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED"] = "False"


def local_cluster(workers: int):
    """Worker processes on this machine, one run at a time each, on loopback only."""
    import logging

    from distributed import LocalCluster

    quiet_workers()
    # The worker processes ignore SIGINT and SIGTERM (a Ctrl-C reaches the whole process
    # group, a cancelled Slurm job every process of it): the driver stops their runs with a
    # checkpoint each (`task.stop_runs`), then closes them. Ignored signals are
    # inherited by the processes started meanwhile.
    ignored = {}
    try:
        for s in (signal.SIGINT, signal.SIGTERM):
            try:
                ignored[s] = signal.signal(s, signal.SIG_IGN)
            except ValueError:  # not the main thread: the workers keep the default
                pass
        return LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            scheduler_port=0,
            dashboard_address=None,
            silence_logs=logging.ERROR,
        )
    finally:
        for s, h in ignored.items():
            signal.signal(s, h)


def slurm_cluster(jobs: int, **overrides):
    """A dask-jobqueue SLURMCluster configured from dask's ``jobqueue.slurm`` settings
    (e.g. ~/.config/dask/jobqueue.yaml; docs/sweep.md), scaled to ``jobs`` batch jobs."""
    try:
        from dask_jobqueue import SLURMCluster
    except ImportError:
        raise SweepError("--slurm needs dask-jobqueue: pip install 'squirmsim[slurm]'") from None
    import dask

    quiet_workers()
    prologue = overrides.pop("job_script_prologue", None)
    if prologue is None:
        prologue = dask.config.get("jobqueue.slurm.job-script-prologue", None) or []
    prologue = [*prologue, "export DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED=False"]
    extra = overrides.pop("worker_extra_args", None)
    if extra is None:
        extra = dask.config.get("jobqueue.slurm.worker-extra-args", None) or []
    # one run at a time per worker process (the last --nthreads wins); the run itself
    # takes the process's share of the job's cores (threads_per_run)
    extra = [*extra, "--nthreads", "1"]
    cluster = SLURMCluster(job_script_prologue=prologue, worker_extra_args=extra, **overrides)
    if jobs:
        cluster.scale(jobs=jobs)
    return cluster


def slurm_threads_per_run(cluster) -> int | None:
    """A job's cores over its worker processes: the threads of each run on Slurm."""
    job = getattr(cluster, "_dummy_job", None)
    try:
        return max(1, int(job.worker_cores) // int(job.worker_processes))
    except (AttributeError, TypeError, ValueError):
        return None  # then each worker counts the runs sharing its host


def check_cluster_options(workers: int | None, scheduler: str | None, slurm: int | None) -> None:
    if scheduler is not None and slurm is not None:
        raise SweepError("--scheduler and --slurm: give one of them")
    if workers is not None and (scheduler is not None or slurm is not None):
        raise SweepError(
            "--workers: only for the local cluster (the workers of --scheduler or --slurm are set up there)"
        )
    if workers is not None and workers < 1:
        raise SweepError(f"--workers: must be >= 1, got {workers}")


def main_client(workers: int | None, scheduler: str | None, slurm: int | None, connect_timeout: float = 60.0):
    """(client, cluster or None, threads per run or None = per host at the workers)."""
    from distributed import Client

    check_cluster_options(workers, scheduler, slurm)
    if scheduler:
        try:
            client = Client(scheduler, timeout=connect_timeout)
        except (OSError, *WAIT_TIMEOUT) as e:
            raise SweepError(f"--scheduler {scheduler}: cannot connect ({e})") from None
        try:
            client.wait_for_workers(1, timeout=connect_timeout)
        except WAIT_TIMEOUT:
            client.close()
            raise SweepError(f"--scheduler {scheduler}: no worker joined within {connect_timeout:.0f} s") from None
        return client, None, None
    if slurm is not None:
        cluster = slurm_cluster(slurm)
        return Client(cluster), cluster, slurm_threads_per_run(cluster)
    n = 1 if workers is None else workers
    cluster = local_cluster(n)
    return Client(cluster), cluster, max(1, host_cores() // n)
