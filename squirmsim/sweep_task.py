"""One run of a sweep, as a Dask task: run, resume or skip it by the state of its file.

Everything here executes on a worker. A run's own failure is returned, never raised,
so the other runs go on; the threads of a run are the host's cores over the runs that
execute at once on that host.
"""

from __future__ import annotations

import dataclasses
import gc
import os
import socket
import time
from pathlib import Path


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
        return "foreign", (
            f"{p} is complete but was made from a different scene; remove it or sweep into another folder"
        )
    return "complete", None


def host_cores() -> int:
    """Cores this process may use (a Slurm or taskset allocation, not the whole node)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def host_of(address: str) -> str:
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
    host = host_of(w.address)
    try:
        from distributed import get_client

        from .sweep_clusters import slots_by_host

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


def execute_run(
    scene, path: str, threads: int | None = None, host_slots: dict | None = None, lock_wait_s: float = 600.0
) -> dict:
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
    out = {
        "status": "failed",
        "error": None,
        "start_step": None,
        "step": None,
        "steps_done": 0,
        "threads": threads,
        "host": host or socket.gethostname(),
        "wall_s": 0.0,
    }
    scene = dataclasses.replace(scene, solver=dataclasses.replace(scene.solver, threads=threads))
    try:
        state, why = file_state(scene, path)
        if state == "incomplete" and WriterLock.held(path):
            if not _wait_for_writer(path, lock_wait_s):
                raise SceneError("resume", f"{path} is still being written by another run after {lock_wait_s:.0f} s")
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
            out.update(
                start_step=res.start_step,
                step=res.step,
                steps_done=res.steps_done,
                frames=res.frames,
                cg_iterations_max=res.stats.get("cg_iterations_max"),
            )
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
