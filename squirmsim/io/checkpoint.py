"""Checkpoints: everything the next step needs, written atomically.

The state is small (positions, orientations, the rigidity warm start, the step): the
random numbers are counter-based and the FFT plans deterministic, so nothing else is
needed for a resumed run to be bit-identical to an uninterrupted one. Two optional
parts: `predictor` (arrays the rigidity warm start extrapolates from) and `wisdom` (the
FFTW wisdom of measured plans, so the resumed run makes the same plans). The file is
written beside its final name and renamed over it (POSIX rename is atomic), so a kill
at any moment leaves either the old checkpoint or the new one, never half of one.
"""

from __future__ import annotations

import os

import h5py
import numpy as np


def write(path, *, step: int, Y, p, S, scene: str, version: str, predictor=None, wisdom=()) -> None:
    tmp = f"{path}.tmp{os.getpid()}"
    try:
        with h5py.File(tmp, "w") as f:
            f.attrs["step"] = int(step)
            f.attrs["squirmsim_version"] = version
            f["scene"] = scene
            f["Y"] = np.asarray(Y, float)
            f["p"] = np.asarray(p, float)
            f["S"] = np.asarray(S, float)
            for k, v in (predictor or {}).items():
                f[f"predictor/{k}"] = np.asarray(v, float)
            for i, w in enumerate(wisdom or ()):
                f[f"wisdom/{i}"] = np.void(bytes(w))
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:  # disk full, a signal's exception: leave no temporary behind
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    _fsync_dir(os.path.dirname(os.path.abspath(path)))  # make the rename itself durable


def _fsync_dir(folder) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:  # pragma: no cover - a platform without directory fds
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover - some file systems refuse fsync on directories
        pass
    finally:
        os.close(fd)


def read(path) -> dict:
    with h5py.File(path, "r") as f:
        pred = {k: v[()] for k, v in f["predictor"].items()} if "predictor" in f else {}
        wisdom = tuple(f["wisdom"][str(i)][()].tobytes() for i in range(len(f["wisdom"]))) if "wisdom" in f else ()
        return {
            "step": int(f.attrs["step"]),
            "scene": f["scene"][()].decode() if isinstance(f["scene"][()], bytes) else str(f["scene"][()]),
            "Y": f["Y"][()],
            "p": f["p"][()],
            "S": f["S"][()],
            "version": str(f.attrs["squirmsim_version"]),
            "predictor": pred,
            "wisdom": wisdom,
        }
