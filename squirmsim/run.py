"""Drive a scene: build its model, step it, write frames, fields and checkpoints.

Frame n holds the configuration at step n and the velocity of step n -> n+1 (the
velocity that moved the particles from that step); the last frame's velocity is
computed without applying it, so a run of S steps is a prefix of a run of 2S steps.
"""

from __future__ import annotations

import os
import signal
import time as _time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from . import __version__
from .integrate import INTEGRATORS, choose_integrator
from .io import checkpoint as ckpt
from .io.h5md import SpeciesInfo, TrajectoryWriter
from .model import Model
from .physics.steric import Overlap
from .scene import scene_to_toml
from .scene_types import Scene, SceneError


class RunError(RuntimeError):
    """A run that cannot go on (overlap, non-finite velocities): one line for the user."""


EXIT_INTERRUPTED = 75  # EX_TEMPFAIL: stopped by a signal after writing a checkpoint; resume it


@dataclass
class RunResult:
    path: str
    steps_done: int  # steps advanced by this call (a resumed run counts from its checkpoint)
    frames: int  # frames written by this call
    wall_s: float
    interrupted: bool = False
    checkpoint: Optional[str] = None
    stats: dict = field(default_factory=dict)
    start_step: int = 0  # the step this call started from (0, or the checkpoint's)
    step: int = 0  # the step reached: the one a checkpoint written on interruption holds
    resumed_without_checkpoint: bool = False  # --resume found no checkpoint: rerun from step 0


def checkpoint_path(out_path) -> str:
    return str(out_path) + ".ckpt"


def initial_state(scene: Scene, model: Model):
    Y = np.concatenate([s.positions for s in scene.species]).astype(float)
    p = np.tile([0.0, 0.0, 1.0], (model.N, 1))
    for s in scene.species:
        if s.swims and s.orientations is not None:
            p[model.slices[s.name]] = s.orientations
    return Y, p


def integrator_name(scene: Scene) -> str:
    name = choose_integrator(scene.time.integrator, scene.thermal.kT > 0)
    if scene.thermal.kT > 0 and name in ("euler", "midpoint"):
        raise SceneError("time.integrator", f"'{name}' has no Brownian motion but thermal.kT > 0; "
                         "use \"drifter-corrector\" (or \"euler-maruyama\", which misses the drift)")
    return name


def _scene_key(text: str) -> dict:
    """The parts of a resolved scene that fix the results (threads and paths do not)."""
    import tomli

    d = tomli.loads(text)
    d.get("solver", {}).pop("threads", None)
    d.get("output", {}).pop("path", None)
    return d


class _Signals:
    """SIGTERM/SIGINT set a flag; the loop checkpoints at the next step boundary and stops."""

    def __init__(self):
        self.caught = None
        self._old = {}

    def __enter__(self):
        for s in (signal.SIGTERM, signal.SIGINT):
            try:
                self._old[s] = signal.signal(s, self._handle)
            except ValueError:  # not the main thread
                pass
        return self

    def _handle(self, signum, frame):
        self.caught = signum

    def __exit__(self, *exc):
        for s, h in self._old.items():
            signal.signal(s, h)


def _resume_state(out: Path, cpath: str, resolved: str, scene: Scene, locked: bool) -> Optional[dict]:
    """Check that ``out`` can be continued with ``scene``; its checkpoint, or None to rerun
    from step 0 (a run killed before its first checkpoint: the initial state is the
    scene's, so the result is the same). Reads only: nothing is changed on refusal."""
    if not out.exists():
        raise SceneError("--resume", f"{out} does not exist: nothing to resume")
    try:
        stored, stored_steps = read_for_resume(out, locked)
    except (OSError, KeyError, ValueError) as e:
        raise SceneError("--resume", f"{out} is not a readable squirmsim trajectory ({e}); "
                         "start again with --overwrite") from None
    if not _same_scene(stored, resolved):
        raise SceneError("--resume", f"{out} was made from a different scene (its stored resolved "
                         "scene differs); run without --resume and a new output path")
    steps = scene.time.steps
    state = None
    if os.path.exists(cpath):
        try:
            state = ckpt.read(cpath)
        except (OSError, KeyError, ValueError) as e:
            raise SceneError("--resume", f"{cpath} is unreadable ({e}); start again with --overwrite") from None
        if not _same_scene(state["scene"], resolved):
            raise SceneError("--resume", f"{cpath} belongs to a different scene than {out}; "
                             "start again with --overwrite")
        start = state["step"]
        N = sum(s.count for s in scene.species)
        if not 0 <= start <= steps or state["Y"].shape != (N, 3) or state["p"].shape != (N, 3) \
                or state["S"].shape != (N, 3, 3):
            raise SceneError("--resume", f"{cpath} does not fit the scene (step {start}, "
                             f"{state['Y'].shape[0]} particles); start again with --overwrite")
    else:
        if len(stored_steps) and stored_steps[-1] >= steps:
            raise SceneError("--resume", f"{out} is complete (all {steps} steps): nothing to resume")
        start = 0
    # the frames before the checkpoint must all be there (truncation keeps exactly those)
    expected = np.arange(0, start, scene.output.every, dtype=np.int64)
    have = stored_steps[stored_steps < start]
    if not np.array_equal(have, expected):
        raise SceneError("--resume", f"{out} holds {len(have)} frames before step {start} but the run "
                         f"wrote {len(expected)}: it does not match its checkpoint; start again with --overwrite")
    return state


def read_for_resume(path, locked: bool = False) -> tuple[str, np.ndarray]:
    """(stored resolved scene, frame steps) of a trajectory that is to be resumed.

    A writer killed while it held the file outside SWMR mode (opening it, cutting it back
    on resume) leaves it marked "open for writing" in a way that no reader accepts, SWMR
    or not. Resuming asserts that the writer is dead (as ``open_append(recover=True)``
    does), so such a mark is cleared (``h5clear -s``) and the file read again, unless a
    live run holds the file's `WriterLock` (``locked``: the caller holds it itself).
    """
    from .io.h5md import clear_open_flags, is_open_for_write, open_trajectory

    for attempt in (0, 1):
        try:
            with open_trajectory(path) as t:
                return t.scene_toml, np.asarray(t.steps(), dtype=np.int64)
        except OSError:
            if attempt or not is_open_for_write(path):
                raise
            if not locked and WriterLock.held(path):
                raise SceneError("--resume", f"{path} is being written by a squirmsim run that is still "
                                 "going; it cannot be resumed now") from None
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

        return sys.platform.startswith("linux") and hasattr(fcntl, "F_OFD_SETLK") \
            and struct.calcsize("P") == 8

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
    def held(cls, path) -> Optional[bool]:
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
        raise SceneError(key, f"{path} is being written by a squirmsim run that is still going; "
                         f"{what} (stop it with SIGTERM, it checkpoints, then resume)")
    return lock


def _same_scene(a: str, b: str) -> bool:
    try:
        return _scene_key(a) == _scene_key(b)
    except Exception:  # an unreadable stored scene matches nothing
        return False


def _create_trajectory(out: Path, cpath: str, **kw) -> TrajectoryWriter:
    """A new trajectory at ``out``, created atomically: the layout is written beside it and
    renamed over it, so a kill leaves the old file (or none), never a half-made one."""
    part = out.with_name(out.name + ".part")
    if os.path.exists(cpath):  # the checkpoint of the run being replaced
        os.unlink(cpath)
    TrajectoryWriter(part, mode="w", **kw).close()
    os.replace(part, out)
    return TrajectoryWriter.open_append(out)


def _remove_stale(cpath: str) -> None:
    """The checkpoint of a finished run, and temporaries of killed checkpoint writes."""
    import glob

    for f in [cpath, *glob.glob(glob.escape(cpath) + ".tmp*")]:
        try:
            os.unlink(f)
        except FileNotFoundError:
            pass


def run(scene: Scene, *, path=None, overwrite=False, resume=False,
        progress: Optional[Callable[[int, int, dict], None]] = None, threads=None) -> RunResult:
    out = Path(path or scene.output.path)
    name = integrator_name(scene)
    stepper = INTEGRATORS[name]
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
            lock = _lock_or_refuse(out, "--resume", "it cannot be resumed now")
        try:
            state = _resume_state(out, cpath, resolved, scene, locked=lock is not None and lock.fd is not None)
        except BaseException:
            if lock is not None:
                lock.release()
            raise
    elif out.exists():
        if not overwrite:
            raise SceneError("output.path", f"{out} exists; pass --overwrite to replace it or --resume to continue it")
        if out.is_file():
            _lock_or_refuse(out, "output.path", "it cannot be overwritten now").release()
    locks = [] if lock is None else [lock]  # held until the run has finished with the file
    try:
        return _run(scene, out, cpath, resolved, name, stepper, state, resume, locks, progress, threads)
    finally:
        for held in locks:
            held.release()


def _run(scene, out, cpath, resolved, name, stepper, state, resume, locks, progress, threads) -> RunResult:
    # From here a SIGTERM/SIGINT only sets a flag: setup (which may rewrite the file on
    # resume) is never cut short; the loop writes a checkpoint and stops.
    with _Signals() as sig:
        model = Model(scene, threads=threads, wisdom=state.get("wisdom") if state else None)
        dt = scene.time.dt
        steps = scene.time.steps
        every = scene.output.every
        fevery = scene.output.fields_every
        cevery = scene.output.checkpoint_every
        box = model.box
        species = [SpeciesInfo.from_scene(s) for s in scene.species]

        if resume:
            if state is not None:
                start = int(state["step"])
                Y, p = state["Y"], state["p"]
                model.S = state["S"]
                model.restore_predictor(state.get("predictor", {}))
            else:
                start = 0
                Y, p = initial_state(scene, model)
            writer = TrajectoryWriter.open_append(out, recover=True)
            writer.truncate_after(start - 1)
        else:
            start = 0
            Y, p = initial_state(scene, model)
            writer = _create_trajectory(out, cpath, box=box, species=species, scene_toml=resolved,
                                        field_shape=model.grid if fevery else None,
                                        field_stride=scene.output.fields_stride)
            locks.append(WriterLock(out))  # the new file: nobody else can hold it yet
            locks[-1].acquire()

        saved = {"step": None}

        def save_checkpoint(step, Y, p):
            if saved["step"] != step:
                ckpt.write(cpath, step=step, Y=Y, p=p, S=model.S, scene=resolved, version=__version__,
                           predictor=model.predictor_state(), wisdom=model.wisdom())
                saved["step"] = step

        t0 = _time.perf_counter()
        frames = 0
        stats = {"integrator": name, "cg_iterations_max": 0, "cg_iterations_sum": 0, "evaluations": 0}
        n = start
        interrupted = False
        with writer:
            try:
                while True:
                    if sig.caught is not None:
                        save_checkpoint(n, Y, p)
                        interrupted = True
                        break
                    frame = (n % every == 0) or n == steps
                    fields = fevery > 0 and (n % fevery == 0 or n == steps)
                    Yn, pn, V = stepper(model, Y, p, n, dt)
                    stats["evaluations"] += 1
                    stats["cg_iterations_max"] = max(stats["cg_iterations_max"], model.cg_iterations)
                    stats["cg_iterations_sum"] += model.cg_iterations
                    if not np.all(np.isfinite(Yn)):
                        raise RunError(f"non-finite positions at step {n}: reduce time.dt")
                    if frame:
                        wrapped = np.mod(Y, box)
                        images = np.floor_divide(Y, box).astype(np.int32)
                        writer.write_frame(n, n * dt, wrapped, images, V, p if model.swims.any() else None)
                        frames += 1
                    if fields:
                        writer.write_field(n, n * dt, model.flow_field())
                    if n == steps:
                        break
                    Y, p = Yn, pn
                    n += 1
                    if cevery and n % cevery == 0:
                        save_checkpoint(n, Y, p)
                    if progress is not None:
                        progress(n, steps, {"cg": model.cg_iterations})
            except Overlap as e:
                i, j = e.i, e.j
                raise RunError(f"step {n}: {_describe(scene, model, i)} and {_describe(scene, model, j)} "
                               f"overlap (r = {e.ratio:.3f} (a_i+a_j) < steric.overlap_stop): "
                               f"reduce time.dt or raise steric.strength; frames up to step {n - 1} are kept")
    if not interrupted:
        _remove_stale(cpath)
    if fevery and not interrupted:
        # ParaView's view of fields and particles, written when the run completes (it
        # records the dataset sizes, so a resumed run writes it at its end)
        from .io.xdmf import write_xdmf
        write_xdmf(out, out.with_suffix(".xdmf"))
    wall = _time.perf_counter() - t0
    stats["wall_s"] = wall
    return RunResult(str(out), n - start, frames, wall, interrupted, cpath if interrupted else None, stats,
                     start_step=start, step=n, resumed_without_checkpoint=resume and state is None)


def _describe(scene, model, i):
    for s in scene.species:
        sl = model.slices[s.name]
        if sl.start <= i < sl.stop:
            return f"{s.name}[{i - sl.start}]"
    return f"particle {i}"
