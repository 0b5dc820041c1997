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

from .hosts import _this_worker_slots, host_cores

# Settings that decide how a run is written, not what it computes: a sweep command that
# differs from the one that made a file only in these continues (or skips) the file, with
# the file's own values. output.every also, where the frames already written are those the
# command's interval writes (a complete file); threads and the path are never compared.
OUTPUT_ONLY = ("output.checkpoint_every",)
NOT_COMPARED = ("solver.threads", "output.path")


def _flat(d: dict) -> dict:
    """{"a.b.c": value} of a resolved scene; species by name (as --set addresses them)."""
    out = {}

    def walk(v, key):
        if isinstance(v, dict):
            for k, x in v.items():
                walk(x, f"{key}.{k}" if key else k)
        else:
            out[key] = v

    d = dict(d)
    species = [sp if isinstance(sp, dict) else {} for sp in d.pop("species", [])]
    walk(d, "")
    out["species"] = [sp.get("name") for sp in species]  # which species, in which order
    for i, sp in enumerate(species):
        walk(sp, f"species.{sp.get('name', i)}")
    return out


def scene_differences(stored_text: str, scene) -> list[tuple[str, object, object]]:
    """[(key, value in the file, value of ``scene``)] where a file's stored resolved scene
    and ``scene`` differ, leaving out what is not compared and the output-only settings
    (`OUTPUT_ONLY`, output.every: `file_state` decides those); keys in the file's order."""
    import tomli

    from ..scene import as_written_now, results_keys, scene_to_toml

    # the stored scene as this version writes it: a key added since, at its default, is no
    # difference; nor is a key the scene's method does not read
    a = _flat(results_keys(tomli.loads(as_written_now(stored_text))))
    b = _flat(results_keys(tomli.loads(scene_to_toml(scene))))
    skip = set(NOT_COMPARED) | set(OUTPUT_ONLY) | {"output.every"}
    keys = [k for k in a if k not in skip] + [k for k in b if k not in a and k not in skip]
    return [(k, a.get(k, "(not set)"), b.get(k, "(not set)")) for k in keys if a.get(k, None) != b.get(k, None)]


def _stored(path) -> tuple[str | None, list | None]:
    """(stored resolved scene, frame steps) of a trajectory, reading only (None where it
    cannot be read now: being opened, marked open by a killed writer; resume decides)."""
    from ..io.h5md import open_trajectory

    try:
        with open_trajectory(path) as t:
            return t.scene_toml, [int(s) for s in t.steps()]
    except Exception:  # noqa: BLE001 - unreadable now: not decided here
        pass
    from ..io import checkpoint as ckpt
    from ..run import checkpoint_path

    try:
        return str(ckpt.read(checkpoint_path(path))["scene"]), None
    except Exception:  # noqa: BLE001
        return None, None


def _frames_of(scene) -> list[int]:
    steps, every = scene.time.steps, scene.output.every
    return sorted(set(range(0, steps + 1, every)) | {steps})


def file_state(scene, path) -> tuple[str, str | None]:
    """("new" | "complete" | "incomplete" | "foreign", reason) of a run's trajectory.

    Complete: every step stored, no checkpoint left; foreign: a file (complete or not)
    whose stored scene differs from ``scene`` in a key that changes the results (never
    overwritten or continued: the user decides), the reason names the key and the file.
    Output-only settings (`OUTPUT_ONLY`; output.every where the frames stored are those
    of ``scene``'s interval) do not make a file foreign: it is continued with the file's
    own (`continue_as_stored`). Anything unreadable continues by resume, which checks."""
    from ..run import checkpoint_path, read_for_resume

    p = Path(path)
    if not p.exists():
        return "new", None
    has_ckpt = os.path.exists(checkpoint_path(p))
    stored, frames = _stored(p)
    if stored is not None:
        try:
            diffs = scene_differences(stored, scene)
        except Exception:  # noqa: BLE001 - an unreadable stored scene: resume decides
            diffs = []
        if not diffs:
            import tomli

            every = tomli.loads(stored).get("output", {}).get("every")
            complete = not has_ckpt and frames is not None and frames and frames[-1] >= scene.time.steps
            if every != scene.output.every and not (complete and frames == _frames_of(scene)):
                diffs = [("output.every", every, scene.output.every)]
        if diffs:
            k, old, new = diffs[0]
            more = f" (and {len(diffs) - 1} other key(s))" if len(diffs) > 1 else ""
            return "foreign", (
                f"{p} was made from a different scene: {k} = {old!r} there, {new!r} in this sweep{more}; "
                "remove the file or sweep into another folder"
            )
    if has_ckpt:
        return "incomplete", None
    try:
        stored, steps = read_for_resume(p)
    except Exception:  # noqa: BLE001 - unreadable, marked open by a killed writer, or being written: resume decides
        return "incomplete", None
    if not len(steps) or steps[-1] < scene.time.steps:
        return "incomplete", None
    return "complete", None


def continue_as_stored(scene, path):
    """``scene`` with the output-only settings of the file at ``path`` (its checkpoint and
    frame intervals), so that resuming it continues the file as it was written."""
    import tomli

    stored, _ = _stored(path)
    if stored is None:
        return scene
    out = tomli.loads(stored).get("output", {})
    keep = {k: out[k] for k in ("checkpoint_every", "every") if k in out}
    return dataclasses.replace(scene, output=dataclasses.replace(scene.output, **keep)) if keep else scene


_STOPPED: set = set()  # ids of the sweeps told to stop (`stop_runs`), in this worker process


def stop_runs(sweep_id: str, paths=()) -> int:
    """On a worker, for a sweep that is being stopped (its driver got SIGTERM or SIGINT):
    its runs going on here write a checkpoint at their next step and return
    "interrupted"; its runs not started yet return at once without starting. Returns how
    many runs were told to stop."""
    from ..run import request_stop

    _STOPPED.add(sweep_id)
    return sum(request_stop(p) for p in paths)


def _wait_for_writer(path, timeout_s: float, poll_s: float = 1.0) -> bool:
    """Wait while a live run (e.g. an orphan of a killed sweep) holds the file's writer lock."""
    from ..run import WriterLock

    end = time.monotonic() + timeout_s
    while WriterLock.held(path):
        if time.monotonic() > end:
            return False
        time.sleep(poll_s)
    return True


def _checkpoint_step(path) -> int | None:
    """The step a resume of ``path`` starts from: its checkpoint's, or 0 without one."""
    from ..io import checkpoint as ckpt
    from ..run import checkpoint_path

    cpath = checkpoint_path(path)
    if not os.path.exists(cpath):
        return 0
    try:
        return int(ckpt.read(cpath)["step"])
    except (OSError, KeyError, ValueError):
        return None  # unreadable: resume reports it


def execute_run(
    scene,
    path: str,
    threads: int | None = None,
    host_slots: dict | None = None,
    lock_wait_s: float = 600.0,
    sweep_id: str | None = None,
) -> dict:
    """Run, resume or skip one run; never raises for the run's own failure (it is reported).

    threads: fixed threads per run; else ``cores // slots`` with slots the number of runs
    that can execute at once on this worker's host (asked of the scheduler; ``host_slots``,
    counted at submission, where it cannot be asked). sweep_id: the sweep's, for
    `stop_runs` (a run of a stopped sweep checkpoints and returns "interrupted")."""
    from ..run import RunError, WriterLock, request_stop
    from ..scene_types import SceneError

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

    def stopping(*_):  # each step (and before the run): the sweep told to stop
        if sweep_id is not None and sweep_id in _STOPPED:
            request_stop(path)

    if sweep_id is not None and sweep_id in _STOPPED:
        out.update(status="interrupted", error="not started: the sweep was stopped")
        return out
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
            _run_or_resume(scene, path, state, threads, stopping, out)
    except (SceneError, RunError) as e:
        out["error"] = str(e)
    except Exception as e:  # noqa: BLE001 - a bug or the machine: report it, let the other runs go on
        out["error"] = f"{type(e).__name__}: {e}"
    out["wall_s"] = time.perf_counter() - t0
    return out


def _run_or_resume(scene, path, state, threads, stopping, out) -> None:
    """Run the scene into path from the start or (state "incomplete") from its checkpoint;
    the run's figures into ``out``."""
    from ..run import RunError, run

    out["start_step"] = _checkpoint_step(path) if state == "incomplete" else 0
    if state == "incomplete":  # checkpoint_every as the file was made (not foreign: only such keys differ)
        scene = continue_as_stored(scene, path)
    try:
        res = run(scene, path=path, resume=state == "incomplete", threads=threads, progress=stopping)
    except RuntimeError as e:
        # HDF5 refuses to start SWMR writing while any attribute of the file is still
        # open; a thread of the worker that holds a frame of ours for a moment (the
        # profiler) can keep one alive. Seen once in ~100 runs: free it, go on by resume.
        if "swmr" not in str(e).lower() or isinstance(e, RunError):
            raise
        gc.collect()
        resume = file_state(scene, path)[0] == "incomplete"
        res = run(scene, path=path, resume=resume, threads=threads, progress=stopping)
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
