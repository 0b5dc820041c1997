"""Parameter sweeps on Dask distributed: values × seeds, one trajectory per run.

A sweep is the Cartesian product of ``--vary KEY=V1,V2,...`` values times ``--seeds N``
seeds (``time.seed`` + 0 .. N-1), each run one H5MD file in the sweep folder, named from
its values and seed. The files are the state: a run whose file is complete is skipped, an
incomplete one continues from its checkpoint through `squirmsim.run.run` (``resume=True``,
bit-identical to an uninterrupted run), a missing one starts. So the same command,
started again after anything (a crash, ``kill -9``, a lost node), finishes the sweep and
redoes no step that a checkpoint holds. ``DIR/sweep.json`` records every run's values,
seed, path, status, wall time and attempts; it is rewritten (atomically) as runs finish.

Runs are Dask tasks (`execute_run`): on a LocalCluster of worker processes by default,
on any existing scheduler (many machines sharing the sweep folder), or on Slurm through
dask-jobqueue. Each run uses ``cores // runs sharing the host`` threads, so a host is
filled and not oversubscribed. A run that fails reports its error and the others go on.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import gc
import hashlib
import itertools
import json
import math
import os
import re
import socket
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

SWEEP_JSON = "sweep.json"
# keys a sweep sets itself: varying them would break the naming or the thread rule
RESERVED = {"time.seed": "use --seeds", "output.path": "the sweep names the files",
            "solver.threads": "use --threads (or let the sweep fill each host)"}


class SweepError(ValueError):
    """Bad sweep input: one line naming the option or run."""


# ------------------------------------------------------------------------ the plan

def split_values(text: str) -> list[str]:
    """Top-level comma-separated values: commas inside [...], {...} or quotes do not split."""
    out, depth, quote, cur = [], 0, None, []
    for ch in text:
        if quote:
            cur.append(ch)
            if ch == quote:
                quote = None
            continue
        if ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            out.append("".join(cur).strip())
            cur = []
            continue
        cur.append(ch)
    out.append("".join(cur).strip())
    return out


def toml_value(text: str):
    """The value an override ``key=text`` sets (as `--set` parses it): TOML, else a string."""
    import tomli

    try:
        return tomli.loads(f"v = {text.strip()}")["v"]
    except tomli.TOMLDecodeError:
        return text.strip()


def parse_vary(item: str) -> tuple[str, list[str]]:
    key, sep, text = item.partition("=")
    key = key.strip()
    if not sep or not key or not all(key.split(".")):
        raise SweepError(f"--vary: expected KEY=V1,V2,..., got {item!r}")
    if key in RESERVED:
        raise SweepError(f"--vary {key}: not a sweep parameter ({RESERVED[key]})")
    values = split_values(text)
    if any(v == "" for v in values):
        raise SweepError(f"--vary {key}: empty value in {text!r}")
    if len(set(values)) != len(values):
        raise SweepError(f"--vary {key}: repeated value in {text!r}")
    return key, values


def _labels(keys: list[str]) -> dict[str, str]:
    """Short, unique file-name labels: the last key component, longer where that is ambiguous."""
    labels = {}
    for k in keys:
        parts = k.split(".")
        n = 1
        while n < len(parts) and sum(1 for o in keys if o.split(".")[-n:] == parts[-n:]) > 1:
            n += 1
        labels[k] = ".".join(parts[-n:])
    return labels


def _clean(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9.+-]+", "_", text.strip().strip("\"'")).strip("_") or "_"


@dataclass
class RunSpec:
    name: str
    values: dict           # key -> parsed value
    raw: dict              # key -> value as written on the command line
    seed: int
    path: str              # absolute trajectory path
    overrides: list = field(default_factory=list)

    @property
    def file(self) -> str:
        return os.path.basename(self.path)


def plan(varies: list[tuple[str, list[str]]], seeds: list[int], out_dir) -> list[RunSpec]:
    """Every combination of values times seeds, in a stable order (first --vary slowest)."""
    keys = [k for k, _ in varies]
    if len(set(keys)) != len(keys):
        raise SweepError("--vary: a key is given twice")
    labels = _labels(keys)
    out_dir = Path(out_dir).resolve()
    specs, names = [], {}
    for combo in itertools.product(*[vals for _, vals in varies]):
        raw = dict(zip(keys, combo))
        for seed in seeds:
            parts = [f"{labels[k]}-{_clean(v)}" for k, v in raw.items()] + [f"seed-{seed}"]
            name = "_".join(parts)
            if name in names and names[name] != (raw, seed):
                digest = hashlib.sha1(json.dumps([raw, seed], sort_keys=True).encode()).hexdigest()[:8]
                name = f"{name}_{digest}"
            names[name] = (raw, seed)
            specs.append(RunSpec(name=name, values={k: toml_value(v) for k, v in raw.items()}, raw=raw,
                                 seed=seed, path=str(out_dir / f"{name}.h5"),
                                 overrides=[f"{k}={v}" for k, v in raw.items()]))
    return specs


def load_run_scene(scene_path, sets, spec: RunSpec):
    """The resolved scene of one run: the file, the sweep's --set, its values, its seed and path."""
    from .scene import load_scene

    overrides = list(sets) + spec.overrides + [f"time.seed={spec.seed}", f"output.path={json.dumps(spec.path)}"]
    return load_scene(scene_path, overrides)


# ------------------------------------------------------------------------ one run (a Dask task)

def _scene_key(text: str) -> dict:
    """What fixes a run's results (threads and the output path do not): as `run` compares."""
    import tomli

    d = tomli.loads(text)
    d.get("solver", {}).pop("threads", None)
    d.get("output", {}).pop("path", None)
    return d


def file_state(scene, path) -> tuple[str, str | None]:
    """("new" | "complete" | "incomplete" | "foreign", reason) of a run's trajectory.

    Complete: every step stored, no checkpoint left; foreign: a complete file of another
    scene (never overwritten: the user decides). Anything else continues by resume, which
    checks the scene itself."""
    from .run import checkpoint_path, read_for_resume
    from .scene import scene_to_toml

    p = Path(path)
    if not p.exists():
        return "new", None
    if os.path.exists(checkpoint_path(p)):
        return "incomplete", None
    try:
        stored, steps = read_for_resume(p)
    except Exception:  # noqa: BLE001 - unreadable, marked open by a killed writer, or being written: resume decides
        return "incomplete", None
    if not len(steps) or steps[-1] < scene.time.steps:
        return "incomplete", None
    try:
        same = _scene_key(stored) == _scene_key(scene_to_toml(scene))
    except Exception:  # noqa: BLE001 - an unreadable stored scene matches nothing
        same = False
    if not same:
        return "foreign", (f"{p} is complete but was made from a different scene; remove it "
                           "or sweep into another folder")
    return "complete", None


def host_cores() -> int:
    """Cores this process may use (a Slurm or taskset allocation, not the whole node)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def _host_of(address: str) -> str:
    return address.rsplit(":", 1)[0].split("://")[-1]


def _this_worker_slots(fallback: dict | None) -> tuple[str | None, int]:
    """(host, runs that can execute at once on it): the threads of all workers on this
    worker's host, asked of the scheduler now (workers may have joined since submission)."""
    try:
        from distributed import get_worker
    except ImportError:  # pragma: no cover
        return None, 1
    try:
        w = get_worker()
    except ValueError:  # called outside a worker (tests, serial use)
        return None, 1
    host = _host_of(w.address)
    try:
        from distributed import get_client

        slots = slots_by_host(get_client()).get(host)
    except Exception:  # noqa: BLE001 - no scheduler to ask: the counts of submission
        slots = None
    return host, slots or (fallback or {}).get(host) or w.state.nthreads


def _wait_for_writer(path, timeout_s: float, poll_s: float = 1.0) -> bool:
    """Wait while a live run (e.g. an orphan of a killed sweep) holds the file's writer lock."""
    from .run import WriterLock

    end = time.monotonic() + timeout_s
    while WriterLock.held(path):
        if time.monotonic() > end:
            return False
        time.sleep(poll_s)
    return True


def _checkpoint_step(path) -> int | None:
    """The step a resume of ``path`` starts from: its checkpoint's, or 0 without one."""
    from .io import checkpoint as ckpt
    from .run import checkpoint_path

    cpath = checkpoint_path(path)
    if not os.path.exists(cpath):
        return 0
    try:
        return int(ckpt.read(cpath)["step"])
    except (OSError, KeyError, ValueError):
        return None  # unreadable: resume reports it


def execute_run(scene, path: str, threads: int | None = None, host_slots: dict | None = None,
                lock_wait_s: float = 600.0) -> dict:
    """Run, resume or skip one run; never raises for the run's own failure (it is reported).

    threads: fixed threads per run; else ``cores // slots`` with slots the number of runs
    that can execute at once on this worker's host (asked of the scheduler; ``host_slots``,
    counted at submission, where it cannot be asked)."""
    from .run import RunError, WriterLock, run
    from .scene_types import SceneError

    t0 = time.perf_counter()
    if threads is None:
        host, slots = _this_worker_slots(host_slots)
        threads = max(1, host_cores() // max(1, slots))
    else:
        host = None
    out = {"status": "failed", "error": None, "start_step": None, "step": None, "steps_done": 0,
           "threads": threads, "host": host or socket.gethostname(), "wall_s": 0.0}
    scene = dataclasses.replace(scene, solver=dataclasses.replace(scene.solver, threads=threads))
    try:
        state, why = file_state(scene, path)
        if state == "incomplete" and WriterLock.held(path):
            if not _wait_for_writer(path, lock_wait_s):
                raise SceneError("--resume", f"{path} is still being written by another run after "
                                             f"{lock_wait_s:.0f} s")
            state, why = file_state(scene, path)
        if state == "foreign":
            out["error"] = why
        elif state == "complete":
            out.update(status="done", skipped=True, step=scene.time.steps, start_step=scene.time.steps)
        else:
            out["start_step"] = _checkpoint_step(path) if state == "incomplete" else 0
            try:
                res = run(scene, path=path, resume=state == "incomplete", threads=threads)
            except RuntimeError as e:
                # HDF5 refuses to start SWMR writing while any attribute of the file is still
                # open; a thread of the worker that holds a frame of ours for a moment (the
                # profiler) can keep one alive. Seen once in ~100 runs: free it, go on by resume.
                if "swmr" not in str(e).lower() or isinstance(e, RunError):
                    raise
                gc.collect()
                res = run(scene, path=path, resume=file_state(scene, path)[0] == "incomplete", threads=threads)
            out.update(start_step=res.start_step, step=res.step, steps_done=res.steps_done,
                       frames=res.frames, cg_iterations_max=res.stats.get("cg_iterations_max"))
            if res.interrupted:
                out.update(status="interrupted", error=f"interrupted at step {res.step}: checkpoint written")
            else:
                out["status"] = "done"
    except (SceneError, RunError) as e:
        out["error"] = str(e)
    except Exception as e:  # noqa: BLE001 - a bug or the machine: report it, let the other runs go on
        out["error"] = f"{type(e).__name__}: {e}"
    out["wall_s"] = time.perf_counter() - t0
    return out


# ------------------------------------------------------------------------ clusters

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
    return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                        scheduler_port=0, dashboard_address=None, silence_logs=logging.ERROR)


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


def slots_by_host(client) -> dict:
    """Runs that can execute at once per host: the sum of its workers' threads."""
    slots: dict = {}
    for addr, w in client.scheduler_info(n_workers=-1)["workers"].items():
        host = _host_of(addr)
        slots[host] = slots.get(host, 0) + int(w.get("nthreads", 1))
    return slots


# ------------------------------------------------------------------------ the record

def _now() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")


def read_record(out_dir) -> dict:
    p = Path(out_dir) / SWEEP_JSON
    try:
        return json.loads(p.read_text())
    except (OSError, ValueError):
        return {}


def write_record(out_dir, record: dict) -> None:
    """Atomically: a kill leaves the previous sweep.json or the new one, never half of one."""
    p = Path(out_dir) / SWEEP_JSON
    tmp = p.with_name(f"{p.name}.tmp{os.getpid()}")
    tmp.write_text(json.dumps(record, indent=1, default=str) + "\n")
    os.replace(tmp, p)


def _hms(s: float) -> str:
    if not math.isfinite(s):
        return "--:--"
    s = round(s)
    return f"{s // 3600:d}:{s % 3600 // 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60:02d}:{s % 60:02d}"


class Progress:
    """Runs done/total and an ETA from the rate at which this invocation finishes runs."""

    def __init__(self, total: int, done: int, failed: int, echo: Callable[[str], None]):
        self.total, self.done, self.failed, self.finished = total, done, failed, 0
        self.t0 = time.monotonic()
        self.echo = echo

    def eta(self) -> float:
        left = self.total - self.done - self.failed
        if left == 0:
            return 0.0
        if self.finished == 0:
            return math.inf
        return left * (time.monotonic() - self.t0) / self.finished

    def line(self, running: int) -> str:
        fail = f", {self.failed} failed" if self.failed else ""
        return (f"{self.done}/{self.total} runs done{fail}, {running} in progress, "
                f"{_hms(time.monotonic() - self.t0)} elapsed, ETA {_hms(self.eta())}")

    def run_finished(self, name: str, result: dict, running: int):
        self.finished += 1
        if result["status"] == "done":
            self.done += 1
            start = result.get("start_step") or 0
            what = f"done in {result['wall_s']:.1f} s" + (f" (resumed at step {start})" if start else "")
        else:
            self.failed += 1
            what = f"FAILED: {result.get('error')}"
        self.echo(f"sweep: {name} {what} | {self.line(running)}")


# ------------------------------------------------------------------------ the driver

@dataclass
class SweepResult:
    record: dict
    failed: list  # run entries that did not finish

    @property
    def ok(self) -> bool:
        return not self.failed


@dataclass
class Prepared:
    scene_path: str
    varies: list
    sets: list
    seeds: list
    out_dir: Path
    specs: list
    scenes: dict  # run name -> resolved Scene


def prepare(scene_path, varies: list[tuple[str, list[str]]], seeds: int, out_dir, sets=()) -> Prepared:
    """Plan the runs and resolve every run's scene: bad input is found before anything
    is started or written."""
    from .scene import load_scene
    from .scene_types import SceneError

    out_dir = Path(out_dir)
    if seeds < 1:
        raise SweepError(f"--seeds: must be >= 1, got {seeds}")
    if out_dir.exists() and not out_dir.is_dir():
        raise SweepError(f"-o {out_dir}: not a folder")
    try:
        base = load_scene(scene_path, list(sets))
    except SceneError as e:
        raise SweepError(str(e)) from None
    seed_list = [base.time.seed + i for i in range(seeds)]
    specs = plan(varies, seed_list, out_dir)
    scenes = {}
    for spec in specs:
        try:
            scenes[spec.name] = load_run_scene(scene_path, sets, spec)
        except SceneError as e:
            raise SweepError(f"run {spec.name}: {e}") from None
    return Prepared(str(scene_path), list(varies), list(sets), seed_list, out_dir, specs, scenes)


def run_sweep(prep: Prepared, client, *, threads: int | None = None,
              echo: Callable[[str], None] = print, heartbeat_s: float = 60.0) -> SweepResult:
    """Run the runs of ``prep`` that are not complete on ``client``: a distributed Client,
    or a function returning (client, threads per run or None), called only when some run
    is left to do (a rerun of a complete sweep starts no cluster)."""
    from distributed import wait

    out_dir, specs, scenes, varies = prep.out_dir, prep.specs, prep.scenes, prep.varies
    seeds, sets, seed_list, scene_path = len(prep.seeds), prep.sets, prep.seeds, prep.scene_path
    out_dir.mkdir(parents=True, exist_ok=True)

    previous = {r.get("name"): r for r in read_record(out_dir).get("runs", [])}
    entries = {}
    for spec in specs:
        old = previous.get(spec.name, {})
        entries[spec.name] = {
            "name": spec.name, "values": spec.values, "seed": spec.seed, "path": spec.file,
            "status": "pending", "wall_s": float(old.get("wall_s", 0.0)), "error": None,
            "steps": scenes[spec.name].time.steps, "attempts": list(old.get("attempts", [])),
        }
    record = {"scene": str(Path(scene_path).resolve()), "vary": {k: v for k, v in varies},
              "set": list(sets), "seeds": seed_list, "created": read_record(out_dir).get("created", _now()),
              "updated": _now(), "total": len(specs), "runs": [entries[s.name] for s in specs]}

    todo = []
    for spec in specs:  # complete runs are skipped here, without a task
        state, why = file_state(scenes[spec.name], spec.path)
        e = entries[spec.name]
        if state == "complete":
            e["status"] = "done"
        elif state == "foreign":
            e.update(status="failed", error=why)
        else:
            todo.append(spec)
    already = sum(1 for e in entries.values() if e["status"] == "done")
    prog = Progress(len(specs), already, sum(1 for e in entries.values() if e["status"] == "failed"), echo)
    _summarise(record)
    write_record(out_dir, record)
    echo(f"sweep: {len(specs)} runs ({len(varies)} parameter(s) x {seeds} seed(s)) in {out_dir}: "
         f"{already} complete, {len(todo)} to run" + (f", {prog.failed} failed" if prog.failed else ""))

    if todo:
        if callable(client) and not hasattr(client, "submit"):
            client, per_run = client()
            threads = per_run if threads is None else threads
        slots = slots_by_host(client) if threads is None else None
        futures = {}
        for spec in todo:
            fut = client.submit(execute_run, scenes[spec.name], spec.path, threads, slots,
                                key=f"squirmsim-run-{spec.name}-{os.getpid()}", pure=False)
            futures[fut] = spec
            entries[spec.name]["status"] = "queued"
        write_record(out_dir, record)
        pending = set(futures)
        while pending:
            try:
                done, pending = wait(pending, timeout=heartbeat_s, return_when="FIRST_COMPLETED")
            except TimeoutError:  # nothing finished for a while: say where the sweep is
                echo(f"sweep: {prog.line(len(pending))}")
                continue
            for fut in done:
                spec = futures[fut]
                try:
                    res = fut.result()
                except Exception as exc:  # noqa: BLE001 - the worker died (KilledWorker), or the task could not run
                    res = {"status": "failed", "error": f"{type(exc).__name__}: {exc}", "wall_s": 0.0}
                e = entries[spec.name]
                e["attempts"].append({k: res.get(k) for k in ("start_step", "step", "steps_done", "wall_s",
                                                              "threads", "host", "status")} | {"at": _now()})
                e["wall_s"] += float(res.get("wall_s") or 0.0)
                e["status"] = res["status"] if res["status"] == "done" else "failed"
                e["error"] = res.get("error")
                prog.run_finished(spec.name, res, len(pending))
            record["updated"] = _now()
            _summarise(record)
            write_record(out_dir, record)
    failed = [e for e in record["runs"] if e["status"] != "done"]
    for e in failed:
        echo(f"sweep: FAILED {e['name']}: {e['error']}")
    echo(f"sweep: {len(specs) - len(failed)}/{len(specs)} runs done -> {out_dir / SWEEP_JSON}")
    return SweepResult(record, failed)


def _summarise(record: dict) -> None:
    runs = record["runs"]
    record["done"] = sum(1 for r in runs if r["status"] == "done")
    record["failed"] = sum(1 for r in runs if r["status"] == "failed")


def check_cluster_options(workers: int | None, scheduler: str | None, slurm: int | None) -> None:
    if scheduler is not None and slurm is not None:
        raise SweepError("--scheduler and --slurm: give one of them")
    if workers is not None and (scheduler is not None or slurm is not None):
        raise SweepError("--workers: only for the local cluster (the workers of --scheduler or "
                         "--slurm are set up there)")
    if workers is not None and workers < 1:
        raise SweepError(f"--workers: must be >= 1, got {workers}")


def main_client(workers: int | None, scheduler: str | None, slurm: int | None,
                connect_timeout: float = 60.0):
    """(client, cluster or None, threads per run or None = per host at the workers)."""
    from distributed import Client

    check_cluster_options(workers, scheduler, slurm)
    if scheduler:
        try:
            client = Client(scheduler, timeout=connect_timeout)
        except (OSError, TimeoutError) as e:
            raise SweepError(f"--scheduler {scheduler}: cannot connect ({e})") from None
        try:
            client.wait_for_workers(1, timeout=connect_timeout)
        except TimeoutError:
            client.close()
            raise SweepError(f"--scheduler {scheduler}: no worker joined within {connect_timeout:.0f} s") from None
        return client, None, None
    if slurm is not None:
        cluster = slurm_cluster(slurm)
        return Client(cluster), cluster, slurm_threads_per_run(cluster)
    n = 1 if workers is None else workers
    cluster = local_cluster(n)
    return Client(cluster), cluster, max(1, host_cores() // n)


def echo_err(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)
