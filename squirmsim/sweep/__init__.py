"""Parameter sweeps on Dask distributed: values × seeds, one trajectory per run.

A sweep is the Cartesian product of ``--vary KEY=V1,V2,...`` values times ``--seeds N``
seeds (``time.seed`` + 0 .. N-1), each run one H5MD file in the sweep folder, named from
its values and seed. The files are the state: a run whose file is complete is skipped, an
incomplete one continues from its checkpoint through `squirmsim.run.run` (``resume=True``,
bit-identical to an uninterrupted run), a missing one starts. So the same command,
started again after anything (a crash, ``kill -9``, a lost node, SIGTERM), finishes the
sweep and redoes no step that a checkpoint holds. ``DIR/sweep.json`` records every run's
values, seed, path, status, wall time and attempts; it is rewritten (atomically) as runs
finish.

Runs are Dask tasks (`task.execute_run`): on a LocalCluster of worker processes by
default, on any existing scheduler (many machines sharing the sweep folder), or on Slurm
through dask-jobqueue (`clusters`). Each run uses ``cores // runs sharing the host``
threads (`hosts`), so a host is filled and not oversubscribed. A run that fails reports
its error and the others go on.

Modules, in the order they build on each other: `plan` (values × seeds → runs),
`record` (sweep.json), `hosts`, `clusters`, `task` (one run on a worker), `driver`
(`prepare`, `run_sweep`), `cli` (``squirmsim sweep``). This package exports the API that
scripts use.
"""

from .clusters import local_cluster, main_client, slurm_cluster, slurm_threads_per_run
from .driver import Prepared, Progress, SweepResult, SweepStopped, prepare, run_sweep
from .hosts import host_cores
from .plan import RunSpec, SweepError, load_run_scene, parse_vary, plan, split_values
from .record import SWEEP_JSON, read_record, utc_now
from .task import execute_run

__all__ = [
    "SWEEP_JSON",
    "Prepared",
    "Progress",
    "RunSpec",
    "SweepError",
    "SweepResult",
    "SweepStopped",
    "execute_run",
    "host_cores",
    "load_run_scene",
    "local_cluster",
    "main_client",
    "parse_vary",
    "plan",
    "prepare",
    "read_record",
    "run_sweep",
    "slurm_cluster",
    "slurm_threads_per_run",
    "split_values",
    "utc_now",
]
