"""The driver of a sweep: prepare the plan against the files already there (a different
scene is refused before anything is written), submit the runs as Dask tasks, keep
sweep.json and the progress line, and stop every run with a checkpoint on SIGTERM or
SIGINT."""

from __future__ import annotations

import math
import os
import signal
import sys
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from .hosts import slots_by_host
from .plan import WAIT_TIMEOUT, SweepError, load_run_scene, plan
from .record import ATTEMPT_KEYS, SWEEP_JSON, read_record, summarise, utc_now, write_record
from .task import execute_run, file_state, stop_runs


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

    def line(self, running: int, queued: int = 0) -> str:
        """running: runs executing on a worker now; queued: submitted, waiting for one."""
        fail = f", {self.failed} failed" if self.failed else ""
        wait = f", {queued} queued" if queued else ""
        return (
            f"{self.done}/{self.total} runs done{fail}, {running} in progress{wait}, "
            f"{_hms(time.monotonic() - self.t0)} elapsed, ETA {_hms(self.eta())}"
        )

    def run_finished(self, name: str, result: dict, running: int, queued: int = 0):
        if result["status"] == "interrupted":  # stopped (by the sweep's stop): neither done nor failed
            if result.get("start_step") is not None:
                self.echo(f"sweep: {name} stopped at step {result.get('step')}, checkpoint written")
            return
        self.finished += 1
        if result["status"] == "done":
            self.done += 1
            start = result.get("start_step") or 0
            what = f"done in {result['wall_s']:.1f} s" + (f" (resumed at step {start})" if start else "")
        else:
            self.failed += 1
            what = f"FAILED: {result.get('error')}"
        self.echo(f"sweep: {name} {what} | {self.line(running, queued)}")


# ------------------------------------------------------------------------ the driver


class SweepStopped(BaseException):  # like KeyboardInterrupt: no `except Exception` swallows it
    """Raised in the driver by SIGTERM (`stop_on_sigterm`); SIGINT raises KeyboardInterrupt."""

    def __init__(self, signame: str = "SIGTERM"):
        super().__init__(signame)
        self.signame = signame


def stop_on_sigterm():
    """Make SIGTERM (what a cancelled Slurm job sends) stop the sweep as Ctrl-C does: the
    runs checkpoint, then `run_sweep` returns ``stopped``. Returns the old handler."""

    def handler(signum, frame):
        raise SweepStopped("SIGTERM")

    return signal.signal(signal.SIGTERM, handler)


@dataclass
class SweepResult:
    record: dict
    failed: list  # run entries that did not finish
    stopped: str | None = None  # "SIGTERM" | "SIGINT": stopped by a signal, every run resumable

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
    from ..scene import load_scene
    from ..scene_types import SceneError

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


def run_sweep(
    prep: Prepared,
    client,
    *,
    threads: int | None = None,
    echo: Callable[[str], None] = print,
    heartbeat_s: float = 60.0,
    stop_wait_s: float = 300.0,
) -> SweepResult:
    """Run the runs of ``prep`` that are not complete on ``client``: a distributed Client,
    or a function returning (client, threads per run or None), called only when some run
    is left to do (a rerun of a complete sweep starts no cluster)."""
    out_dir, specs, scenes = prep.out_dir, prep.specs, prep.scenes
    # a file made from another scene stops the sweep before anything is written or started
    states = {spec.name: file_state(scenes[spec.name], spec.path) for spec in specs}
    for spec in specs:
        if states[spec.name][0] == "foreign":
            raise SweepError(f"run {spec.name}: {states[spec.name][1]}")
    out_dir.mkdir(parents=True, exist_ok=True)

    entries = _entries(specs, scenes, {r.get("name"): r for r in read_record(out_dir).get("runs", [])})
    record = _new_record(prep, [entries[s.name] for s in specs])
    todo = []
    for spec in specs:  # complete runs are skipped here, without a task
        if states[spec.name][0] == "complete":
            entries[spec.name]["status"] = "done"
        else:
            todo.append(spec)
    already = sum(1 for e in entries.values() if e["status"] == "done")
    prog = Progress(len(specs), already, sum(1 for e in entries.values() if e["status"] == "failed"), echo)
    summarise(record)
    write_record(out_dir, record)
    echo(
        f"sweep: {len(specs)} runs ({len(prep.varies)} parameter(s) x {len(prep.seeds)} seed(s)) in {out_dir}: "
        f"{already} complete, {len(todo)} to run" + (f", {prog.failed} failed" if prog.failed else "")
    )
    stopped = None
    if todo:
        if callable(client) and not hasattr(client, "submit"):
            client, per_run = client()
            threads = per_run if threads is None else threads
        runs = _Runs(client, entries, prog)
        try:
            runs.submit(todo, scenes, threads, slots_by_host(client) if threads is None else None)
            write_record(out_dir, record)
            runs.wait_all(heartbeat_s, echo, lambda: _save(out_dir, record))
        except (KeyboardInterrupt, SweepStopped) as exc:
            stopped = "SIGINT" if isinstance(exc, KeyboardInterrupt) else exc.signame
            runs.stop(stopped, stop_wait_s, echo)
            _save(out_dir, record)
    if stopped:
        return _stopped_result(record, len(specs), stopped, out_dir, echo)
    failed = [e for e in record["runs"] if e["status"] != "done"]
    for e in failed:
        echo(f"sweep: FAILED {e['name']}: {e['error']}")
    echo(f"sweep: {len(specs) - len(failed)}/{len(specs)} runs done -> {out_dir / SWEEP_JSON}")
    return SweepResult(record, failed)


def _entries(specs, scenes, previous: dict) -> dict:
    """sweep.json's entry of every run, pending, keeping a previous sweep's wall time and attempts."""
    entries = {}
    for spec in specs:
        old = previous.get(spec.name, {})
        entries[spec.name] = {
            "name": spec.name,
            "values": spec.values,
            "seed": spec.seed,
            "path": spec.file,
            "status": "pending",
            "wall_s": float(old.get("wall_s", 0.0)),
            "error": None,
            "steps": scenes[spec.name].time.steps,
            "attempts": list(old.get("attempts", [])),
        }
    return entries


def _new_record(prep: Prepared, runs: list) -> dict:
    return {
        "scene": str(Path(prep.scene_path).resolve()),
        "vary": {k: v for k, v in prep.varies},
        "set": list(prep.sets),
        "seeds": prep.seeds,
        "created": read_record(prep.out_dir).get("created", utc_now()),
        "updated": utc_now(),
        "total": len(prep.specs),
        "runs": runs,
    }


def _save(out_dir, record) -> None:
    record["updated"] = utc_now()
    summarise(record)
    write_record(out_dir, record)


class _Runs:
    """The sweep's tasks on the client: submitted, waited for, each result settled into
    its sweep.json entry, stopped on a signal."""

    def __init__(self, client, entries: dict, prog: Progress):
        self.client, self.entries, self.prog = client, entries, prog
        self.sweep_id = uuid.uuid4().hex
        self.futures: dict = {}
        self.pending: set = set()

    def submit(self, todo, scenes, threads, slots) -> None:
        for spec in todo:
            fut = self.client.submit(
                execute_run,
                scenes[spec.name],
                spec.path,
                threads,
                slots,
                sweep_id=self.sweep_id,
                key=f"squirmsim-run-{spec.name}-{os.getpid()}",
                pure=False,
            )
            self.futures[fut] = spec
            self.pending.add(fut)
            self.entries[spec.name]["status"] = "queued"

    def settle(self, done) -> None:
        for fut in done:
            spec = self.futures[fut]
            try:
                res = fut.result()
            except Exception as exc:  # noqa: BLE001 - the worker died (KilledWorker), or the task could not run
                res = {"status": "failed", "error": f"{type(exc).__name__}: {exc}", "wall_s": 0.0}
            e = self.entries[spec.name]
            if res.get("start_step") is not None or res["status"] != "interrupted":  # it ran
                e["attempts"].append(
                    {k: res.get(k) for k in ATTEMPT_KEYS} | {"at": utc_now()},
                )
            e["wall_s"] += float(res.get("wall_s") or 0.0)
            e["status"] = res["status"] if res["status"] in ("done", "interrupted") else "failed"
            e["error"] = res.get("error")
            if res["status"] == "interrupted" and res.get("start_step") is None:
                e["status"], e["error"] = "pending", None  # never started
            self.prog.run_finished(spec.name, res, *_running(self.client, self.pending, self.futures))

    def wait_all(self, heartbeat_s, echo, save) -> None:
        from distributed import wait

        while self.pending:
            try:
                done, self.pending = wait(self.pending, timeout=heartbeat_s, return_when="FIRST_COMPLETED")
            except WAIT_TIMEOUT:  # nothing finished for a while: say where the sweep is
                echo(f"sweep: {self.prog.line(*_running(self.client, self.pending, self.futures))}")
                continue
            self.settle(done)
            save()

    def stop(self, signame, stop_wait_s, echo) -> None:
        left = _stop(self.client, self.sweep_id, self.futures, self.pending, self.settle, signame, stop_wait_s, echo)
        for fut in left:  # no answer in time: the run keeps its last periodic checkpoint
            spec = self.futures[fut]
            if self.entries[spec.name]["status"] == "queued":
                self.entries[spec.name]["status"] = "interrupted"


def _stopped_result(record, total, stopped, out_dir, echo) -> SweepResult:
    left = [e for e in record["runs"] if e["status"] != "done"]
    n = {k: sum(1 for e in left if e["status"] == k) for k in ("interrupted", "failed")}
    fail = f", {n['failed']} failed" if n["failed"] else ""
    echo(
        f"sweep: stopped by {stopped}: {total - len(left)}/{total} runs done, {n['interrupted']} "
        f"stopped with a checkpoint, {len(left) - sum(n.values())} not started{fail}; every run can be "
        f"resumed: run the same command again to continue ({out_dir / SWEEP_JSON})"
    )
    return SweepResult(record, left, stopped=stopped)


def _running(client, pending, futures) -> tuple[int, int]:
    """(runs executing on a worker, runs queued) among ``pending``: a worker executes at
    most its thread count of the tasks the scheduler has given it."""
    n = len(pending)
    try:
        keys = {f.key for f in pending}
        threads = client.nthreads()
        running = sum(
            min(len([k for k in ks if k in keys]), int(threads.get(w, 1))) for w, ks in client.processing().items()
        )
    except Exception:  # noqa: BLE001 - no answer from the scheduler: at most every worker thread busy
        running = n
    running = min(running, n)
    return running, n - running


def _stop(client, sweep_id, futures, pending, settle, signame, wait_s, echo):
    """Tell the workers to stop this sweep's runs (a checkpoint each at their next step, the
    runs not started: not started), wait for their answers; the futures still pending."""
    from distributed import wait

    echo(f"sweep: {signame}: stopping the runs at their next step, each with a checkpoint ...")
    paths = [futures[f].path for f in pending]
    try:
        client.run(stop_runs, sweep_id, paths)
    except Exception as exc:  # noqa: BLE001 - no worker to tell: the runs keep their periodic checkpoints
        echo(f"sweep: could not reach the workers ({type(exc).__name__}: {exc})")
        return pending
    end = time.monotonic() + wait_s
    try:
        while pending and time.monotonic() < end:
            try:
                done, pending = wait(pending, timeout=max(0.1, end - time.monotonic()), return_when="FIRST_COMPLETED")
            except WAIT_TIMEOUT:
                break
            settle(done)
    except (KeyboardInterrupt, SweepStopped):  # a second signal: do not wait any longer
        echo("sweep: not waiting any longer: runs not stopped yet keep their last periodic checkpoint")
    return pending


def echo_err(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)
