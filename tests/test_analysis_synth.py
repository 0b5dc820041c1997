"""Synthetic H5MD trajectories for the analysis tests (no tests here).

Written with h5py straight from the layout in docs/architecture.md, not with
squirmsim.io, so the analysis reader is checked against the documented format.
"""

from __future__ import annotations

import h5py
import numpy as np


def wrap(unwrapped: np.ndarray, box: np.ndarray):
    """(wrapped in [0, L), int32 images) with wrapped + image * L = unwrapped to round-off."""
    image = np.floor(unwrapped / box)
    wrapped = unwrapped - image * box
    # Round-off can land a tiny negative coordinate exactly on L: move it to the next image.
    over = wrapped >= box
    wrapped = np.where(over, wrapped - box, wrapped)
    image = np.where(over, image + 1, image)
    return wrapped, image.astype(np.int32)


def write_trajectory(path, species: dict, box, frame_dt: float, every: int = 10, scene: str = ""):
    """species: name -> dict(unwrapped=(T, N, 3), radius, swim_speed=0, beta=0, orientation=None)."""
    box = np.broadcast_to(np.asarray(box, dtype=np.float64), (3,)).copy()
    with h5py.File(path, "w") as f:
        h5 = f.create_group("h5md")
        h5.attrs["version"] = np.array([1, 1])
        f.create_group("h5md/author").attrs["name"] = "tests"
        creator = f.create_group("h5md/creator")
        creator.attrs["name"] = "squirmsim"
        creator.attrs["version"] = "0.1.0"
        for name, sp in species.items():
            u = np.asarray(sp["unwrapped"], dtype=np.float64)
            T = u.shape[0]
            step = np.arange(T, dtype=np.int64) * every
            time = np.arange(T) * frame_dt
            g = f.create_group(f"particles/{name}")
            b = g.create_group("box")
            b.attrs["dimension"] = 3
            b.attrs["boundary"] = np.array([b"periodic"] * 3)
            b.create_dataset("edges", data=box)
            wrapped, image = wrap(u, box)
            elements = {"position": wrapped, "image": image}
            if sp.get("orientation") is not None:
                elements["orientation"] = np.asarray(sp["orientation"], dtype=np.float64)
            for el, value in elements.items():
                e = g.create_group(el)
                e.create_dataset("step", data=step, maxshape=(None,))
                e.create_dataset("time", data=time, maxshape=(None,))
                chunks = (min(T, 16),) + value.shape[1:] if value.shape[1] else None
                e.create_dataset("value", data=value, maxshape=(None,) + value.shape[1:], chunks=chunks)
            s = g.create_group("species")
            s.attrs["radius"] = float(sp["radius"])
            s.attrs["swim_speed"] = float(sp.get("swim_speed", 0.0))
            s.attrs["beta"] = float(sp.get("beta", 0.0))
            s.attrs["rigid"] = False
            s.attrs["flow"] = True
        params = f.create_group("parameters")
        params.attrs["squirmsim_version"] = "0.1.0"
        params.create_dataset("scene", data=scene, dtype=h5py.string_dtype())


def brownian(rng, n: int, frames: int, d: float, frame_dt: float, box: float, increments=None):
    """Unwrapped Brownian paths (frames, n, 3) started uniformly in the box."""
    steps = increments if increments is not None else rng.normal(0.0, np.sqrt(2 * d * frame_dt), (frames - 1, n, 3))
    start = rng.uniform(0, box, (1, n, 3))
    return np.concatenate([start, start + np.cumsum(steps, axis=0)])


def swimmers(rng, n: int, frames: int, speed: float, frame_dt: float, box: float):
    """Straight swimmers: (unwrapped, orientation), random fixed directions."""
    p = rng.normal(size=(n, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    t = np.arange(frames)[:, None, None] * frame_dt
    x = rng.uniform(0, box, (1, n, 3)) + speed * t * p[None]
    return x, np.broadcast_to(p, (frames, n, 3)).copy()
