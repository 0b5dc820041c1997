"""Write a run to disk: the H5MD trajectory, fields, checkpoints, resume, writer locks.

The stepping itself is `Simulation`'s (squirmsim.simulation); this module decides what
is written when, and refuses (before building anything) output it must not touch.

Frame n holds the configuration at step n and the velocity of step n -> n+1 (the
velocity that moved the particles from that step); the last frame's velocity is
computed without applying it, so a run of S steps is a prefix of a run of 2S steps.
"""

from __future__ import annotations

import os
import signal
import time as _time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import __version__, preflight
from .io import checkpoint as ckpt
from .io.h5md import SpeciesInfo, TrajectoryWriter
from .scene import scene_to_toml
from .scene_types import Scene, SceneError
from .simulation import RunError, Simulation, initial_state, integrator_name

__all__ = [
    "EXIT_INTERRUPTED",
    "RunError",
    "RunResult",
    "WriterLock",
    "checkpoint_path",
    "initial_state",
    "integrator_name",
    "read_for_resume",
    "run",
    "run_simulation",
]

Progress = Callable[[int, int, dict], None]

EXIT_INTERRUPTED = 75  # EX_TEMPFAIL: stopped by a signal after writing a checkpoint; resume it


@dataclass
class RunResult:
    path: str
    steps_done: int  # steps advanced by this call (a resumed run counts from its checkpoint)
    frames: int  # frames written by this call
    wall_s: float
    interrupted: bool = False
    checkpoint: str | None = None
    stats: dict = field(default_factory=dict)
    start_step: int = 0  # the step this call started from (0, or the checkpoint's)
    step: int = 0  # the step reached: the one a checkpoint written on interruption holds
    resumed_without_checkpoint: bool = False  # resume found no checkpoint: rerun from step 0


def checkpoint_path(out_path) -> str:
    return str(out_path) + ".ckpt"


def _scene_key(text: str) -> dict:
    """The parts of a resolved scene that fix the results (threads and paths do not)."""
    import tomli

    from .scene import as_written_now, results_keys

    d = results_keys(tomli.loads(as_written_now(text)))
    d.get("solver", {}).pop("threads", None)
    d.get("output", {}).pop("path", None)
    return d


_RUNNING: dict = {}  # id -> _Signals of the runs going on in this process


def request_stop(path=None) -> int:
    """Stop the runs going on in this process (the one writing ``path``, or all) as a
    SIGTERM would: a checkpoint at the next step boundary, then `RunResult.interrupted`.
    Callable from any thread: a run outside the main thread (a sweep's Dask worker) has no
    signal handler. Returns how many runs were told."""
    told = 0
    for sig in list(_RUNNING.values()):
        if path is None or (sig.path is not None and os.path.abspath(sig.path) == os.path.abspath(path)):
            sig.caught = signal.SIGTERM if sig.caught is None else sig.caught
            told += 1
    return told


class _Signals:
    """SIGTERM/SIGINT (or `request_stop`) set a flag; the loop checkpoints at the next step
    boundary and stops."""

    def __init__(self, path=None):
        self.caught = None
        self.path = path
        self._old = {}

    def __enter__(self):
        _RUNNING[id(self)] = self
        for s in (signal.SIGTERM, signal.SIGINT):
            try:
                self._old[s] = signal.signal(s, self._handle)
            except ValueError:  # not the main thread
                pass
        return self

    def _handle(self, signum, frame):
        self.caught = signum

    def __exit__(self, *exc):
        _RUNNING.pop(id(self), None)
        for s, h in self._old.items():
            signal.signal(s, h)


def _resume_state(out: Path, cpath: str, resolved: str, scene: Scene, locked: bool) -> dict | None:
    """Check that ``out`` can be continued with ``scene``; its checkpoint, or None to rerun
    from step 0 (a run killed before its first checkpoint: the initial state is the
    scene's, so the result is the same). Reads only: nothing is changed on refusal."""
    if not out.exists():
        raise SceneError("resume", f"{out} does not exist: nothing to resume")
    from .io.h5md import NotReadable

    try:
        stored, stored_steps = read_for_resume(out, locked)
    except NotReadable as e:
        raise SceneError("resume", str(e)) from None
    except (OSError, KeyError, ValueError) as e:
        raise SceneError(
            "resume", f"{out} is not a readable squirmsim trajectory ({e}); start again with overwrite=True"
        ) from None
    if not _same_scene(stored, resolved):
        raise SceneError(
            "resume",
            f"{out} was made from a different scene (its stored resolved "
            "scene differs); run without resume=True and a new output path",
        )
    steps = scene.time.steps
    state = None
    if os.path.exists(cpath):
        try:
            state = ckpt.read(cpath)
        except (OSError, KeyError, ValueError) as e:
            raise SceneError("resume", f"{cpath} is unreadable ({e}); start again with overwrite=True") from None
        if not _same_scene(state["scene"], resolved):
            raise SceneError(
                "resume", f"{cpath} belongs to a different scene than {out}; start again with overwrite=True"
            )
        start = state["step"]
        N = sum(s.count for s in scene.species)
        if (
            not 0 <= start <= steps
            or state["Y"].shape != (N, 3)
            or state["p"].shape != (N, 3)
            or state["S"].shape != (N, 3, 3)
        ):
            raise SceneError(
                "resume",
                f"{cpath} does not fit the scene (step {start}, "
                f"{state['Y'].shape[0]} particles); start again with overwrite=True",
            )
    else:
        if len(stored_steps) and stored_steps[-1] >= steps:
            raise SceneError("resume", f"{out} is complete (all {steps} steps): nothing to resume")
        start = 0
    # the frames before the checkpoint must all be there (truncation keeps exactly those)
    expected = np.arange(0, start, scene.output.every, dtype=np.int64)
    have = stored_steps[stored_steps < start]
    if not np.array_equal(have, expected):
        raise SceneError(
            "resume",
            f"{out} holds {len(have)} frames before step {start} but the run "
            f"wrote {len(expected)}: it does not match its checkpoint; start again with overwrite=True",
        )
    return state


def read_for_resume(path, locked: bool = False) -> tuple[str, np.ndarray]:
    """(stored resolved scene, frame steps) of a trajectory that is to be resumed.

    A writer killed while it held the file outside SWMR mode (opening it, cutting it back
    on resume) leaves it marked "open for writing" in a way that no reader accepts, SWMR
    or not. Resuming asserts that the writer is dead (as ``open_append(recover=True)``
    does), so such a mark is cleared (``h5clear -s``) and the file read again, unless a
    live run holds the file's `WriterLock` (``locked``: the caller holds it itself).
    """
    from .io.h5md import NotReadable, clear_open_flags, is_open_for_write, open_trajectory

    for attempt in (0, 1):
        try:
            with open_trajectory(path) as t:
                return t.scene_toml, np.asarray(t.steps(), dtype=np.int64)
        except NotReadable:  # damaged or foreign: nothing to clear, the file stays as it is
            raise
        except OSError:
            if attempt or not is_open_for_write(path):
                raise
            if not locked and WriterLock.held(path):
                raise SceneError(
                    "resume",
                    f"{path} is being written by a squirmsim run that is still going; it cannot be resumed now",
                ) from None
            clear_open_flags(path)
    raise AssertionError("unreachable")  # pragma: no cover


class WriterLock:
    """An open-file-description lock (Linux ``F_OFD_SETLK``) that a run holds on its
    trajectory while it writes it, on one byte far past its end.

    It keeps a second process from resuming or overwriting a file that a live run is
    writing (the HDF5 open-for-write mark cannot tell a live writer from a killed one).
    HDF5's own locks are flock(2) locks, which these do not touch, so readers of the live
    file (SWMR) are unaffected; the kernel drops the lock when the writer dies. Where such
    locks are unavailable (not Linux, a file system without them) this locks nothing.
    """

    _BYTE = 1 << 62

    def __init__(self, path):
        self.path, self.fd = str(path), None

    @staticmethod
    def _supported() -> bool:
        import fcntl
        import struct
        import sys

        return sys.platform.startswith("linux") and hasattr(fcntl, "F_OFD_SETLK") and struct.calcsize("P") == 8

    def _flock(self, kind):
        import struct

        return struct.pack("hhqqi4x", kind, os.SEEK_SET, self._BYTE, 1, 0)

    def acquire(self) -> bool:
        """Take the lock; False if another live process holds it."""
        import errno
        import fcntl

        if not self._supported():
            return True
        fd = os.open(self.path, os.O_RDWR)
        try:
            fcntl.fcntl(fd, fcntl.F_OFD_SETLK, self._flock(fcntl.F_WRLCK))
        except OSError as e:
            os.close(fd)
            if e.errno in (errno.EAGAIN, errno.EACCES):
                return False
            return True  # no such locks here (ENOLCK, EINVAL): go on unlocked
        self.fd = fd
        return True

    def release(self) -> None:
        if self.fd is not None:
            os.close(self.fd)  # closing the locking descriptor drops the lock
            self.fd = None

    @classmethod
    def held(cls, path) -> bool | None:
        """Whether a live run holds the lock on ``path``; None where that cannot be known."""
        import fcntl
        import struct

        if not cls._supported():
            return None
        self = cls(path)
        try:
            fd = os.open(self.path, os.O_RDONLY)
        except OSError:
            return None
        try:
            got = fcntl.fcntl(fd, fcntl.F_OFD_GETLK, self._flock(fcntl.F_WRLCK))
            return struct.unpack("hhqqi4x", got)[0] != fcntl.F_UNLCK
        except OSError:
            return None
        finally:
            os.close(fd)


def _lock_or_refuse(path, key: str, what: str) -> WriterLock:
    lock = WriterLock(path)
    if not lock.acquire():
        raise SceneError(
            key,
            f"{path} is being written by a squirmsim run that is still going; "
            f"{what} (stop it with SIGTERM, it checkpoints, then resume)",
        )
    return lock


def _same_scene(a: str, b: str) -> bool:
    try:
        return _scene_key(a) == _scene_key(b)
    except Exception:  # an unreadable stored scene matches nothing
        return False


def _create_trajectory(out: Path, cpath: str, locks: list, **kw) -> TrajectoryWriter:
    """A new trajectory at ``out``, created atomically: the layout is written beside it,
    put in SWMR mode and locked, then renamed over it (still open), so a kill leaves the
    old file (or none), never a half-made one, and ``out`` is never held outside SWMR."""
    part = out.with_name(out.name + ".part")
    if os.path.exists(cpath):  # the checkpoint of the run being replaced
        os.unlink(cpath)
    writer = TrajectoryWriter(part, mode="w", **kw)
    locks.append(WriterLock(part))  # on the inode: it follows the rename
    locks[-1].acquire()
    os.replace(part, out)
    writer.moved(out)
    return writer


def _remove_stale(cpath: str) -> None:
    """The checkpoint of a finished run, and temporaries of killed checkpoint writes."""
    import glob

    for f in [cpath, *glob.glob(glob.escape(cpath) + ".tmp*")]:
        try:
            os.unlink(f)
        except FileNotFoundError:
            pass


@dataclass
class _Target:
    """Where a run writes, checked (and locked) before anything is built or written."""

    out: Path
    cpath: str
    resolved: str  # the resolved scene as TOML: stored in the file and the checkpoints
    resume: bool
    state: dict | None  # the checkpoint to continue from (None: step 0)
    locks: list  # held until the run has finished with the file

    def release(self) -> None:
        for held in self.locks:
            held.release()


def _check_target(scene: Scene, path, overwrite: bool, resume: bool) -> _Target:
    """Refuse output that must not be touched; for a resume, the checkpoint to continue."""
    out = Path(path or scene.output.path)
    resolved = scene_to_toml(scene)
    cpath = checkpoint_path(out)
    if out.is_dir():
        raise SceneError("output.path", f"{out} is a folder, not a trajectory file")
    if not out.parent.is_dir():
        raise SceneError("output.path", f"folder {out.parent} does not exist")
    state = None
    lock = None
    if resume:
        if out.exists():
            lock = _lock_or_refuse(out, "resume", "it cannot be resumed now")
        try:
            state = _resume_state(out, cpath, resolved, scene, locked=lock is not None and lock.fd is not None)
        except BaseException:
            if lock is not None:
                lock.release()
            raise
    elif out.exists():
        if not overwrite:
            raise SceneError(
                "output.path", f"{out} exists; pass overwrite=True to replace it or resume=True to continue it"
            )
        if out.is_file():
            _lock_or_refuse(out, "output.path", "it cannot be overwritten now").release()
    return _Target(out, cpath, resolved, resume, state, [] if lock is None else [lock])


def run(
    scene: Scene,
    *,
    path=None,
    overwrite: bool = False,
    resume: bool = False,
    progress: Progress | None = None,
    threads: int | None = None,
) -> RunResult:
    """``squirmsim run``: `Simulation(scene).run(...)`, with the output checked before the
    model is built (a refused run costs nothing and writes nothing)."""
    integrator_name(scene)  # a bad time.integrator is the first problem reported
    target = _check_target(scene, path, overwrite, resume)
    try:
        preflight.check(scene)  # memory and time step: refused before anything is allocated or written
        wisdom = target.state.get("wisdom") if target.state else None  # the measured plans of the run resumed
        return _execute(lambda: Simulation(scene, threads=threads, wisdom=wisdom), target, progress)
    finally:
        target.release()


def run_simulation(
    sim: Simulation, *, path=None, overwrite: bool = False, resume: bool = False, progress: Progress | None = None
) -> RunResult:
    """`Simulation.run`: the same run for a simulation already built (at step 0)."""
    target = _check_target(sim.scene, path, overwrite, resume)
    try:
        return _execute(lambda: sim, target, progress)
    finally:
        target.release()


def _execute(make: Callable[[], Simulation], target: _Target, progress: Progress | None) -> RunResult:
    # From here a SIGTERM/SIGINT only sets a flag: setup (which may rewrite the file on
    # resume) is never cut short; the loop writes a checkpoint and stops.
    with _Signals(target.out) as sig:
        sim = make()
        with sim.threads():
            writer = _open_writer(sim, target)
            t0 = _time.perf_counter()
            start = sim.step_index
            with writer:
                frames, interrupted = _loop(sim, writer, target, sig, progress)
    if not interrupted:
        _remove_stale(target.cpath)
    if sim.scene.output.fields_every and not interrupted:
        # ParaView's view of fields and particles, written when the run completes (it
        # records the dataset sizes, so a resumed run writes it at its end)
        from .io.xdmf import write_xdmf

        write_xdmf(target.out, target.out.with_suffix(".xdmf"))
    wall = _time.perf_counter() - t0
    stats = sim.stats.as_dict()
    stats["wall_s"] = wall
    n = sim.step_index
    return RunResult(
        str(target.out),
        n - start,
        frames,
        wall,
        interrupted,
        target.cpath if interrupted else None,
        stats,
        start_step=start,
        step=n,
        resumed_without_checkpoint=target.resume and target.state is None,
    )


def _open_writer(sim: Simulation, target: _Target) -> TrajectoryWriter:
    """The trajectory to append to, with ``sim`` at the step the run continues from: a
    resumed file cut back to its checkpoint, or a new file."""
    scene, out = sim.scene, target.out
    if target.resume:
        if target.state is not None:
            st = target.state
            sim.set_state(int(st["step"]), st["Y"], st["p"], st["S"])
            sim.model.restore_predictor(st.get("predictor", {}))
        # repaired and cut back to the checkpoint in one non-SWMR stretch
        return TrajectoryWriter.open_append(out, recover=True, keep_through=sim.step_index - 1)
    fevery = scene.output.fields_every
    return _create_trajectory(
        out,
        target.cpath,
        target.locks,
        box=sim.model.box,
        species=[SpeciesInfo.from_scene(s) for s in scene.species],
        scene_toml=stored_scene(target.resolved, sim),
        field_shape=sim.model.field_shape if fevery else None,
        grid_spacing=sim.model.field_spacing if fevery else None,
        field_stride=scene.output.fields_stride,
        parameters=resolved_parameters(sim),
    )


def resolved_parameters(sim: Simulation) -> dict:
    """What a run's "auto" settings resolved to: stored as /parameters attributes."""
    return {
        "integrator": sim.integrator,
        "method": sim.scene.solver.method,
        "grid": np.asarray(sim.model.grid, dtype=np.int64),
    }


def stored_scene(resolved: str, sim: Simulation) -> str:
    """The resolved scene as stored in /parameters/scene: its keys as the scene gave them
    (``"auto"`` stays, so the stored scene still equals the scene file for resume and sweeps)
    and, in a comment under the header, what "auto" resolved to in this run."""
    r = resolved_parameters(sim)
    note = (
        f"# resolved by this run: integrator {r['integrator']}, method {r['method']}, "
        f"grid {' x '.join(map(str, r['grid'].tolist()))}\n"
    )
    head, sep, rest = resolved.partition("\n")
    return f"{head}{sep}{note}{rest}" if head.startswith("#") else note + resolved


class _Checkpoints:
    """Writes the state of a step once (an interruption right after a periodic one adds none)."""

    def __init__(self, sim: Simulation, target: _Target):
        self.sim, self.path, self.resolved = sim, target.cpath, target.resolved
        self.saved: int | None = None

    def save(self) -> None:
        step = self.sim.step_index
        if self.saved != step:
            model = self.sim.model
            ckpt.write(
                self.path,
                step=step,
                Y=self.sim.positions(),
                p=self.sim.orientations(),
                S=model.S,
                scene=self.resolved,
                version=__version__,
                predictor=model.predictor_state(),
                wisdom=model.wisdom(),
            )
            self.saved = step


def _loop(
    sim: Simulation, writer: TrajectoryWriter, target: _Target, sig: _Signals, progress: Progress | None
) -> tuple[int, bool]:
    """Step to `time.steps`, writing frames and fields as they fall due: (frames, interrupted)."""
    out, model = sim.scene.output, sim.model
    steps, dt = sim.scene.time.steps, sim.dt
    box = model.box
    orient = bool(model.swims.any())
    checkpoints = _Checkpoints(sim, target)
    frames = 0
    while True:
        n = sim.step_index
        if sig.caught is not None:
            checkpoints.save()
            return frames, True
        try:
            pending = sim.advance()  # the velocity of this frame: the step that leaves it
        except RunError as e:
            raise RunError(f"{e}; frames up to step {n - 1} are kept", e.step) from None
        if n % out.every == 0 or n == steps:
            Y = sim.positions()
            writer.write_frame(
                n,
                n * dt,
                np.mod(Y, box),
                np.floor_divide(Y, box).astype(np.int32),
                pending.V,
                sim.orientations() if orient else None,
            )
            frames += 1
        if out.fields_every > 0 and (n % out.fields_every == 0 or n == steps):
            writer.write_field(n, n * dt, model.flow_field())
        if n == steps:  # the last frame's velocity is computed, not applied
            return frames, False
        sim.commit(pending, notify=False)
        if out.checkpoint_every and sim.step_index % out.checkpoint_every == 0:
            checkpoints.save()
        sim.notify()
        if progress is not None:
            progress(sim.step_index, steps, {"cg": model.cg_iterations})
