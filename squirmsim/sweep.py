"""Parameter sweeps on Dask distributed: values × seeds, one trajectory per run.

A sweep is the Cartesian product of ``--vary KEY=V1,V2,...`` values times ``--seeds N``
seeds (``time.seed`` + 0 .. N-1), each run one H5MD file in the sweep folder, named from
its values and seed. The files are the state: a run whose file is complete is skipped, an
incomplete one continues from its checkpoint through `squirmsim.run.run` (``resume=True``,
bit-identical to an uninterrupted run), a missing one starts. So the same command,
started again after anything (a crash, ``kill -9``, a lost node), finishes the sweep and
redoes no step that a checkpoint holds. ``DIR/sweep.json`` records every run's values,
seed, path, status, wall time and attempts; it is rewritten (atomically) as runs finish.

Runs are Dask tasks (`sweep_task.execute_run`): on a LocalCluster of worker processes by
default, on any existing scheduler (many machines sharing the sweep folder), or on Slurm
through dask-jobqueue (`sweep_clusters`). Each run uses ``cores // runs sharing the host``
threads, so a host is filled and not oversubscribed. A run that fails reports its error
and the others go on. This module: the plan, the record and the driver.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import itertools
import json
import math
import os
import re
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from .sweep_clusters import (  # noqa: F401 - the sweep's API in one module
    SweepError,
    check_cluster_options,
    local_cluster,
    main_client,
    slots_by_host,
    slurm_cluster,
    slurm_threads_per_run,
)
from .sweep_task import execute_run, file_state, host_cores  # noqa: F401

SWEEP_JSON = "sweep.json"
# keys a sweep sets itself: varying them would break the naming or the thread rule
RESERVED = {
    "time.seed": "use --seeds",
    "output.path": "the sweep names the files",
    "solver.threads": "use --threads (or let the sweep fill each host)",
}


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
    values: dict  # key -> parsed value
    raw: dict  # key -> value as written on the command line
    seed: int
    path: str  # absolute trajectory path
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
            specs.append(
                RunSpec(
                    name=name,
                    values={k: toml_value(v) for k, v in raw.items()},
                    raw=raw,
                    seed=seed,
                    path=str(out_dir / f"{name}.h5"),
                    overrides=[f"{k}={v}" for k, v in raw.items()],
                )
            )
    return specs


def load_run_scene(scene_path, sets, spec: RunSpec):
    """The resolved scene of one run: the file, the sweep's --set, its values, its seed and path."""
    from .scene import load_scene

    overrides = list(sets) + spec.overrides + [f"time.seed={spec.seed}", f"output.path={json.dumps(spec.path)}"]
    return load_scene(scene_path, overrides)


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
        return (
            f"{self.done}/{self.total} runs done{fail}, {running} in progress, "
            f"{_hms(time.monotonic() - self.t0)} elapsed, ETA {_hms(self.eta())}"
        )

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


def run_sweep(
    prep: Prepared,
    client,
    *,
    threads: int | None = None,
    echo: Callable[[str], None] = print,
    heartbeat_s: float = 60.0,
) -> SweepResult:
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
    record = {
        "scene": str(Path(scene_path).resolve()),
        "vary": {k: v for k, v in varies},
        "set": list(sets),
        "seeds": seed_list,
        "created": read_record(out_dir).get("created", _now()),
        "updated": _now(),
        "total": len(specs),
        "runs": [entries[s.name] for s in specs],
    }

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
    echo(
        f"sweep: {len(specs)} runs ({len(varies)} parameter(s) x {seeds} seed(s)) in {out_dir}: "
        f"{already} complete, {len(todo)} to run" + (f", {prog.failed} failed" if prog.failed else "")
    )

    if todo:
        if callable(client) and not hasattr(client, "submit"):
            client, per_run = client()
            threads = per_run if threads is None else threads
        slots = slots_by_host(client) if threads is None else None
        futures = {}
        for spec in todo:
            fut = client.submit(
                execute_run,
                scenes[spec.name],
                spec.path,
                threads,
                slots,
                key=f"squirmsim-run-{spec.name}-{os.getpid()}",
                pure=False,
            )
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
                e["attempts"].append(
                    {k: res.get(k) for k in ("start_step", "step", "steps_done", "wall_s", "threads", "host", "status")}
                    | {"at": _now()}
                )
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


def echo_err(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)
